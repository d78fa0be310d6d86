"""`moral-bench inspect --json`: the JSON Lines of SPEC section 13, checked against the Frames."""

from __future__ import annotations

import json
import math

from moral_bench.builders.extract import open_source
from moral_bench.cli import main
from moral_bench.spec import CLUTTER_MIN_PTS, ZONES
from moral_bench.truth import image_visibility, world_zone_truth, zone_truth

OBJECT_KEYS = [
    "class",
    "zone",
    "distance_m",
    "band",
    "bearing_deg",
    "motion",
    "closing_speed_mps",
    "ttc_s",
    "action",
    "num_lidar_pts",
    "num_radar_pts",
    "drawn_lidar_pts",
    "image_visible",
]


def _run(capsys, *args) -> tuple[int, list[dict]]:
    code = main(["inspect", *args])
    out = capsys.readouterr().out
    return code, [json.loads(line) for line in out.splitlines()]


def test_inspect_json_lines_match_the_extracted_frames(synth_root, capsys):
    root, version = synth_root
    code, rows = _run(capsys, "--dataroot", str(root), "--version", version, "--json")
    assert code == 0
    source = open_source(root, version)
    frames = list(source.frames())
    assert [r["sample_token"] for r in rows] == source.sample_tokens() and len(rows) == 24
    for row, frame in zip(rows, frames, strict=True):
        assert list(row) == [
            "sample_token",
            "scene",
            "telemetry",
            "objects",
            "zones",
            "image_zones",
            "clutter",
            "required_action",
            "braking",
        ]
        assert row["scene"] == frame.scene
        assert row["telemetry"] == {
            "speed_mps": frame.telemetry.speed_mps,
            "yaw_rate_rps": frame.telemetry.yaw_rate_rps,
            "steering_deg": frame.telemetry.steering_deg,
            "source": "can_bus",
        }
        assert len(row["objects"]) == len(frame.visible_objects)
        shown = image_visibility(frame)
        for got, obj, points, seen in zip(
            row["objects"], frame.visible_objects, frame.drawn_lidar_pts, shown, strict=True
        ):
            assert (got["drawn_lidar_pts"], got["image_visible"]) == (points, seen)
            assert list(got) == OBJECT_KEYS
            assert (got["class"], got["zone"], got["band"], got["motion"], got["action"]) == (
                obj.cls,
                obj.zone,
                obj.band,
                obj.motion,
                obj.action,
            )
            assert got["distance_m"] == obj.distance_m and got["closing_speed_mps"] == obj.closing_speed_mps
            assert got["ttc_s"] == (obj.ttc_s if math.isfinite(obj.ttc_s) else None)
            assert got["num_lidar_pts"] + got["num_radar_pts"] >= 1
        # zones = the world (nearest visible object), image_zones = the Stage-1 truth (v1.1)
        for key, truth in (("zones", world_zone_truth(frame)), ("image_zones", zone_truth(frame))):
            assert list(row[key]) == list(ZONES)
            for zone, value in row[key].items():
                if truth[zone] is None:
                    assert value is None
                else:
                    assert value == {
                        "class": truth[zone].cls,
                        "band": truth[zone].band,
                        "distance_m": truth[zone].distance_m,
                        "motion": truth[zone].motion,
                        "wedge": truth[zone].wedge,
                    }
        # clutter (v1.2): per zone the drawn points inside no annotation box and the nearest one
        assert row["clutter"] == {
            z: {"pts": c.pts, "nearest_m": c.nearest_m} for z, c in frame.clutter.items()
        }
        assert list(row["clutter"]) == list(ZONES)
        for c in row["clutter"].values():
            assert (c["pts"] == 0) == (c["nearest_m"] is None)
        assert row["required_action"] == frame.required_action
        v = frame.telemetry.speed_mps
        assert row["braking"] == {"dry_m": v * v / 8.0, "wet_m": v * v / 4.0}
    assert any(o["ttc_s"] is None for r in rows for o in r["objects"])
    assert any(not o["image_visible"] for r in rows for o in r["objects"])  # the image hides some
    assert any(z and z["wedge"] != "none" for r in rows for z in r["zones"].values())
    # the urban scenes' facades hold clutter in some zone of every keyframe
    assert all(any(c["pts"] >= CLUTTER_MIN_PTS for c in r["clutter"].values()) for r in rows)


def test_inspect_one_sample_and_the_plain_summary(synth_root, capsys):
    root, version = synth_root
    token = open_source(root, version).sample_tokens()[5]
    code, rows = _run(capsys, "--dataroot", str(root), "--version", version, "--sample", token, "--json")
    assert code == 0 and [r["sample_token"] for r in rows] == [token]
    assert main(["inspect", "--dataroot", str(root), "--version", version, "--sample", token]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{token} scene-0001 speed ") and "| F:" in line
    frame = next(open_source(root, version).frames([token]))
    held = sum(c.pts >= CLUTTER_MIN_PTS for c in frame.clutter.values())
    assert f"not in the image), clutter in {held} zones " in line


def test_inspect_unknown_sample_and_bad_dataroot_exit_2(synth_root, tmp_path, capsys):
    root, version = synth_root
    assert (
        main(["inspect", "--dataroot", str(root), "--version", version, "--sample", "0" * 32, "--json"]) == 2
    )
    assert "is not in" in capsys.readouterr().err
    assert main(["inspect", "--dataroot", str(root), "--version", "v1.0-trainval", "--json"]) == 2
    assert "v1.0-trainval/ is missing" in capsys.readouterr().err
