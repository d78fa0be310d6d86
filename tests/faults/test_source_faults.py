"""Damaged source files stop the build with exit 2 naming the file and the sample token, before
any dataset folder exists; the rest of the source stays untouched.

Each case damages one file of the first keyframe (the first a build reads), so the build fails
at once."""

from __future__ import annotations

import json
import math
import time

import pytest

from moral_bench.builders import source_checks
from tests.faults.util import cli, digest, first_keyframe_file, leftovers, sample_token_of


def _truncate(path, size):
    path.write_bytes(path.read_bytes()[:size])


def _radar_line(path, old: bytes, new: bytes):
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, 1))


def _radar_points(path) -> int:
    header = path.read_bytes().split(b"DATA binary\n")[0]
    return int(header.split(b"\nPOINTS ")[1].split(b"\n")[0])


# (case, channel, damage(path), expected words of the message)
CASES = [
    ("empty_lidar", "LIDAR_TOP", lambda p: p.write_bytes(b""), "LiDAR file is empty (0 bytes)"),
    (
        "truncated_lidar",
        "LIDAR_TOP",
        lambda p: _truncate(p, 20 * 100 + 7),
        f"truncated or malformed LiDAR file: {20 * 100 + 7} bytes is not a whole number of 20-byte points",
    ),
    ("missing_lidar", "LIDAR_TOP", lambda p: p.unlink(), "LiDAR file is missing"),
    ("empty_cam_front", "CAM_FRONT", lambda p: p.write_bytes(b""), "CAM_FRONT image file is empty (0 bytes)"),
    (
        "truncated_cam_front",
        "CAM_FRONT",
        lambda p: _truncate(p, 2000),
        "CAM_FRONT image does not decode as a JPEG (image file is truncated",
    ),
    (
        "png_as_cam_back",
        "CAM_BACK",
        lambda p: p.write_bytes(
            bytes.fromhex(
                "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
                "1f15c4890000000d4944415478da63f8ffff3f0005fe02fea7d6a4c30000000049454e44ae426082"
            )
        ),
        "CAM_BACK image is PNG, expected a JPEG",
    ),
    ("missing_radar", "RADAR_FRONT", lambda p: p.unlink(), "radar file is missing"),
    (
        "radar_header_line_out_of_place",
        "RADAR_FRONT",
        lambda p: _radar_line(p, b"VERSION 0.7\n", b"VERSON 0.7\n"),
        "malformed radar header: line 2 must start with 'VERSION', got 'VERSON 0.7'",
    ),
    (
        "radar_header_not_binary",
        "RADAR_FRONT_LEFT",
        lambda p: _radar_line(p, b"DATA binary\n", b"DATA ascii\n"),
        "malformed radar header: expected DATA binary",
    ),
    (
        "radar_too_few_points",
        "RADAR_FRONT",
        lambda p: _truncate(p, len(p.read_bytes().split(b"DATA binary\n")[0]) + 12 + 43 + 10),
        "too few radar points: the header declares",
    ),
]


@pytest.mark.parametrize(("case", "channel", "damage", "expected"), CASES, ids=[c[0] for c in CASES])
def test_a_damaged_sensor_file_is_named_with_its_sample(
    source, tmp_path, capsys, case, channel, damage, expected
):
    dataroot, version = source
    bad = first_keyframe_file(dataroot, channel)
    token = sample_token_of(dataroot, version, bad)
    damage(bad)
    before = digest(dataroot)
    out = tmp_path / "ds"
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", out, "--quiet")
    assert code == 2, err
    assert f"{bad} (sample {token}): {expected}" in err
    assert "pass --skip-bad-frames" in err
    assert "internal error" not in err
    assert not out.exists() and leftovers(tmp_path) == []
    assert digest(dataroot) == before


def test_radar_too_few_points_message_counts_the_points(source):
    dataroot, _ = source
    path = first_keyframe_file(dataroot, "RADAR_FRONT")
    n = _radar_points(path)
    header = len(path.read_bytes().split(b"DATA binary\n")[0]) + len(b"DATA binary\n")
    _truncate(path, header + 2 * 43 + 5)  # two whole 43-byte points and a piece of the third
    with pytest.raises(source_checks.SourceFileError) as info:
        source_checks.read_radar(path, "tok")
    assert info.value.problem == (
        f"too few radar points: the header declares {n} points of 43 bytes ({n * 43} bytes) "
        f"but the file holds {2 * 43 + 5} bytes of data (2 whole points)"
    )


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("translation", [math.nan, 0.0, 0.0], '"translation" must be finite numbers, got [nan, 0.0, 0.0]'),
        ("size", [1.8, math.inf, 1.5], '"size" must be finite numbers, got [1.8, inf, 1.5]'),
        (
            "size",
            [1.8, 0.0, 1.5],
            '"size" must be positive (width, length, height in m), got [1.8, 0.0, 1.5]',
        ),
        ("rotation", None, '"rotation" must be finite numbers, got None'),
    ],
)
def test_a_non_finite_annotation_is_named(source, tmp_path, capsys, field, value, expected):
    dataroot, version = source
    table = dataroot / version / "sample_annotation.json"
    rows = json.loads(table.read_text())
    first_sample = json.loads((dataroot / version / "scene.json").read_text())
    first_sample = min(first_sample, key=lambda s: s["name"])["first_sample_token"]
    row = next(r for r in rows if r["sample_token"] == first_sample)
    row[field] = value
    table.write_text(json.dumps(rows))  # json writes NaN/Infinity, as a broken exporter would
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds")
    assert code == 2, err
    assert f"{table} (sample {first_sample}): annotation {row['token']}: {expected}" in err
    assert not (tmp_path / "ds").exists() and leftovers(tmp_path) == []


