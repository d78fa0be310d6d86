"""The source index (builders/source_index.py) against the devkit, the reference reader: equal
Frames field by field (ego pose included) on the synthetic source and on a real-format one,
the same SourceFileError at the same point for bad records and files, the same bytes of a build
through either reader on either engine, and the Source methods other code reads with the same
meaning."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from moral_bench.builders import build, extract, select, source_index
from moral_bench.errors import DatasetError, SourceFileError
from moral_bench.records import Frame

SOME = 20  # of the session source's 24 keyframes: the score pass runs too


def _same(a, b, where: str = "frame") -> None:
    """a == b field by field, arrays by dtype, shape and every value, floats exactly (NaN = NaN)."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple | list):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def _indexed(dataroot, version, tmp_path) -> source_index.IndexSource:
    folder = source_index.ensure_index(dataroot, version, tmp_path / "index")
    return source_index.IndexSource(Path(dataroot), version, folder)


def _assert_same_source(index, devkit) -> int:
    assert index.sample_tokens() == devkit.sample_tokens()
    assert index.scenes() == devkit.scenes()
    assert [index.scene_split(s) for s in index.scenes()] == [devkit.scene_split(s) for s in devkit.scenes()]
    for token in devkit.sample_tokens():
        assert index.frame_index(token) == devkit.frame_index(token)
    n = 0
    for a, b in zip(index.frames(), devkit.frames(), strict=True):
        _same(a, b, f"frame {b.sample_token}")
        n += 1
    return n


def test_index_frames_equal_the_devkit_frames_on_the_synthetic_source(synth_root, tmp_path):
    dataroot, version = synth_root
    index, devkit = _indexed(dataroot, version, tmp_path), extract.open_source(dataroot, version)
    assert _assert_same_source(index, devkit) == 24
    frame = index.frame(devkit.sample_tokens()[5])
    assert frame.ego_pose is not None and len(frame.ego_pose) == 7 and frame.objects and frame.radar
    # a subset, asked in any order, comes in source order
    tokens = devkit.sample_tokens()
    assert [f.sample_token for f in index.frames([tokens[9], tokens[2]])] == [tokens[2], tokens[9]]


def _real_format(synth_root, dest: Path) -> Path:
    """The session source laid out as nuScenes v1.0-trainval: its scenes renamed to official
    names (scene-0161 is on the devkit's CAN bus blacklist, scene-0003 is official val), no
    splits.json (the official split applies), one keyframe without its RADAR_BACK_LEFT file,
    integer numbers where JSON writers drop the fraction, and ego poses pitched and rolled."""
    src, _ = synth_root
    for sub in ("samples", "maps"):
        os.symlink(src / sub, dest / sub)
    tables = {
        p.stem: json.loads(p.read_text()) for p in (src / "v1.0-synth").glob("*.json") if p.stem != "splits"
    }
    names = {
        s["name"]: n
        for s, n in zip(
            sorted(tables["scene"], key=lambda s: s["name"]),
            ("scene-0001", "scene-0003", "scene-0161"),
            strict=True,
        )
    }
    for s in tables["scene"]:
        s["name"] = names[s["name"]]
    (dest / "can_bus").mkdir()
    for p in (src / "can_bus").iterdir():
        scene, _, rest = p.name.partition("_")
        shutil.copy(p, dest / "can_bus" / f"{names[scene]}_{rest}")
    first_radar = sorted(
        (r for r in tables["sample_data"] if r["is_key_frame"] and "/RADAR_BACK_LEFT/" in r["filename"]),
        key=lambda r: r["timestamp"],
    )[3]
    tables["sample_data"] = [r for r in tables["sample_data"] if r["token"] != first_radar["token"]]
    tilt = [0.9990482, 0.0261769, -0.0348995, 0.0]  # about 3 degrees of roll and 4 of pitch
    for p in tables["ego_pose"]:
        w, _, _, z = p["rotation"]
        q0 = np.array([w, 0.0, 0.0, z])
        qw, qx, qy, qz = tilt
        p["rotation"] = [
            q0[0] * qw - q0[3] * qz, q0[0] * qx - q0[3] * qy, q0[0] * qy + q0[3] * qx, q0[0] * qz + q0[3] * qw,
        ]  # fmt: skip
        p["translation"][2] = 0  # an integer, as a JSON writer gives 0.0
    for c in tables["calibrated_sensor"]:
        c["translation"] = [int(v) if float(v).is_integer() else v for v in c["translation"]]
    version = dest / "v1.0-trainval"
    version.mkdir()
    for name, rows in tables.items():
        (version / f"{name}.json").write_text(json.dumps(rows))
    return dest


@pytest.fixture(scope="module")
def real_format(synth_root, tmp_path_factory):
    return _real_format(synth_root, tmp_path_factory.mktemp("real-format"))


