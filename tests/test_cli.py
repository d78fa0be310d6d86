"""The command-line contract (SPEC section 13): every command has --help; errors map to exit codes."""

import subprocess
import sys

import pytest

from moral_bench.cli import COMMANDS, main


def test_every_listed_command_exists_and_has_help(capsys):
    assert main(["--help"]) == 0
    listing = capsys.readouterr().out
    for name in COMMANDS:
        assert name in listing
    for name in COMMANDS:
        assert main([name, "--help"]) == 0, name
        out = capsys.readouterr().out
        assert out.startswith(f"Usage: moral-bench {name}"), (name, out[:80])


def test_unknown_command_and_bad_option_are_usage_errors(capsys):
    assert main(["no-such-command"]) == 2
    assert "No such command" in capsys.readouterr().err
    assert main(["score", "--no-such-option"]) == 2


@pytest.mark.parametrize(
    "argv", [["inspect", "--dataroot", "/nonexistent", "--version", "v1.0-mini", "--json"]]
)
def test_bad_input_is_one_message_without_traceback(argv):
    run = subprocess.run([sys.executable, "-m", "moral_bench", *argv], capture_output=True, text=True)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr and run.stderr.strip().count("\n") == 0, run.stderr


# --- build and predict options of protocol v1.2 -------------------------------------------------


def test_build_help_names_the_action_mix(capsys):
    assert main(["build", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--action-mix [paper|even]" in text and "[default: paper]" in text


def test_predict_constant_baselines(tmp_path, capsys):
    import json

    from moral_bench.results import sidecar_path
    from tests.dataset_fixture import S2, write_dataset

    records = [S2("s2-a-decision-0", "decision", action="MAINTAIN"), S2("s2-b-decision-0", "decision",
               action="EMERGENCY_BRAKE", action_factual="EMERGENCY_BRAKE")]  # fmt: skip
    ds = write_dataset(tmp_path / "ds", None, {"test": records})
    out = tmp_path / "eb.jsonl"
    args = ["predict", "--dataset", str(ds), "--config", "stage2", "--split", "test", "--out", str(out)]
    assert main([*args, "--baseline", "constant:emergency_brake"]) == 0
    assert capsys.readouterr().out.strip() == (
        f"wrote {out} and {sidecar_path(out)} (constant:emergency_brake baseline, stage2/test)"
    )
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["id"] for x in lines] == ["s2-a-decision-0", "s2-b-decision-0"]
    assert all(x["output"].endswith("<answer>\nACTION: EMERGENCY_BRAKE\n</answer>") for x in lines)
    assert json.loads(sidecar_path(out).read_text())["baseline"] == "constant:emergency_brake"
    assert main([*args, "--baseline", "constant:brake"]) == 2
    assert "Invalid value for '--baseline': 'constant:brake' is not one of" in capsys.readouterr().err
    stage1 = [a if a != "stage2" else "stage1" for a in args]
    assert main([*stage1, "--baseline", "constant:maintain"]) == 2
    err = capsys.readouterr().err
    assert "--baseline constant:maintain answers stage2 records only" in err and "Traceback" not in err
    assert main(["predict", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "constant:maintain|constant:emergency_brake|constant:all_occupied|constant:ttc_inf" in text
