"""The command line's contract under hostile conditions: Ctrl-C exits 130 ("interrupted"), a
closed stdout (`| head -1`) ends quietly with 0, a full stdout (/dev/full) exits 2 naming it once;
deep nesting and huge integers in a manifest or a predictions line, a malformed --ray-address and a
non-ASCII path under the C locale end in exit 2 naming the file, line or option. Each case states
the time it ends within and that nothing was written or changed."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import click
import pytest

from moral_bench import cli as cli_module
from tests.faults.util import cli, digest

MORAL_BENCH = [sys.executable, "-m", "moral_bench"]


def _run(args, **kwargs) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    kwargs.setdefault("stdout", subprocess.PIPE)
    kwargs.setdefault("stderr", subprocess.PIPE)
    done = subprocess.run([*MORAL_BENCH, *map(str, args)], timeout=120, **kwargs)
    return done, time.monotonic() - started


# --- Ctrl-C ---------------------------------------------------------------------------------------


def test_ctrl_c_while_a_judge_waits_on_its_endpoint_exits_130(dataset, oracle, tmp_path):
    split, preds = oracle
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)  # accepts; never answers
        url = f"http://127.0.0.1:{server.getsockname()[1]}/v1"
        out = tmp_path / "verdicts.jsonl"
        args = [*MORAL_BENCH, "judge", preds, "--dataset", dataset, "--split", split, "--judge-url", url,
                "--judge-model", "m", "--no-cache", "--out", out, "--no-progress"]  # fmt: skip
        process = subprocess.Popen([str(a) for a in args], stderr=subprocess.PIPE, text=True)
        server.settimeout(60)
        server.accept()  # the judge is now waiting on this endpoint
        started = time.monotonic()
        process.send_signal(signal.SIGINT)
        err = process.communicate(timeout=60)[1]
    assert process.returncode == 130 and time.monotonic() - started < 10
    assert err.strip().endswith("interrupted") and "Traceback" not in err and "aborted" not in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if "verdicts" in p.name] == []


def test_ctrl_c_during_a_build_exits_130_and_leaves_nothing(source, tmp_path):
    dataroot, version = source
    out = tmp_path / "ds"
    # each chunk of keyframes takes a second longer, so the interrupt lands mid-build
    slow = (
        "import sys, time\n"
        "from moral_bench.builders.worker import Worker\n"
        "real = Worker.process\n"
        "Worker.process = lambda self, tokens: (time.sleep(1.0), real(self, tokens))[1]\n"
        "from moral_bench.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    args = [
        sys.executable,
        "-c",
        slow,
        "build",
        "--dataroot",
        dataroot,
        "--version",
        version,
        "--out",
        out,
        "--quiet",
    ]
    process = subprocess.Popen([str(a) for a in args], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(p.name.startswith(".ds.spill") for p in tmp_path.iterdir()):
        time.sleep(0.05)
    time.sleep(0.5)  # the build is under way: its staging and spill folders exist, keyframes run
    started = time.monotonic()
    process.send_signal(signal.SIGINT)
    err = process.communicate(timeout=60)[1]
    assert process.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err and time.monotonic() - started < 30
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["src"]  # the source copy only


@pytest.mark.parametrize("name", list(cli_module.COMMANDS))
def test_every_command_maps_an_interrupt_to_130(name, monkeypatch, capsys):
    """click turns KeyboardInterrupt into Abort inside its main; the entry point maps it back."""

    def interrupted(self, ctx):
        raise KeyboardInterrupt

    command = cli_module.cli.get_command(click.Context(cli_module.cli), name)
    monkeypatch.setattr(type(command), "main", click.Command.main)
    monkeypatch.setattr(cli_module.LazyGroup, "invoke", interrupted)
    code = cli_module.main([name, "--help"])
    assert code == 130 and capsys.readouterr().err.strip() == "interrupted"


# --- stdout ---------------------------------------------------------------------------------------


def test_a_closed_stdout_ends_quietly_with_0(source):
    dataroot, version = source
    args = " ".join(
        f"'{a}'" for a in [*MORAL_BENCH, "inspect", "--dataroot", dataroot, "--version", version, "--json"]
    )
    started = time.monotonic()
    done = subprocess.run(
        f"set -o pipefail; {args} | head -c 200 > /dev/null", shell=True, executable="/bin/bash",
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr == "" and time.monotonic() - started < 60


@pytest.mark.parametrize("command", ["inspect", "help"])
def test_a_full_stdout_exits_2_naming_stdout_once(source, command):
    dataroot, version = source
    args = (
        ["inspect", "--dataroot", dataroot, "--version", version, "--json"]
        if command == "inspect"
        else ["--help"]
    )
    with open("/dev/full", "w") as full:
        done, took = _run(args, stdout=full, stderr=subprocess.PIPE)
    assert done.returncode == 2 and took < 60
    assert done.stderr == b"error: standard output: No space left on device; what was printed is incomplete\n"


# --- JSON inputs ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "words"),
    [
        (
            '{"a": ' + "[" * 200_000 + "]" * 200_000 + "}",
            "unreadable manifest (nested more than 64 levels deep)",
        ),
        ('{"a": ' + "1" * 100_000 + "}", "unreadable manifest (an integer with more than 4300 digits)"),
    ],
    ids=["deep", "huge_integer"],
)
@pytest.mark.parametrize("command", ["score", "verify"])
def test_a_hostile_manifest_is_exit_2_naming_it(dataset, oracle, capsys, body, words, command):
    split, preds = oracle
    manifest = dataset / "manifest.json"
    manifest.write_text(body)
    before = digest(dataset.parent)
    args = (
        ("score", preds, "--dataset", dataset, "--split", split)
        if command == "score"
        else ("verify", dataset)
    )
    started = time.monotonic()
    code, err = cli(capsys, *args)
    assert code == 2 and time.monotonic() - started < 20
    assert f"{manifest}: {words}" in err and "internal error" not in err
    assert digest(dataset.parent) == before


@pytest.mark.parametrize(
    ("meta", "words"),
    [
        ("1" * 100_000, "line 1: invalid JSON: an integer with more than 4300 digits"),
        ("[" * 200_000 + "]" * 200_000, "line 1: invalid JSON: nested too deeply"),
    ],
    ids=["huge_integer", "deep"],
)
@pytest.mark.parametrize("command", ["score", "validate"])
def test_a_hostile_predictions_meta_is_exit_2_naming_the_line(dataset, oracle, capsys, meta, words, command):
    split, preds = oracle
    lines = preds.read_text().splitlines()
    assert '"meta": {"condition": "oracle"}' in lines[0]
    lines[0] = lines[0].replace('"meta": {"condition": "oracle"}', '"meta": {"x": ' + meta + "}")
    preds.write_text("\n".join(lines) + "\n")
    before = digest(dataset.parent)
    started = time.monotonic()
    code, err = cli(capsys, command, preds, "--dataset", dataset, "--config", "stage2", "--split", split)
    assert code == 2 and time.monotonic() - started < 20
    assert f"{preds.name} {words}" in err and "internal error" not in err
    assert digest(dataset.parent) == before


@pytest.mark.parametrize("address", ["http://x", "foo", "host:", "a b:1", "[::1", "1.2.3.4:99999", "h:0"])
def test_a_malformed_ray_address_is_a_usage_error(source, tmp_path, capsys, address):
    dataroot, version = source
    out = tmp_path / "ds"
    started = time.monotonic()
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", out,
                    "--engine", "ray", "--ray-address", address)  # fmt: skip
    assert code == 2 and time.monotonic() - started < 5
    assert f"Invalid value for '--ray-address': '{address}' is not a Ray address" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "address", ["local", "auto", "10.0.0.5:6379", "ray://head.example:10001", "[::1]:6379"]
)
def test_well_formed_ray_addresses_pass_the_check(address):
    assert cli_module.ray_address_option(None, None, address) == address


def test_a_non_ascii_path_under_the_c_locale_is_exit_2_with_the_fix(dataset, oracle, tmp_path):
    split, preds = oracle
    odd = tmp_path / "pr\u00e9dictions.jsonl"
    odd.write_bytes(preds.read_bytes())
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"}
    results = tmp_path / "r\u00e9sultats.json"
    done, took = _run(["score", odd, "--dataset", dataset, "--split", split, "--json", results], env=env)
    err = done.stderr.decode("ascii", "replace")
    assert done.returncode == 2 and took < 60, err
    assert "is not ascii text" in err and "PYTHONUTF8=1" in err and "internal error" not in err
    assert not results.exists() and Path(odd).read_bytes() == preds.read_bytes()
    env["PYTHONUTF8"] = "1"  # the fix the message names works
    done, _ = _run(["score", odd, "--dataset", dataset, "--split", split, "--json", results], env=env)
    assert done.returncode == 0 and results.is_file()
