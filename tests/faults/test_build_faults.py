"""`build` never destroys its source, never leaves a half folder and never ships a broken dataset.
Each case: the exit code, the message naming the file or option, and that nothing was lost."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from moral_bench.builders import build, folder, staging, worker
from moral_bench.builders.teachers import rejection
from moral_bench.errors import BadInput, TeacherError
from tests.faults.util import cli, digest, first_keyframe_file, leftovers


def _build(dataroot, version, out, *extra):
    return ("build", "--dataroot", dataroot, "--version", version, "--out", out, "--quiet", *extra)


def test_out_equal_to_the_dataroot_is_refused_and_the_source_kept(source, capsys):
    dataroot, version = source
    before = digest(dataroot)
    code, err = cli(capsys, *_build(dataroot, version, dataroot, "--overwrite"))
    assert code == 2
    assert f"--out {dataroot} is the dataroot {dataroot}" in err
    assert digest(dataroot) == before
    assert leftovers(dataroot.parent) == []


def test_out_containing_the_dataroot_is_refused(source, capsys):
    dataroot, version = source
    before = digest(dataroot)
    code, err = cli(capsys, *_build(dataroot, version, dataroot.parent, "--overwrite"))
    assert code == 2
    assert f"--out {dataroot.parent} contains the dataroot" in err
    assert digest(dataroot) == before


def test_out_inside_the_dataroot_is_refused(source, capsys):
    dataroot, version = source
    before = digest(dataroot)
    code, err = cli(capsys, *_build(dataroot, version, dataroot / "ds"))
    assert code == 2
    assert "is inside the dataroot" in err
    assert digest(dataroot) == before and not (dataroot / "ds").exists()


def test_out_through_a_symlink_to_the_dataroot_is_refused(source, tmp_path, capsys):
    dataroot, version = source
    link = tmp_path / "link"
    link.symlink_to(dataroot, target_is_directory=True)
    before = digest(dataroot)
    code, err = cli(capsys, *_build(dataroot, version, link, "--overwrite"))
    assert code == 2 and "is the dataroot" in err
    assert digest(dataroot) == before


def test_overwrite_refuses_a_folder_that_is_not_a_dataset(source, tmp_path, capsys):
    dataroot, version = source
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("years of work")
    code, err = cli(capsys, *_build(dataroot, version, out, "--overwrite"))
    assert code == 2
    assert f"{out} is not a moral-bench dataset folder" in err
    assert (out / "chapter1.tex").read_text() == "years of work"


def test_existing_out_without_overwrite_is_refused(source, tmp_path, capsys):
    dataroot, version = source
    out = tmp_path / "ds"
    out.mkdir()
    code, err = cli(capsys, *_build(dataroot, version, out))
    assert code == 2 and f"{out} already exists" in err


def test_out_under_a_file_is_bad_input_naming_it(source, tmp_path, capsys):
    dataroot, version = source
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    code, err = cli(capsys, *_build(dataroot, version, blocker / "ds"))
    assert code == 2
    assert f"cannot create {blocker}" in err


def test_workers_are_capped_at_the_cpu_count(capsys):
    cpus = len(os.sched_getaffinity(0))
    assert build.cap_workers(cpus) == cpus
    assert capsys.readouterr().err == ""
    assert build.cap_workers(999) == cpus
    assert f"warning: --workers 999 capped at {cpus}, the CPUs available" in capsys.readouterr().err


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_staging_folders_of_the_same_out_are_removed(source, tmp_path, capsys):
    dataroot, version = source
    first_keyframe_file(dataroot, "LIDAR_TOP").write_bytes(b"")  # the build then fails at once
    dead = _dead_pid()
    stale = [
        tmp_path / f".ds.partial-{dead}-abc",
        tmp_path / f".ds.spill-{dead}-def",
        tmp_path / ".ds.old-xyz",
    ]
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = tmp_path / f".ds.partial-{sleeper.pid}-live"  # a build still running: kept
        other = tmp_path / f".other.partial-{dead}-abc"  # another --out's: not ours to remove
        for path in [*stale, live, other]:
            path.mkdir()
            (path / "x.pkl").write_bytes(b"spilled")
        code, _ = cli(capsys, *_build(dataroot, version, tmp_path / "ds"))
        assert code == 2
        assert not any(p.exists() for p in stale)
        assert live.exists() and other.exists()
        assert leftovers(tmp_path) == sorted([live.name, other.name])  # and the failed build left none
    finally:
        sleeper.kill()
        sleeper.wait()


@pytest.mark.parametrize("when", ["partial made", "spill made", "both made"])
def test_ctrl_c_as_the_staging_folders_are_made_leaves_none(source, tmp_path, monkeypatch, when):
    """An interrupt right after a hidden staging folder is made, before the build works in it,
    leaves neither the .partial nor the .spill folder behind."""
    dataroot, version = source
    make = staging._staging_dir

    def interrupted(out, kind, made=None):
        path = make(out, kind, made)
        if when == f"{kind} made":
            raise KeyboardInterrupt
        return path

    def threads():
        raise KeyboardInterrupt

    monkeypatch.setattr(staging, "_staging_dir", interrupted)
    if when == "both made":
        monkeypatch.setattr(worker, "single_threaded", threads)
    with pytest.raises(KeyboardInterrupt):
        build.build_dataset(dataroot, version, tmp_path / "ds", frames=2, progress=False)
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()


_ORPHAN_SCRIPT = textwrap.dedent(
    """
    import multiprocessing, os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from moral_bench.builders import worker
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"), initializer=worker.die_with_parent)
    print(pool.submit(os.getpid).result(), flush=True)
    time.sleep(60)
    """
)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as fh:
            state = next(line for line in fh if line.startswith("State:"))
    except FileNotFoundError:
        return True
    return "Z" in state.split()[1]  # a zombie has exited; only its parent entry remains


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux")
def test_workers_die_with_their_parent():
    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    assert not _gone(worker)
    parent.send_signal(signal.SIGKILL)  # no cleanup runs in the parent
    parent.wait()
    deadline = time.monotonic() + 5.0
    while not _gone(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(worker)


def test_full_disk_while_writing_shards_leaves_nothing(source, tmp_path, monkeypatch):
    dataroot, version = source

    def full(self):
        part = self.root / self.config / f".{self.split}-00000.partial"
        part.write_bytes(b"PAR1")  # a partly written shard, as a full disk leaves one
        raise OSError(errno.ENOSPC, "No space left on device", str(part))

    monkeypatch.setattr(folder.ShardWriter, "_flush", full)
    before = digest(dataroot)
    with pytest.raises(
        BadInput, match=r"\.train-00000\.partial: No space left on device; the build left nothing"
    ):
        build.build_dataset(dataroot, version, tmp_path / "ds", frames=2, progress=False)
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()
    assert digest(dataroot) == before


def test_full_disk_while_spilling_leaves_no_tmp_file(source, tmp_path, monkeypatch):
    dataroot, version = source

    def full(obj, fh, protocol=None):
        fh.write(b"\x80\x05partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(worker.pickle, "dump", full)
    with pytest.raises(BadInput, match="No space left on device; the build left nothing behind"):
        build.build_dataset(dataroot, version, tmp_path / "ds", frames=2, progress=False)
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()


def test_a_teacher_that_answers_nothing_usable_fails_the_build(source, tmp_path, monkeypatch, capsys):
    dataroot, version = source
    monkeypatch.setattr(rejection, "check", lambda question, output: ["tag_missing"])
    with pytest.raises(TeacherError) as info:
        build.build_dataset(dataroot, version, tmp_path / "ds", frames=2, progress=False)
    message = str(info.value)
    assert "teacher template: no stage-2 answer was accepted in split(s)" in message
    assert "rejections: tag_missing " in message
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()


def test_skip_bad_frames_drops_the_keyframe_and_lists_it(source, tmp_path, capsys):
    dataroot, version = source
    bad = first_keyframe_file(dataroot, "LIDAR_TOP")
    bad.write_bytes(bad.read_bytes()[:-7])  # truncated mid-point
    out = tmp_path / "ds"
    out.mkdir()  # an empty folder: --overwrite may replace it
    code, err = cli(
        capsys, *_build(dataroot, version, out, "--frames", "3", "--skip-bad-frames", "--overwrite")
    )
    assert code == 0, err
    manifest = json.loads((out / "manifest.json").read_text())
    rel = bad.relative_to(dataroot).as_posix()
    [skipped] = manifest["skipped_frames"]
    assert skipped["file"] == rel and skipped["frame_id"] == "scene-0001_000"
    assert "is not a whole number of 20-byte points" in skipped["problem"]
    assert skipped["sample_token"] not in [t for s in manifest["splits"].values() for t in s]
    assert sum(len(s) for s in manifest["splits"].values()) == 3
    card = (out / "README.md").read_text()
    assert (
        f"1 keyframe(s) were dropped (--skip-bad-frames) for a bad source file:\n  `{skipped['sample_token']}`: `{rel}`"
        in card
    )
    assert cli(capsys, "verify", out)[0] == 0
    assert leftovers(tmp_path) == []


def _options(url: str, model: str = "m") -> dict:
    return {"base_url": url, "model": model, "api_key": "sk-never-shown"}


def test_a_teacher_endpoint_that_refuses_connections_fails_up_front(source, tmp_path):
    import socket

    dataroot, version = source
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{s.getsockname()[1]}/v1"
    started = time.monotonic()
    with pytest.raises(TeacherError) as info:
        build.build_dataset(
            dataroot, version, tmp_path / "ds", teacher="openai", teacher_options=_options(url)
        )
    assert time.monotonic() - started < build.ENDPOINT_CHECK_TIMEOUT_S
    assert f"teacher endpoint {url}: cannot connect for GET /models (APIConnectionError)" in str(info.value)
    assert "sk-never-shown" not in str(info.value)
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()


def test_a_teacher_endpoint_that_never_answers_fails_within_seconds(source, tmp_path, monkeypatch):
    import socket

    dataroot, version = source
    monkeypatch.setattr(build, "ENDPOINT_CHECK_TIMEOUT_S", 0.5)
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)  # the kernel accepts connections; nobody ever answers
        url = f"http://127.0.0.1:{server.getsockname()[1]}/v1"
        started = time.monotonic()
        with pytest.raises(TeacherError, match=r"no answer to GET /models within 0\.5 s"):
            build.build_dataset(
                dataroot, version, tmp_path / "ds", teacher="openai", teacher_options=_options(url)
            )
        assert time.monotonic() - started < 5.0


def test_a_teacher_model_that_is_not_served_fails_up_front(source, tmp_path):
    from tests.fake_openai import FakeOpenAI, Reply

    dataroot, version = source
    with FakeOpenAI(lambda request, index: Reply(content="x"), model="served-model") as server:
        with pytest.raises(
            TeacherError, match=r"teacher model 'other' is not served at .*; served: served-model"
        ):
            build.build_dataset(
                dataroot,
                version,
                tmp_path / "ds",
                teacher="openai",
                teacher_options=_options(server.base_url, "other"),
            )
        assert list(server.requests) == []  # nothing was asked


def test_an_overwrite_that_cannot_move_the_old_folder_keeps_it(source, tmp_path, monkeypatch, capsys):
    dataroot, version = source
    out = tmp_path / "ds"
    assert cli(capsys, *_build(dataroot, version, out, "--frames", "2"))[0] == 0
    before = digest(out)
    from moral_bench import outputs

    real_rename = outputs.rename_noreplace  # the build publishes with a rename that never replaces

    def read_only(src, dst):
        if os.fspath(src) == os.fspath(out):  # moving a read-only folder to another parent
            raise PermissionError(errno.EACCES, "Permission denied", os.fspath(src))
        real_rename(src, dst)

    monkeypatch.setattr(outputs, "rename_noreplace", read_only)
    code, err = cli(capsys, *_build(dataroot, version, out, "--frames", "2", "--overwrite"))
    assert code == 2
    assert f"{out}: Permission denied; the build left nothing behind" in err
    assert digest(out) == before and leftovers(tmp_path) == []


def test_teacher_requests_without_reply_fail_the_build_naming_the_endpoint(source, tmp_path):
    from tests.fake_openai import FakeOpenAI, Reply

    dataroot, version = source
    key = "sk-echoed-by-the-server"
    echo = Reply(
        status=503, body='{"error": {"message": "overloaded; you sent Authorization: Bearer ' + key + '"}}'
    )
    with FakeOpenAI(lambda request, index: echo, model="m") as server:
        options = {**_options(server.base_url), "api_key": key, "max_retries": 0}
        with pytest.raises(TeacherError) as info:
            build.build_dataset(
                dataroot, version, tmp_path / "ds", frames=2, teacher="openai", teacher_options=options
            )
    message = str(info.value)
    assert f"teacher openai at {server.base_url}: " in message
    assert "requests got no reply after every retry (last error: InternalServerError: " in message
    assert key not in message and "Bearer ***" in message
    assert "rejections" not in message  # a transport failure, not a content rejection
    assert leftovers(tmp_path) == [] and not (tmp_path / "ds").exists()