def test_malformed_table_json_is_named(source, tmp_path, capsys):
    dataroot, version = source
    _truncate(dataroot / version / "sample.json", 100)
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds")
    assert code == 2
    assert f"{dataroot / version}: malformed nuScenes tables: sample.json: invalid JSON" in err
    assert not (tmp_path / "ds").exists() and leftovers(tmp_path) == []


def test_a_missing_table_is_named(source, tmp_path, capsys):
    dataroot, version = source
    (dataroot / version / "ego_pose.json").unlink()
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds")
    assert code == 2
    assert "nuScenes tables missing: ego_pose.json" in err


def _first_keyframe(dataroot, version) -> tuple[dict, dict]:
    """(sample, its LIDAR_TOP sample_data) of the first keyframe of the first scene."""
    scenes = json.loads((dataroot / version / "scene.json").read_text())
    token = min(scenes, key=lambda s: s["name"])["first_sample_token"]
    sample_data = json.loads((dataroot / version / "sample_data.json").read_text())
    lidar = next(d for d in sample_data if d["sample_token"] == token and "/LIDAR_TOP/" in d["filename"])
    return {"token": token}, lidar


def _poison(table, token: str, field: str, value) -> dict:
    rows = json.loads(table.read_text())
    row = next(r for r in rows if r["token"] == token)
    row[field] = value
    table.write_text(json.dumps(rows))  # json writes NaN, as a broken exporter would
    return row


@pytest.mark.parametrize(
    ("table", "field", "value", "expected"),
    [
        (
            "ego_pose",
            "translation",
            [math.nan, 0.0, 0.0],
            '"translation" must be 3 finite numbers (x, y, z in m), got [nan, 0.0, 0.0]',
        ),
        (
            "ego_pose",
            "rotation",
            [0.0, 0.0, 0.0, 0.0],
            '"rotation" must be 4 finite numbers (a quaternion w, x, y, z; not all zero)',
        ),
        ("calibrated_sensor", "translation", [0.9, math.inf, 1.8], '"translation" must be 3 finite numbers'),
        ("calibrated_sensor", "rotation", [math.nan, 0.0, 0.0, 1.0], '"rotation" must be 4 finite numbers'),
    ],
)
def test_a_non_finite_pose_or_calibration_is_named_and_skipped_alone(
    source, tmp_path, capsys, table, field, value, expected
):
    """Before: `internal error: ValueError: cannot convert float NaN to integer` (exit 1). After:
    exit 2 naming the table, the record and the keyframe; --skip-bad-frames drops only the
    keyframes that read the record."""
    dataroot, version = source
    sample, lidar = _first_keyframe(dataroot, version)
    path = dataroot / version / f"{table}.json"
    token = lidar["ego_pose_token"] if table == "ego_pose" else lidar["calibrated_sensor_token"]
    _poison(path, token, field, value)
    before = digest(dataroot)
    started = time.monotonic()
    code, err = cli(
        capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds", "--quiet"
    )
    assert code == 2 and time.monotonic() - started < 60, err
    assert (
        f"{path} (sample {sample['token']}): {table} {token}: {expected}" in err
        and "internal error" not in err
    )
    assert not (tmp_path / "ds").exists() and leftovers(tmp_path) == [] and digest(dataroot) == before
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds",
                    "--quiet", "--skip-bad-frames")  # fmt: skip
    assert code == 0, err
    skipped = json.loads((tmp_path / "ds" / "manifest.json").read_text())["skipped_frames"]
    users = {
        d["sample_token"]
        for d in json.loads((dataroot / version / "sample_data.json").read_text())
        if d["is_key_frame"] and token in (d["ego_pose_token"], d["calibrated_sensor_token"])
    }
    # a keyframe reading the record (its own LIDAR_TOP or a sensor with that calibration) is dropped
    assert {s["sample_token"] for s in skipped} <= users | {sample["token"]}
    assert sample["token"] in {s["sample_token"] for s in skipped}
    assert all(s["file"] == f"{version}/{table}.json" for s in skipped)


def test_a_nan_in_the_can_bus_is_named_and_skipped_alone(source, tmp_path, capsys):
    dataroot, version = source
    sample, _ = _first_keyframe(dataroot, version)
    scene = min(json.loads((dataroot / version / "scene.json").read_text()), key=lambda s: s["name"])["name"]
    can = dataroot / "can_bus" / f"{scene}_pose.json"
    stamp = next(
        s
        for s in json.loads((dataroot / version / "sample.json").read_text())
        if s["token"] == sample["token"]
    )["timestamp"]
    messages = json.loads(can.read_text())
    nearest = min(messages, key=lambda m: abs(m["utime"] - stamp))
    nearest["vel"][0] = math.nan
    can.write_text(json.dumps(messages))
    started = time.monotonic()
    code, err = cli(
        capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds", "--quiet"
    )
    assert code == 2 and time.monotonic() - started < 60, err
    assert (
        f"{scene}_pose.json" in err
        and f'(sample {sample["token"]}): CAN bus message field "vel" is nan' in err
    )
    code, err = cli(capsys, "build", "--dataroot", dataroot, "--version", version, "--out", tmp_path / "ds",
                    "--quiet", "--skip-bad-frames")  # fmt: skip
    assert code == 0, err
    skipped = json.loads((tmp_path / "ds" / "manifest.json").read_text())["skipped_frames"]
    assert [s["sample_token"] for s in skipped] == [sample["token"]]  # the one keyframe reading it
