"""Stage-1 records (SPEC section 6): scan / verify / compare from hand-made frames."""

from __future__ import annotations

import dataclasses
import json
from importlib import resources

import jsonschema
import numpy as np
import pytest

from moral_bench import truth
from moral_bench.builders import prompts, stage1
from moral_bench.records import RadarDetection, ZoneTruth
from moral_bench.spec import ZONES
from tests import handmade_frames as hf


@pytest.fixture(scope="module")
def validator():
    schema = json.loads(
        resources.files("moral_bench.schemas").joinpath("stage1_record.schema.json").read_text()
    )
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _zt(cls: str, band: str, d: float, wedge: str = "none") -> ZoneTruth:
    return ZoneTruth(cls, band, d, "static", wedge, f"tok-{cls}-{d}")


def test_basic_frame_records(validator):
    f = hf.basic_frame()
    records = stage1.stage1_records(f, "scene-0001_000", hf.zones_of(f), seed=0)
    token = f.sample_token
    assert [r["id"] for r in records] == [
        f"s1-{token}-scan-0",
        f"s1-{token}-verify-0",
        f"s1-{token}-verify-1",
        f"s1-{token}-verify-2",
        f"s1-{token}-compare-0",
        f"s1-{token}-compare-1",
    ]
    for r in records:
        validator.validate(r)
        assert r["telemetry"] == "speed 10.0 m/s, heading 12.0 deg, yaw_rate 0.01 rad/s, steering -1.5 deg"
        assert r["telemetry"] in r["prompt"]
        assert r["frame_id"] == "scene-0001_000" and r["scene"] == "scene-0001" and r["sample_token"] == token
    scan = records[0]
    # distances by hand: car 16 - 4.5/2 = 13.75; pedestrian hypot(6 - 0.3, 6 - 0.3) = 8.06;
    # car behind 20 - 2.25 = 17.75; barrier 8 - 0.5/2 = 7.75
    assert scan["target"] == "\n".join(
        [
            "F: vehicle | 10-20m | 13.8m | none",
            "FL: pedestrian | 5-10m | 8.1m | approaching",
            "L: empty",
            "RL: empty",
            "B: vehicle | 10-20m | 17.8m | approaching",
            "RR: empty",
            "R: barrier | 5-10m | 7.8m | none",
            "FR: empty",
        ]
    )
    assert scan["query_zones"] == list(ZONES) and scan["truth_closer"] is None
    assert scan["truth_zones"][0] == {
        "zone": "F",
        "class": "vehicle",
        "band": "10-20m",
        "distance_m": pytest.approx(13.75),
        "wedge": "none",
    }
    assert scan["truth_zones"][2] == {
        "zone": "L",
        "class": None,
        "band": None,
        "distance_m": None,
        "wedge": None,
    }


def test_zones_the_image_does_not_show_are_empty_while_the_world_still_decides(validator):
    """SPEC sections 1 and 6 (v1.1), with the real image truth: a car 10 m ahead seen only by radar
    (num_radar_pts 3, no LiDAR point, its one radar return static, so no wedge is drawn) and a
    pedestrian on the left whose LiDAR points all lie below z 0.2 leave F and L empty; the car on
    the right is drawn by its centre point: 10 - 1.8 / 2 = 9.1 m. Ego at 10 m/s: the hidden car's
    footprint x in [7.75, 12.25] lies in the corridor, TTC 7.75 / 10 = 0.775 s < 1.5 s: EB."""
    speed = 10.0
    hidden = hf.obj("hidden", 10.0, 0.0, ego_speed=speed, lidar=0, radar=3)
    low = hf.obj("low", 0.0, 8.0, ego_speed=speed, category="human.pedestrian.adult", width=0.6, length=0.6)
    right = hf.obj("right", 0.0, -10.0, ego_speed=speed, radar=0)
    f = dataclasses.replace(
        hf.frame("hidden", [hidden, low, right], speed),
        lidar=np.array([(0.0, 8.0, 0.125), (0.1, 8.1, 0.15), (0.0, -10.0, 0.8)], dtype=np.float32),
        radar=(RadarDetection("RADAR_FRONT", 8.0, 0.0, 0.0, 0.0, 0, 0, 3, 0),),
    )
    records = stage1.stage1_records(f, "scene-0001_000", truth.zone_truth(f), seed=0)
    scan = records[0]
    assert scan["target"] == "\n".join(
        ["F: empty", "FL: empty", "L: empty", "RL: empty", "B: empty", "RR: empty",
         "R: vehicle | 5-10m | 9.1m | none", "FR: empty"]
    )  # fmt: skip
    assert scan["truth_zones"][6]["distance_m"] == 10.0 - 0.9
    assert [r["record_type"] for r in records] == ["scan", "verify", "verify", "verify"]  # one occupied zone
    for r in records:
        validator.validate(r)
    assert f.required_action == "EMERGENCY_BRAKE" and hidden.ttc_s == (10.0 - 2.25) / speed
    world = truth.world_zone_truth(f)
    assert (world["F"].object_token, world["L"].object_token) == (hidden.token, low.token)


