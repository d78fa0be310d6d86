"""The build's faster paths, pinned against the ones they replace: the numpy radar read against
the devkit's, the streamed answer + write pass against answering every frame first, LocalRunner.imap
against map, and OpenCV's thread count restored."""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from moral_bench.builders import build, extract, source_checks, worker
from moral_bench.errors import SourceFileError


def _devkit(path: str) -> np.ndarray:
    states = extract._ALL_STATES
    return source_checks.read_radar(
        path, "tok", invalid_states=states, dynprop_states=states, ambig_states=states
    ).points


def _same(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype and a.strides == b.strides
    assert a.tobytes() == b.tobytes()


def test_radar_points_are_the_devkits(synth_root):
    files = sorted(Path(synth_root.dataroot).glob("samples/RADAR_*/*.pcd"))
    assert len(files) >= 100
    rot = np.array([[0.3, -0.9, 0.1], [0.9, 0.3, 0.2], [0.0, 0.1, 1.0]])
    for path in files:
        fast, slow = extract.read_radar_points(str(path), "tok"), _devkit(str(path))
        _same(fast, slow)
        _same(rot @ fast[0:3], rot @ slow[0:3])  # the same layout, so the same products


def _variant(tmp_path: Path, source: Path, name: str, edit) -> str:
    path = tmp_path / f"{name}.pcd"
    path.write_bytes(edit(source.read_bytes()))
    return str(path)


def test_radar_unusual_files_read_or_fail_as_the_devkit(synth_root, tmp_path):
    source = sorted(Path(synth_root.dataroot).glob("samples/RADAR_FRONT/*.pcd"))[0]
    raw = source.read_bytes()
    header_end = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    n = int(raw.split(b"POINTS ")[1].split(b"\n")[0])
    first_nan = bytearray(raw)
    first_nan[header_end : header_end + 4] = struct.pack("=f", float("nan"))
    variants = {
        "crlf": lambda b: b.replace(b"\n", b"\r\n", 11),  # an unusual header: the devkit's read
        "spaces": lambda b: b.replace(b"WIDTH ", b"WIDTH  ", 1),
        "no_trailing_byte": lambda b: b[: header_end + 43 * n],  # the devkit asserts one more
        "truncated": lambda b: b[: header_end + 43 * n - 5],
        "header_only": lambda b: b[:header_end],
        "empty": lambda b: b"",
        "first_point_nan": lambda b: bytes(first_nan),
        "fewer_points": lambda b: b.replace(f"WIDTH {n}\n".encode(), f"WIDTH {n - 1}\n".encode(), 1).replace(
            f"POINTS {n}\n".encode(), f"POINTS {n - 1}\n".encode(), 1
        ),
    }
    outcomes = {}
    for name, edit in variants.items():
        path = _variant(tmp_path, source, name, edit)
        try:
            slow = _devkit(path)
        except SourceFileError as exc:
            with pytest.raises(SourceFileError) as info:
                extract.read_radar_points(path, "tok")
            assert str(info.value) == str(exc)
            outcomes[name] = "error"
            continue
        _same(extract.read_radar_points(path, "tok"), slow)
        outcomes[name] = slow.shape[1]
    assert outcomes["first_point_nan"] == 0 and outcomes["fewer_points"] == n - 1
    assert outcomes["no_trailing_byte"] == outcomes["truncated"] == outcomes["empty"] == "error"
    missing = str(tmp_path / "missing.pcd")
    with pytest.raises(SourceFileError, match="radar file is missing"):
        extract.read_radar_points(missing, "tok")


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


class _MapOnly:
    """A runner whose imap answers every frame before the first is written."""

    def __init__(self, runner):
        self._runner = runner

    def map(self, *args):
        return self._runner.map(*args)

    def imap(self, *args):
        return iter(self._runner.map(*args))

    def close(self):
        self._runner.close()


@pytest.mark.parametrize("workers", [1, 2])
def test_streamed_answers_write_the_same_folder(synth_root, tmp_path, monkeypatch, workers):
    dataroot, version = synth_root
    streamed, spilled = tmp_path / "streamed", tmp_path / "spilled"
    build.build_dataset(dataroot, version, streamed, frames=24, workers=workers, progress=False)
    make = build._make_runner
    monkeypatch.setattr(build, "_make_runner", lambda *a, **k: _MapOnly(make(*a, **k)))
    build.build_dataset(dataroot, version, spilled, frames=24, workers=workers, progress=False)
    assert _digests(streamed) == _digests(spilled)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no spill left


def test_imap_is_map_in_order(synth_root, tmp_path, monkeypatch):
    dataroot, version = synth_root
    source = extract.open_source(dataroot, version)
    tokens = source.sample_tokens()
    splits = {s: source.scene_split(s) for s in source.scenes()}
    init = worker.WorkerInit(str(dataroot), version, "template", {}, 0, str(tmp_path), splits)
    monkeypatch.setattr(worker, "IMAP_AHEAD", 1)  # fewer chunks ahead than there are
    local = worker.Worker(init, source, None)
    for workers in (1, 2):
        runner = worker.LocalRunner(workers, init, local, progress=False)
        try:
            assert list(runner.imap("score", tokens, "score")) == runner.map("score", tokens, "score")
        finally:
            runner.close()


def test_build_restores_opencv_and_blas_threads(synth_root, tmp_path):
    """The build runs OpenCV and BLAS on one thread and gives the caller its counts back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    dataroot, version = synth_root
    before = cv2.getNumThreads()
    cv2.setNumThreads(3)
    seen = []
    original = worker.Worker._process_frame

    def spy(self, frame):
        seen.append(
            (cv2.getNumThreads(), {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})
        )
        return original(self, frame)

    try:
        with threadpool_limits(limits=2, user_api="blas"):
            blas_before = {
                p["filepath"]: p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"
            }
            worker.Worker._process_frame = spy
            build.build_dataset(dataroot, version, tmp_path / "ds", frames=3, progress=False)
            worker.Worker._process_frame = original
            assert cv2.getNumThreads() == 3
            blas_after = {
                p["filepath"]: p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"
            }
            # the BLAS libraries loaded before the build have their counts back
            assert {k: blas_after[k] for k in blas_before} == blas_before
    finally:
        worker.Worker._process_frame = original
        cv2.setNumThreads(before)
    assert seen and all(n == 1 and blas <= {1} for n, blas in seen)


def test_a_worker_pool_forks_with_the_parents_objects_frozen(synth_root, tmp_path):
    """gc.freeze before the fork (the workers' collections leave the parent's pages shared),
    gc.unfreeze when the pool closes; a build without a pool freezes nothing."""
    import gc

    dataroot, version = synth_root
    source = extract.open_source(dataroot, version)
    splits = {s: source.scene_split(s) for s in source.scenes()}
    init = worker.WorkerInit(str(dataroot), version, "template", {}, 0, str(tmp_path), splits)
    gc.unfreeze()  # whatever an earlier test in this process left frozen
    runner = worker.LocalRunner(1, init, worker.Worker(init, source, None), progress=False)
    assert gc.get_freeze_count() == 0
    runner.close()
    runner = worker.LocalRunner(2, init, None, progress=False)
    try:
        assert gc.get_freeze_count() > 0
    finally:
        runner.close()
    assert gc.get_freeze_count() == 0
