"""Output paths (moral_bench/outputs.py): no command writes over one of its inputs, into the
dataset folder or over a folder it did not write, and `build` never replaces a folder that appeared
while it ran nor a dataset folder holding the user's files. `atomic_write` uses a unique temporary
file and names the path of every write error; the default cache never needs a usable HOME.

Each case asserts the exit code, the message naming the path or option, that nothing was lost
(inputs and datasets byte-identical, no stray file), and the time it ends within."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from moral_bench import integrity, outputs
from moral_bench.builders import build
from moral_bench.builders.staging import publish
from moral_bench.cache import ResponseStore, user_cache_dir
from moral_bench.errors import BadInput
from tests.faults.util import cli, digest, leftovers, stage2_split

QUICK_S = 20.0  # a refusal happens before anything heavy: well under this on a loaded machine


@pytest.fixture
def run(dataset, capsys):
    """(split, predictions, results) of the oracle on the private dataset copy."""
    split = stage2_split(dataset)
    preds = dataset.parent / "preds.jsonl"
    base = ("--dataset", dataset, "--config", "stage2", "--split", split)
    assert cli(capsys, "predict", "--baseline", "oracle", *base, "--out", preds)[0] == 0
    results = dataset.parent / "results.json"
    assert cli(capsys, "score", preds, "--dataset", dataset, "--split", split, "--json", results)[0] == 0
    return split, preds, results


def _timed(capsys, *args):
    started = time.monotonic()
    code, err = cli(capsys, *args)
    return code, err, time.monotonic() - started


def _snapshot(dataset):
    """Everything under the test's folder: the dataset, the predictions, the results."""
    return digest(dataset.parent)


def test_score_json_over_its_predictions_is_refused(dataset, run, capsys):
    split, preds, _ = run
    before = _snapshot(dataset)
    link = dataset.parent / "link.json"
    link.symlink_to(preds)
    for target in (preds, link):
        code, err, took = _timed(
            capsys, "score", preds, "--dataset", dataset, "--split", split, "--json", target
        )
        assert code == 2 and took < QUICK_S
        assert (
            f"--json {target}" in err
            and f"is the input {preds}: writing there would destroy that input" in err
        )
    assert "(it resolves to" in err  # the link is named with what it points at
    link.unlink()
    assert _snapshot(dataset) == before and leftovers(dataset.parent) == []


def test_judge_out_over_its_input_or_its_other_output_is_refused(dataset, run, capsys):
    split, preds, _ = run
    before = _snapshot(dataset)
    judge = ("judge", preds, "--dataset", dataset, "--split", split, "--judge-url", "http://127.0.0.1:9/v1")
    code, err, took = _timed(capsys, *judge, "--no-cache", "--out", preds)
    assert code == 2 and f"--out {preds} is the input {preds}" in err and took < QUICK_S
    same = dataset.parent / "x.jsonl"
    code, err, _ = _timed(capsys, *judge, "--no-cache", "--out", same, "--json", same)
    assert code == 2 and f"--out {same} is also --json {same}: one file cannot hold both" in err
    cache = dataset.parent / "cache.sqlite"
    code, err, _ = _timed(capsys, *judge, "--cache", cache, "--out", cache)
    assert code == 2 and f"--out {cache} is the input {cache}" in err
    assert _snapshot(dataset) == before and not same.exists() and not cache.exists()


def test_predict_into_the_dataset_folder_is_refused_and_the_dataset_still_verifies(dataset, capsys):
    before = digest(dataset)
    args = (
        "predict",
        "--baseline",
        "oracle",
        "--dataset",
        dataset,
        "--config",
        "stage2",
        "--split",
        stage2_split(dataset),
    )
    for out in (dataset / "manifest.json", dataset / "stage2" / "mine.jsonl"):
        code, err, took = _timed(capsys, *args, "--out", out)
        assert code == 2 and took < QUICK_S
        assert f"--out {out} is inside the dataset folder {dataset}" in err
    assert digest(dataset) == before
    assert cli(capsys, "verify", dataset)[0] == 0