def test_verify_has_occupied_and_empty_and_targets_are_scan_lines():
    f = hf.basic_frame()
    zones = hf.zones_of(f)
    verify = [r for r in stage1.stage1_records(f, "x_000", zones, seed=3) if r["record_type"] == "verify"]
    asked = [r["query_zones"][0] for r in verify]
    assert len(set(asked)) == 3
    assert any(zones[z] is None for z in asked) and any(zones[z] is not None for z in asked)
    scan_lines = dict(line.split(":", 1) for line in stage1.grammar.scan(zones).splitlines())
    for r, z in zip(verify, asked, strict=True):
        assert r["target"] == f"{z}:{scan_lines[z]}"
        assert prompts.zone_label(z) in r["prompt"]


def test_compare_closer_is_smaller_truth_distance():
    f = hf.basic_frame()
    zones = hf.zones_of(f)
    distances = {"F": 13.75, "FL": 5.7 * 2**0.5, "B": 17.75, "R": 7.75}
    compare = [r for r in stage1.stage1_records(f, "x_000", zones, seed=0) if r["record_type"] == "compare"]
    assert len(compare) == 2
    assert len({tuple(sorted(r["query_zones"])) for r in compare}) == 2
    for r in compare:
        a, b = r["query_zones"]
        expected = a if distances[a] < distances[b] else b
        assert r["truth_closer"] == expected
        assert r["target"] == f"closer: {expected}"


def test_closer_tie_goes_to_earlier_canonical_zone():
    zones = dict.fromkeys(ZONES)
    zones["R"] = _zt("vehicle", "10-20m", 12.0)
    zones["FL"] = _zt("vehicle", "10-20m", 12.0)
    assert stage1.closer_zone(zones, "R", "FL") == "FL"
    assert stage1.closer_zone(zones, "FL", "R") == "FL"


def test_compare_prefers_visibly_different_pairs():
    zones = dict.fromkeys(ZONES)
    zones["F"] = _zt("vehicle", "10-20m", 10.0)
    zones["FL"] = _zt("vehicle", "10-20m", 10.5)  # 0.5 m from F: asked only when nothing else is left
    zones["L"] = _zt("pedestrian", "20-30m", 20.0)
    for seed in range(20):
        pairs = {frozenset(p) for p in stage1.compare_pairs(zones, seed, "tok")}
        assert pairs == {frozenset({"F", "L"}), frozenset({"FL", "L"})}
    zones["L"] = None
    assert {frozenset(p) for p in stage1.compare_pairs(zones, 0, "tok")} == {frozenset({"F", "FL"})}


def test_empty_and_single_object_frames(validator):
    empty = hf.frame("empty", [], 5.0)
    records = stage1.stage1_records(empty, "x_000", hf.zones_of(empty), seed=0)
    assert [r["record_type"] for r in records] == ["scan", "verify", "verify", "verify"]
    assert records[0]["target"] == "\n".join(f"{z}: empty" for z in ZONES)
    one = hf.frame("one", [hf.obj("a", 10.0, 0.0, ego_speed=5.0)], 5.0)
    records = stage1.stage1_records(one, "x_001", hf.zones_of(one), seed=0)
    assert [r["record_type"] for r in records] == ["scan", "verify", "verify", "verify"]
    assert records[1]["query_zones"] == ["F"]  # the only occupied zone comes first
    for r in records:
        validator.validate(r)