def test_index_frames_equal_the_devkit_frames_on_a_real_format_source(real_format, tmp_path):
    index = _indexed(real_format, "v1.0-trainval", tmp_path)
    devkit = extract.open_source(real_format, "v1.0-trainval")
    assert _assert_same_source(index, devkit) == 24
    assert [index.scene_split(s) for s in index.scenes()] == ["train", "val", "train"]  # official split
    sources = {f.scene: f.telemetry.source for f in index.frames()}
    assert sources == {"scene-0001": "can_bus", "scene-0003": "can_bus", "scene-0161": "ego_pose"}
    channels = [{d.channel for d in f.radar} for f in index.frames()]
    assert any("RADAR_BACK_LEFT" not in c for c in channels)


def _poisoned(synth_root, dest: Path) -> tuple[Path, str, dict]:
    """A copy of the session source (tables copied, sensor files linked) with bad records."""
    src, version = synth_root
    _linked_copy(src, dest, version)
    root = dest / version
    samples = json.loads((root / "sample.json").read_text())
    ordered = extract.open_source(src, version).sample_tokens()
    data = json.loads((root / "sample_data.json").read_text())
    lidar = {r["sample_token"]: r for r in data if r["is_key_frame"] and "/LIDAR_TOP/" in r["filename"]}
    radar = {r["sample_token"]: r for r in data if r["is_key_frame"] and "/RADAR_FRONT/" in r["filename"]}
    bad = {"annotation": ordered[1], "radar_pose": ordered[4], "both": ordered[7], "lidar_cs": ordered[10]}
    anns = json.loads((root / "sample_annotation.json").read_text())
    for key in ("annotation", "both"):
        row = next(a for a in anns if a["sample_token"] == bad[key])
        row["translation"] = [math.nan, 0.0, 0.0]
    (root / "sample_annotation.json").write_text(json.dumps(anns))
    poses = json.loads((root / "ego_pose.json").read_text())
    next(p for p in poses if p["token"] == radar[bad["radar_pose"]]["ego_pose_token"])["rotation"] = [
        0,
        0,
        0,
        0,
    ]
    (root / "ego_pose.json").write_text(json.dumps(poses))
    cal = json.loads((root / "calibrated_sensor.json").read_text())
    lidar_cs = lidar[bad["lidar_cs"]]["calibrated_sensor_token"]  # shared by its scene's LiDAR keyframes
    next(c for c in cal if c["token"] == lidar_cs)["translation"] = [0.9, math.inf, 1.8]
    (root / "calibrated_sensor.json").write_text(json.dumps(cal))
    # the keyframe with a bad annotation also has an empty LiDAR file: the file is read (and named) first
    path = dest / lidar[bad["both"]]["filename"]
    path.unlink()
    path.write_bytes(b"")
    assert samples
    return dest, version, bad


def _linked_copy(src: Path, dest: Path, version: str) -> None:
    """A copy of a dataroot whose sensor files are hard links and whose tables are real copies
    (so rewriting a table leaves the original alone)."""
    shutil.copytree(src, dest, copy_function=os.link, ignore=shutil.ignore_patterns(version))
    shutil.copytree(src / version, dest / version)


def _outcome(source, token: str):
    try:
        return source.frame(token)
    except SourceFileError as exc:
        return (str(exc), exc.path, exc.sample_token, exc.problem)


def test_bad_records_and_files_raise_the_same_error_at_the_same_point(synth_root, tmp_path):
    dataroot, version, bad = _poisoned(synth_root, tmp_path / "bad")
    index, devkit = _indexed(dataroot, version, tmp_path), extract.open_source(dataroot, version)
    failed = 0
    for token in devkit.sample_tokens():
        a, b = _outcome(index, token), _outcome(devkit, token)
        if isinstance(b, Frame):
            _same(a, b, token)
        else:
            assert a == b
            failed += 1
    assert failed >= 4  # the four bad keyframes (and those sharing the bad calibration)
    message, path, _, problem = _outcome(index, bad["both"])
    assert problem == "LiDAR file is empty (0 bytes)" and "/LIDAR_TOP/" in path
    assert _outcome(index, bad["annotation"])[1] == str(dataroot / version / "sample_annotation.json")
    assert "ego_pose" in _outcome(index, bad["radar_pose"])[3]


def test_skip_bad_frames_builds_the_same_bytes_through_either_reader(synth_root, tmp_path):
    dataroot, version, _ = _poisoned(synth_root, tmp_path / "bad")
    kw = {"frames": SOME, "progress": False, "skip_bad_frames": True}
    build.build_dataset(dataroot, version, tmp_path / "index", **kw)
    build.build_dataset(dataroot, version, tmp_path / "devkit", reader="devkit", **kw)
    assert _files(tmp_path / "index") == _files(tmp_path / "devkit")
    skipped = json.loads((tmp_path / "index" / "manifest.json").read_text())["skipped_frames"]
    assert len(skipped) >= 4