def test_view_refuses_the_dataset_folder_and_a_folder_it_did_not_write(dataset, run, capsys):
    split, preds, results = run
    before = _snapshot(dataset)
    code, err, took = _timed(capsys, "view", results, "--dataset", dataset, "--out", dataset)
    assert code == 2 and f"--out {dataset} is the dataset folder {dataset}" in err and took < QUICK_S
    mine = dataset.parent / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes\n")
    code, err, _ = _timed(capsys, "view", results, "--dataset", dataset, "--out", mine)
    assert code == 2 and f"--out {mine} is not empty (it holds notes.txt, ...)" in err
    assert "was not written by `moral-bench view` (no .moral-bench-view in it)" in err
    code, err, _ = _timed(capsys, "leaderboard", results, "--out", mine)
    assert code == 2 and "not written by `moral-bench leaderboard`" in err
    assert _snapshot(dataset) == {**before, "mine/notes.txt": digest(mine)["notes.txt"]}
    # its own folder it may write again
    site = dataset.parent / "site"
    assert cli(capsys, "view", results, "--dataset", dataset, "--out", site)[0] == 0
    assert cli(capsys, "view", results, "--dataset", dataset, "--out", site)[0] == 0
    assert (site / outputs.VIEW_MARKER).is_file() and (site / "index.html").is_file()
    assert cli(capsys, "verify", dataset)[0] == 0


def test_compare_json_over_a_results_file_is_refused(run, capsys):
    _, _, results = run
    before = results.read_bytes()
    code, err, took = _timed(capsys, "compare", results, results, "--json", results)
    assert code == 2 and f"--json {results} is the input {results}" in err and took < QUICK_S
    assert results.read_bytes() == before


def test_annotate_out_over_predictions_or_into_the_dataset_is_refused(dataset, run, capsys):
    split, preds, _ = run
    before = _snapshot(dataset)
    base = ("annotate", "--dataset", dataset, "--predictions", preds, "--rater", "r", "--split", split)
    code, err, took = _timed(capsys, *base, "--out", preds, "--port", "0")
    assert code == 2 and f"--out {preds} is the input {preds}" in err and took < QUICK_S
    code, err, _ = _timed(capsys, *base, "--out", dataset / "ratings.jsonl", "--port", "0")
    assert code == 2 and "is inside the dataset folder" in err
    assert _snapshot(dataset) == before


# --- build --out ----------------------------------------------------------------------------------


def test_a_folder_made_at_out_while_the_build_runs_is_kept_and_the_build_refused(
    source, tmp_path, monkeypatch, capsys
):
    """Two builds to one --out (or a user's mkdir meanwhile): the second to finish finds --out
    taken; without --overwrite it stops with exit 2 naming --out and leaves that folder alone."""
    dataroot, version = source
    out = tmp_path / "out"
    finish = build._finish

    def meanwhile(*args, **kwargs):
        fields = finish(*args, **kwargs)
        out.mkdir()
        (out / "theirs.txt").write_text("made while the build ran\n")
        return fields

    monkeypatch.setattr(build, "_finish", meanwhile)
    started = time.monotonic()
    code, err = cli(
        capsys,
        "build",
        "--dataroot",
        dataroot,
        "--version",
        version,
        "--out",
        out,
        "--quiet",
        "--frames",
        "2",
    )
    assert code == 2 and time.monotonic() - started < 120
    assert f"{out} appeared while this build ran" in err and "it was left as it is" in err
    assert digest(out) == {"theirs.txt": digest(out)["theirs.txt"]} and (
        out / "theirs.txt"
    ).read_text().startswith("made")
    assert leftovers(tmp_path) == []


def test_an_empty_folder_made_meanwhile_is_not_replaced_either(source, tmp_path, monkeypatch, capsys):
    dataroot, version = source
    out = tmp_path / "out"
    finish = build._finish
    monkeypatch.setattr(build, "_finish", lambda *a, **k: (finish(*a, **k), out.mkdir())[0])
    code, err = cli(
        capsys,
        "build",
        "--dataroot",
        dataroot,
        "--version",
        version,
        "--out",
        out,
        "--quiet",
        "--frames",
        "2",
    )
    assert code == 2 and "appeared while this build ran" in err
    assert out.is_dir() and list(out.iterdir()) == [] and leftovers(tmp_path) == []