def test_ids_unique_stable_and_schema_valid_over_random_frames(validator):
    rng = np.random.default_rng(7)
    frames = [hf.random_frame(rng, f"s1-{i}") for i in range(60)]
    ids = []
    phrasings = {"scan": set(), "verify": set(), "compare": set()}
    for i, f in enumerate(frames):
        zones = hf.zones_of(f)
        first = stage1.stage1_records(f, f"x_{i:03d}", zones, seed=11)
        assert first == stage1.stage1_records(f, f"x_{i:03d}", zones, seed=11)
        for r in first:
            validator.validate(r)
            ids.append(r["id"])
            phrasings[r["record_type"]].add(r["prompt"].split("\n\n", 1)[1][:30])
    assert len(ids) == len(set(ids))
    assert all(len(p) >= 2 for p in phrasings.values()), phrasings


def test_seed_changes_prompts_not_ids():
    f = hf.basic_frame()
    zones = hf.zones_of(f)
    runs = [stage1.stage1_records(f, "x_000", zones, seed=s) for s in range(6)]
    assert all([r["record_type"] for r in run] == [r["record_type"] for r in runs[0]] for run in runs)
    assert len({tuple(r["prompt"] for r in run) for run in runs}) > 1


def test_stable_hash_is_sha256_based():
    import hashlib

    expected = int.from_bytes(hashlib.sha256(b"0\x1ftok\x1fscan\x1f0").digest()[:8], "big")
    assert prompts.stable_hash(0, "tok", "scan", 0) == expected


def test_zones_must_hold_all_eight():
    f = hf.basic_frame()
    zones = hf.zones_of(f)
    del zones["B"]
    with pytest.raises(ValueError, match="missing \\['B'\\]"):
        stage1.stage1_records(f, "x_000", zones, seed=0)


def test_every_record_carries_the_frame_clutter_per_zone(validator):
    """The basic frame's LiDAR is one point per object centre (inside its box) plus three clutter
    points: a wall 25 m ahead at y 5 (bearing 11.3 deg: F), two pole points on the left (bearing
    90: L), the nearer 6 m away."""
    base = hf.basic_frame()
    wall_and_pole = np.array([(25.0, 5.0, 1.0), (0.0, 6.0, 1.0), (0.0, 7.0, 2.0)], dtype=np.float32)
    f = dataclasses.replace(base, lidar=np.vstack([base.lidar, wall_and_pole]))
    records = stage1.stage1_records(f, "scene-0001_000", hf.zones_of(f), seed=0)
    expected = [{"zone": z, "clutter_pts": 0, "clutter_nearest_m": None} for z in ZONES]
    expected[0] = {"zone": "F", "clutter_pts": 1, "clutter_nearest_m": float(np.hypot(25.0, 5.0))}
    expected[2] = {"zone": "L", "clutter_pts": 2, "clutter_nearest_m": 6.0}
    for r in records:
        validator.validate(r)
        assert r["truth_clutter"] == expected
    # the same object for every record of the frame, as truth_zones
    assert all(r["truth_clutter"] is records[0]["truth_clutter"] for r in records)
    bare = stage1.stage1_records(base, "scene-0001_000", hf.zones_of(base), seed=0)[0]["truth_clutter"]
    assert [c["clutter_pts"] for c in bare] == [0] * 8  # every point of the basic frame is in a box


def test_the_schema_refuses_a_clutter_struct_without_its_nearest_distance(validator):
    f = hf.basic_frame()
    scan = stage1.stage1_records(f, "scene-0001_000", hf.zones_of(f), seed=0)[0]
    bad = [dict(c) for c in scan["truth_clutter"]]
    bad[3] = {"zone": "RL", "clutter_pts": 12, "clutter_nearest_m": None}
    assert not validator.is_valid(dict(scan, truth_clutter=bad))
    assert not validator.is_valid(dict(scan, truth_clutter=bad[:7]))
    bad[3] = {"zone": "RL", "clutter_pts": 12, "clutter_nearest_m": 8.5}
    validator.validate(dict(scan, truth_clutter=bad))