def _files(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_builds_are_byte_identical_between_readers_and_workers(synth_root, tmp_path):
    dataroot, version = synth_root
    runs = {
        "devkit-1": {"reader": "devkit", "workers": 1},
        "index-1": {"workers": 1},
        "index-2": {"workers": 2},
    }
    for name, kw in runs.items():
        build.build_dataset(dataroot, version, tmp_path / name, frames=SOME, progress=False, **kw)
    reference = _files(tmp_path / "devkit-1")
    assert all(_files(tmp_path / name) == reference for name in runs)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(runs)  # the index went with the staging


def test_objects_only_frames_and_temporal_builds_are_the_same_through_either_reader(synth_root, tmp_path):
    """The temporal pass reads the outcome's future keyframes objects-only (sensors=False): both
    readers give the same Frames without a sensor file, and a --temporal build the same bytes."""
    dataroot, version = synth_root
    index, devkit = _indexed(dataroot, version, tmp_path / "ix"), extract.open_source(dataroot, version)
    for token in devkit.sample_tokens():
        light = index.frame(token, sensors=False)
        _same(light, devkit.frame(token, sensors=False), f"objects-only frame {token}")
        assert len(light.lidar) == 0 and light.radar == () and light.cameras == {} and light.objects
    kw = {"frames": SOME, "progress": False, "temporal": True}
    build.build_dataset(dataroot, version, tmp_path / "devkit", reader="devkit", **kw)
    build.build_dataset(dataroot, version, tmp_path / "index", workers=2, **kw)
    reference = _files(tmp_path / "devkit")
    assert any(name.startswith("stage2-temporal/") for name in reference)
    assert _files(tmp_path / "index") == reference


@pytest.mark.slow
def test_ray_build_through_the_index_is_byte_identical(synth_root, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed: pip install 'moral-bench[ray]'")
    pytest.importorskip("ray.data", reason="ray[data] is not installed: pip install 'moral-bench[ray]'")
    import ray

    from moral_bench.builders import engine_ray

    dataroot, version = synth_root
    build.build_dataset(dataroot, version, tmp_path / "devkit", frames=SOME, progress=False, reader="devkit")
    if ray.is_initialized():
        ray.shutdown()
    engine_ray.start_local(num_cpus=2, spill_dir=str(tmp_path / "ray-objects"))
    try:
        build.build_dataset(
            dataroot, version, tmp_path / "ray", frames=SOME, workers=2, progress=False, engine="ray"
        )
    finally:
        ray.shutdown()
    assert _files(tmp_path / "ray") == _files(tmp_path / "devkit")


def test_index_is_reused_by_key_and_rebuilt_when_a_table_changes(synth_root, tmp_path):
    src, version = synth_root
    dataroot = tmp_path / "src"
    _linked_copy(src, dataroot, version)
    first = source_index.ensure_index(dataroot, version, tmp_path / "index")
    stamp = (first / "keyframes.arrow").stat().st_mtime_ns
    assert source_index.ensure_index(dataroot, version, tmp_path / "index") == first
    assert (first / "keyframes.arrow").stat().st_mtime_ns == stamp
    meta = json.loads((first / "meta.json").read_text())
    assert meta["key"] == source_key_by_hand(dataroot, version) and meta["keyframes"] == 24
    table = dataroot / version / "sample.json"
    data = table.read_text()
    table.write_text(data + "\n")
    second = source_index.ensure_index(dataroot, version, tmp_path / "index")
    assert second != first and sorted(p.name for p in (tmp_path / "index").iterdir()) == sorted(
        [first.name, second.name]
    )


def source_key_by_hand(dataroot: Path, version: str) -> str:
    """The key as its docstring defines it, computed apart."""
    h = hashlib.sha256(f"moral-bench/source-index/v1\0{version}\0".encode())
    names = [f"{version}/{t}.json" for t in extract.NUSCENES_TABLES] + [f"{version}/splits.json"]
    names += sorted(
        f"can_bus/{p.name}"
        for p in (dataroot / "can_bus").iterdir()
        if p.name.endswith(("_pose.json", "_steeranglefeedback.json"))
    )
    for name in names:
        h.update(f"{name}\0{hashlib.sha256((dataroot / name).read_bytes()).hexdigest()}\0".encode())
    return h.hexdigest()


def test_index_source_pickles_and_reads_no_devkit(synth_root, tmp_path):
    dataroot, version = synth_root
    index = _indexed(dataroot, version, tmp_path)
    again = pickle.loads(pickle.dumps(index))
    token = index.sample_tokens()[3]
    _same(again.frame(token), index.frame(token))
    code = (
        "import sys\nfrom moral_bench.builders import source_index\n"
        f"s = source_index.open_index({str(dataroot)!r}, {version!r}, {str(index.index_dir)!r})\n"
        "f = s.frame(s.sample_tokens()[0])\n"
        "print(len(f.objects), 'nuscenes.nuscenes' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == [str(len(index.frame(index.sample_tokens()[0]).objects)), "False"]


def test_errors_of_the_index_path_name_the_problem(synth_root, tmp_path):
    dataroot, version = synth_root
    index = _indexed(dataroot, version, tmp_path)
    with pytest.raises(DatasetError, match=r"sample token 'nope' is not in "):
        index.frame("nope")
    with pytest.raises(DatasetError, match=r"scene 'scene-9999' is in neither the train nor the val split"):
        index.scene_split("scene-9999")
    with pytest.raises(DatasetError, match=r"v1.0-mini/ is missing"):
        source_index.ensure_index(dataroot, "v1.0-mini", tmp_path / "index")


def test_select_top_streams_and_equals_the_sorted_prefix():
    scores = [3.0, 1.0, 3.0, 2.0, 3.0, 0.5, 2.0]
    cands = [select.Candidate(f"t{9 - i}", "scene-0001", i, s) for i, s in enumerate(scores)]
    top = select.select_top(iter(cands), 4)  # an iterator: the score pass as it streams
    assert [c.sample_token for c in top] == ["t5", "t7", "t9", "t3"]  # 3.0 by token, then 2.0's smaller token


def test_trainval_sized_source_is_nuscenes_format_and_reads_the_same_both_ways(tmp_path):
    """builders/synth_trainval.py at a small size: official scene names and split, sweeps at each
    sensor's rate, filler annotations far away, keyframe files hard links into the pool."""
    from moral_bench.builders.synth_trainval import VERSION, write_trainval

    root = tmp_path / "tv"
    report = write_trainval(root, scenes=20, samples_per_scene=3, annotations=2_000, progress=False)
    assert (report.scenes, report.keyframes) == (20, 60)
    # per scene and channel 2 gaps of 0.5 s: LiDAR 9 sweeps a gap, radar 6 (x5), cameras 5 (x6)
    assert report.sample_data == 20 * (3 * 12 + 2 * (9 + 5 * 6 + 6 * 5))
    devkit = extract.open_source(root, VERSION)
    index = _indexed(root, VERSION, tmp_path)
    assert index.sample_tokens() == devkit.sample_tokens()
    assert len(index.scenes()) == 20 and [index.scene_split(s) for s in index.scenes()].count("val") == 4
    assert index.scene_split("scene-0003") == devkit.scene_split("scene-0003") == "val"
    for token in devkit.sample_tokens()[::7]:
        _same(index.frame(token), devkit.frame(token), token)
    frame = devkit.frame(devkit.sample_tokens()[1])
    assert os.stat(frame.cameras["CAM_FRONT"]).st_nlink >= 2  # a link into the pool
    far = [o for o in frame.objects if o.num_lidar_pts == 0 and o.distance_m > 250]
    assert far and not any(o.visible for o in far)


def test_build_command_keeps_the_index_in_index_dir_and_takes_the_devkit_reader(synth_root, tmp_path, capsys):
    """`build --index-dir D` leaves the index in D (keyed by the source's digests) for the next
    build to reuse; `--reader devkit` writes the same folder; a bad --reader is a usage error."""
    from moral_bench.cli import main

    dataroot, version = synth_root
    common = ["build", "--dataroot", str(dataroot), "--version", version, "--frames", "6", "--quiet"]
    first = main([*common, "--out", str(tmp_path / "a"), "--index-dir", str(tmp_path / "ix")])
    assert first == 0
    [kept] = list((tmp_path / "ix").iterdir())
    stamp = (kept / "keyframes.arrow").stat().st_mtime_ns
    again = main([*common, "--out", str(tmp_path / "b"), "--index-dir", str(tmp_path / "ix")])
    assert again == 0
    assert (
        list((tmp_path / "ix").iterdir()) == [kept] and (kept / "keyframes.arrow").stat().st_mtime_ns == stamp
    )
    devkit = main([*common, "--out", str(tmp_path / "c"), "--reader", "devkit"])
    assert devkit == 0
    assert _files(tmp_path / "a") == _files(tmp_path / "b") == _files(tmp_path / "c")
    bad = main([*common, "--out", str(tmp_path / "d"), "--reader", "pandas"])
    assert bad == 2 and "--reader" in capsys.readouterr().err and not (tmp_path / "d").exists()