def test_overwrite_refuses_a_folder_with_a_copied_manifest_and_the_users_files(
    source, dataset, tmp_path, capsys
):
    dataroot, version = source
    out = tmp_path / "mine"
    out.mkdir()
    (out / "manifest.json").write_bytes((dataset / "manifest.json").read_bytes())
    (out / "thesis.tex").write_text("\\documentclass{article}\n")
    (out / "stage1").mkdir()
    (out / "stage1" / "my-notes.md").write_text("notes\n")
    before = digest(out)
    started = time.monotonic()
    code, err = cli(
        capsys, "build", "--dataroot", dataroot, "--version", version, "--out", out, "--quiet", "--overwrite"
    )
    assert code == 2 and time.monotonic() - started < QUICK_S
    assert f"{out} holds 2 file(s) its manifest.json does not list (stage1/my-notes.md, thesis.tex)" in err
    assert digest(out) == before and leftovers(tmp_path) == []


def test_overwrite_checks_again_when_publishing(dataset, tmp_path):
    """A file added to the dataset folder while the build ran is named at the end, and kept."""
    staging = tmp_path / ".staged"
    staging.mkdir()
    (staging / "manifest.json").write_text("{}")
    (dataset / "added.txt").write_text("added meanwhile\n")
    before = digest(dataset)
    with pytest.raises(BadInput, match=r"holds 1 file\(s\) its manifest.json does not list \(added.txt\)"):
        publish(staging, dataset, True, tmp_path / "src")
    assert digest(dataset) == before and staging.is_dir()


def test_overwrite_replaces_a_clean_dataset_folder(dataset, tmp_path):
    staging = tmp_path / ".staged"
    staging.mkdir()
    (staging / "manifest.json").write_text('{"new": true}')
    publish(staging, dataset, True, tmp_path / "src")
    assert digest(dataset) == {"manifest.json": digest(dataset)["manifest.json"]}
    assert json.loads((dataset / "manifest.json").read_text()) == {"new": True}
    assert leftovers(tmp_path) == []


def test_rename_noreplace_never_replaces(tmp_path):
    src, dst = tmp_path / "a", tmp_path / "b"
    src.mkdir()
    for make in (lambda: dst.mkdir(), lambda: dst.write_text("x"), lambda: dst.symlink_to("nowhere")):
        make()
        with pytest.raises(FileExistsError):
            outputs.rename_noreplace(src, dst)
        assert src.is_dir() and os.path.lexists(dst)
        dst.rmdir() if dst.is_dir() and not dst.is_symlink() else dst.unlink()
    outputs.rename_noreplace(src, dst)
    assert dst.is_dir() and not src.exists()


def test_rename_noreplace_fallback_refuses_a_non_empty_folder(tmp_path, monkeypatch):
    """Where renameat2 is missing, the check-then-rename fallback still refuses what exists."""
    monkeypatch.setattr(outputs, "_RENAMEAT2", None)
    src, dst = tmp_path / "a", tmp_path / "b"
    src.mkdir()
    dst.mkdir()
    (dst / "f").write_text("kept\n")
    with pytest.raises(FileExistsError):
        outputs.rename_noreplace(src, dst)
    assert (dst / "f").read_text() == "kept\n"


# --- atomic_write ---------------------------------------------------------------------------------


def test_concurrent_writers_of_one_path_never_share_a_temporary_file(tmp_path):
    """Six writers of one results path at once (six `score --json same.json`): each succeeds, the
    file holds one writer's whole content, and no temporary file is left."""
    target = tmp_path / "same.json"
    errors: list[BaseException] = []
    barrier = threading.Barrier(6)

    def write(k: int) -> None:
        try:
            with integrity.atomic_write(target) as handle:
                barrier.wait(timeout=10)
                for _ in range(2000):
                    handle.write(f"writer {k}\n")
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(6)]
    started = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert errors == [] and time.monotonic() - started < 30
    lines = target.read_text().splitlines()
    assert len(lines) == 2000 and len(set(lines)) == 1  # one writer's content, whole
    assert [p.name for p in tmp_path.iterdir()] == ["same.json"]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~integrity._UMASK)


@pytest.mark.parametrize("failing", ["mkstemp", "replace"])
def test_a_read_only_folder_is_named_and_the_cleanup_never_masks_it(tmp_path, monkeypatch, failing):
    """EROFS from creating the temporary file or from the rename: BadInput naming the path, even
    when the cleanup's unlink fails with EROFS too; the old file stays."""
    target = tmp_path / "results.json"
    target.write_text("old\n")

    def erofs(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(args[0]) if args else None)

    if failing == "mkstemp":
        monkeypatch.setattr(integrity.tempfile, "mkstemp", erofs)
    else:
        monkeypatch.setattr(integrity.os, "replace", erofs)
        real_unlink = Path.unlink
        monkeypatch.setattr(Path, "unlink", lambda self, *a, **k: (real_unlink(self), erofs(self))[1])
    with pytest.raises(BadInput) as info, integrity.atomic_write(target) as handle:
        handle.write("new\n")
    assert str(info.value).startswith(f"{target}: Read-only file system")
    assert "nothing was written" in str(info.value)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_a_read_only_working_folder_gives_exit_2_naming_the_path_for_every_writer(dataset, run, capsys):
    """/sys refuses every write (EACCES even for root): predict, score, judge's --json, view,
    leaderboard and synth each end with exit 2 naming the path, no traceback."""
    split, preds, results = run
    before = _snapshot(dataset)
    forbidden = Path("/sys/moral-bench-test")
    if os.access("/sys", os.W_OK) and not Path("/sys").is_mount():
        pytest.skip("/sys is writable here")
    base = ("--dataset", dataset, "--config", "stage2", "--split", split)
    cases = [
        ("predict", "--baseline", "oracle", *base, "--out", forbidden / "p.jsonl"),
        ("score", preds, "--dataset", dataset, "--split", split, "--json", forbidden / "r.json"),
        ("view", results, "--dataset", dataset, "--out", forbidden / "site"),
        ("leaderboard", results, "--out", forbidden / "board"),
        ("synth", forbidden / "root", "--scenes", "1"),
        ("compare", results, results, "--json", forbidden / "c.json"),
    ]
    for args in cases:
        code, err, took = _timed(capsys, *args)
        assert code == 2, (args[0], err)
        assert "/sys/moral-bench-test" in err and "internal error" not in err and took < 60
    assert _snapshot(dataset) == before


# --- the default cache ----------------------------------------------------------------------------


@pytest.mark.parametrize("home", ["", "file", "root"])
def test_no_usable_home_names_cache_or_falls_back_never_the_root(tmp_path, monkeypatch, home):
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    if home == "file":
        (tmp_path / "f").write_text("")
        monkeypatch.setenv("HOME", str(tmp_path / "f"))
        with pytest.raises(BadInput, match="no folder for the default cache .*pass --cache FILE"):
            user_cache_dir()
    elif home == "root":
        monkeypatch.setenv("HOME", "/")
        with pytest.raises(BadInput, match="HOME is '/'"):
            user_cache_dir()
    else:
        monkeypatch.setenv("HOME", "")  # empty: the password database's home, never /.cache
        import pwd

        expected = Path(pwd.getpwuid(os.getuid()).pw_dir) / ".cache"
        if expected.parent == Path("/"):
            with pytest.raises(BadInput, match="HOME is empty"):
                user_cache_dir()
        else:
            assert user_cache_dir() == expected


def test_judge_with_home_empty_or_a_file_ends_in_exit_2_or_uses_a_real_home(dataset, run, tmp_path, capsys):
    split, preds, _ = run
    (tmp_path / "f").write_text("")
    env = {**os.environ, "HOME": str(tmp_path / "f"), "MORAL_BENCH_CACHE": ""}
    env.pop("XDG_CACHE_HOME", None)
    env.pop("MORAL_BENCH_CACHE")
    args = [sys.executable, "-m", "moral_bench", "judge", str(preds), "--dataset", str(dataset), "--split", split,
            "--judge-url", "http://127.0.0.1:9/v1", "--out", str(tmp_path / "v.jsonl"), "--no-progress"]  # fmt: skip
    started = time.monotonic()
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and time.monotonic() - started < 120
    assert "no folder for the default cache" in done.stderr and "--cache FILE" in done.stderr
    assert not (tmp_path / "v.jsonl").exists() and not Path("/.cache/moral-bench").exists()


def test_a_cache_folder_that_cannot_be_made_is_bad_input_naming_it(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(BadInput, match=r"cannot create the verdict cache's folder .*pass --cache FILE"):
        ResponseStore(tmp_path / "f" / "sub" / "c.sqlite", what="verdict cache")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]
