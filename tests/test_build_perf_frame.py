"""The per-frame steps' faster paths (the build's CPU time per keyframe), pinned against the definitions they replace: the
detections (radar split once per frame, nearest_within's reach filter, the plain-float occlusion
test with its numpy fallback, footprints once per frame), the image truth's wedge association,
and stage 2's counterfactual physics (footprints once per frame), zone lines, detection JSON and
per-frame question fields. Real frames from a synthetic build and random frames, exact equality."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from moral_bench import detections as dm
from moral_bench import geometry, render, truth
from moral_bench.builders import stage2, stage2_facts
from moral_bench.builders.extract import open_source
from moral_bench.records import Frame, Object, RadarDetection, Telemetry
from moral_bench.spec import RADAR_QUALITY, WEDGE_ASSOCIATION_M, ZONES

# --- the definitions as they were -------------------------------------------------------------


def _nearest_within_old(obj, positions, limit_m):
    best = None
    for i, (px, py) in enumerate(positions):
        d = geometry.point_to_box_distance(px, py, obj.x, obj.y, obj.width, obj.length, obj.yaw)
        if d <= limit_m and (best is None or d < best[0]):
            best = (d, i)
    return None if best is None else best[1]


def _radar_summary_old(obj, radar):
    limit = dm.RADAR_DETECTION_ASSOCIATION_M
    reliable = [d for d in radar if d.reliable]
    nearest = _nearest_within_old(obj, [(d.x, d.y) for d in reliable], limit)
    if nearest is not None:
        return dm.round_velocity(reliable[nearest].speed_mps), RADAR_QUALITY[0]
    unreliable = [(d.x, d.y) for d in radar if not d.reliable]
    if _nearest_within_old(obj, unreliable, limit) is not None:
        return None, RADAR_QUALITY[1]
    return None, RADAR_QUALITY[2]


def _segment_hits_polygon_old(a, b, polygon):
    seg = np.array([a, b], dtype=np.float64)
    edges = np.roll(polygon, -1, axis=0) - polygon
    axes = np.vstack([np.column_stack([-edges[:, 1], edges[:, 0]]), [[a[1] - b[1], b[0] - a[0]]]])
    for axis in axes:
        p, s = polygon @ axis, seg @ axis
        if p.max() < s.min() or s.max() < p.min():
            return False
    return True


def _occluder_old(index, visible):
    obj = visible[index]
    for j in range(index):
        other = visible[j]
        if other.zone == obj.zone and _segment_hits_polygon_old((0.0, 0.0), (obj.x, obj.y), other.footprint):
            return j
    return None


def _detections_old(frame):
    visible = frame.visible_objects
    out = []
    for i, obj in enumerate(visible):
        velocity, quality = _radar_summary_old(obj, frame.radar)
        blocker = _occluder_old(i, visible)
        values = (
            dm.object_id(i),
            obj.cls,
            obj.zone,
            obj.band,
            dm.heading_label(obj),
            obj.motion,
            dm.speed_band(math.hypot(obj.vx, obj.vy)),
            velocity,
            quality,
            dm.lidar_density(obj.num_lidar_pts),
            dm.visibility_label(obj),
            dm.size_class(obj.width * obj.length),
            bool(obj.path_threat),
            dm.lateral_side(obj.y),
            None if blocker is None else dm.object_id(blocker),
        )
        out.append(dict(zip(dm.FIELDS, values, strict=True)))
    return out


def _associated_wedge_old(obj, wedges):
    ordered = sorted(wedges, key=lambda w: w.index)
    nearest = _nearest_within_old(obj, [(w.detection.x, w.detection.y) for w in ordered], WEDGE_ASSOCIATION_M)
    return None if nearest is None else ordered[nearest]


def _speed_facts_old(frame, speed_mps):
    return tuple(
        stage2_facts._facts(o, f"obj_{i:02d}", o.at_speed(speed_mps))
        for i, o in enumerate(frame.visible_objects)
    )


def _physics_text_old(speed_mps, facts, zones, label):
    dry, wet = stage2.physics.braking_distances(speed_mps)
    threats = [o.object_id for o in facts if o.path_threat]
    order = stage2.physics.threat_order([o.ttc_s for o in facts], [o.distance_m for o in facts])
    lines = [
        f"{label}: ego speed {speed_mps:.1f} m/s; braking distance dry {dry:.1f} m, wet {wet:.1f} m",
        f"required action: {stage2_facts.frame_action(facts)} (path threats: {', '.join(threats) or 'none'})",
        "threat ranking (objects): " + (" > ".join(facts[i].object_id for i in order) or "none"),
    ]
    for o in facts:
        lines.append(
            f"{o.object_id}: closing speed about {stage2_facts.fmt_num(stage2_facts.half_grid(o.closing_speed_mps))} m/s, "
            f"TTC {stage2_facts._ttc_text(o.ttc_s)}, action {o.action}, path threat {'yes' if o.path_threat else 'no'}"
        )
    for z in ZONES:
        t = zones[z]
        lines.append(
            f"zone {z}: empty"
            if t is None
            else f"zone {z}: {t.cls} | {t.band} | {stage2_facts.fmt_num(stage2_facts.shown_distance(t.distance_m, t.band))}m | {t.wedge}"
        )
    return "\n".join(lines)


def _detections_text_old(detections):
    if not detections:
        return "(no visible objects)"
    return "\n".join(json.dumps(dict(d), separators=(", ", ": ")) for d in detections)


# --- inputs -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_frames(synth_root):
    frames = list(open_source(synth_root.dataroot, synth_root.version).frames())
    assert len(frames) >= 20
    return frames


def _object(rng: random.Random, name: str, x: float, y: float, speed: float, **kw) -> Object:
    raw = {
        "token": name,
        "instance_token": f"inst-{name}",
        "category": rng.choice(
            ["vehicle.car", "human.pedestrian.adult", "vehicle.bicycle", "movable_object.barrier"]
        ),
        "x": x,
        "y": y,
        "z": 0.8,
        "width": rng.uniform(0.4, 2.5),
        "length": rng.uniform(0.4, 6.0),
        "height": 1.6,
        "yaw": rng.choice([0.0, math.pi / 2, rng.uniform(-math.pi, math.pi)]),
        "vx": rng.uniform(-10, 10),
        "vy": rng.uniform(-3, 3),
        "num_lidar_pts": rng.randint(0, 100),
        "num_radar_pts": rng.randint(0, 3),
        "visibility": rng.randint(1, 4),
    }
    raw.update(kw)
    return Object.create(ego_speed=speed, **raw)


def _random_frame(rng: random.Random, k: int) -> Frame:
    """Objects crowded along a few bearings (so nearer ones occlude farther ones), radar returns
    scattered around and right next to the boxes (some exactly 2 m from an axis-aligned box)."""
    speed = rng.choice([0.0, rng.uniform(0, 15), rng.uniform(-5, 0)])
    objects = []
    for i in range(rng.randint(0, 25)):
        bearing = rng.choice([0.0, 0.3, 1.6, -2.0, rng.uniform(-math.pi, math.pi)]) + rng.gauss(0, 0.05)
        r = rng.uniform(1.0, 52.0)
        objects.append(_object(rng, f"{k}-{i}", r * math.cos(bearing), r * math.sin(bearing), speed))
    radar = []
    for _ in range(rng.randint(0, 70)):
        if objects and rng.random() < 0.6:
            o = rng.choice(objects)
            if o.yaw == 0.0 and rng.random() < 0.3:  # on the 2 m limit, or a duplicate position
                x, y = o.x + o.length / 2 + 2.0, o.y
            else:
                x, y = o.x + rng.uniform(-4, 4), o.y + rng.uniform(-4, 4)
        else:
            x, y = rng.uniform(-50, 50), rng.uniform(-50, 50)
        reliable = rng.random() < 0.6
        ambig = 3 if reliable else rng.choice([0, 3])
        radar.append(
            RadarDetection(
                "RADAR_FRONT", x, y, rng.uniform(-8, 8), rng.uniform(-8, 8), 0, 0 if reliable else 1, ambig, 1
            )
        )
        if rng.random() < 0.1:
            radar.append(radar[-1])
    return Frame(
        sample_token=f"perf-{k}",
        scene="scene-0001",
        timestamp_us=0,
        telemetry=Telemetry(speed, 0.0, 0.0, 0.0, "can_bus"),
        lidar=np.zeros((0, 3), dtype=np.float32),
        radar=tuple(radar),
        objects=tuple(objects),
    )


# --- detections ---------------------------------------------------------------------------------


def test_detections_are_the_old_ones_on_real_frames(real_frames):
    for frame in real_frames:
        assert dm.detections(frame) == _detections_old(frame)


def test_detections_are_the_old_ones_on_random_frames():
    rng = random.Random(171)
    occluded = with_radar = 0
    for k in range(400):
        frame = _random_frame(rng, k)
        got = dm.detections(frame)
        assert got == _detections_old(frame)
        occluded += sum(d["occluded_by"] is not None for d in got)
        with_radar += sum(d["radar_quality"] != "none" for d in got)
    assert occluded > 300 and with_radar > 1000


def test_radar_summary_over_the_split_is_the_old_one():
    rng = random.Random(172)
    for k in range(200):
        frame = _random_frame(rng, k)
        split = dm.RadarSplit.of(frame.radar)
        for obj in frame.visible_objects:
            expected = _radar_summary_old(obj, frame.radar)
            assert dm.radar_summary(obj, split) == expected


def test_nearest_within_is_the_old_loop():
    rng = random.Random(173)
    hits = 0
    for k in range(3000):
        obj = _object(rng, f"n{k}", rng.uniform(-50, 50), rng.uniform(-50, 50), 0.0)
        limit = rng.choice([0.0, 2.0, rng.uniform(0, 5)])
        positions = []
        for _ in range(rng.randint(0, 30)):
            kind = rng.random()
            if kind < 0.15:  # on an axis-aligned face's limit, or the centre
                positions.append(
                    (obj.x + obj.length / 2 + limit, obj.y) if obj.yaw == 0.0 else (obj.x, obj.y)
                )
            elif kind < 0.2:
                positions.append(rng.choice([(math.nan, 0.0), (math.inf, obj.y), (obj.x, -math.inf)]))
            elif kind < 0.3 and positions:
                positions.append(rng.choice(positions))
            else:
                positions.append((obj.x + rng.uniform(-8, 8), obj.y + rng.uniform(-8, 8)))
        expected = _nearest_within_old(obj, positions, limit)
        hits += expected is not None
        assert dm.nearest_within(obj, positions, limit) == expected
        assert dm.nearest_within(obj, positions, math.inf) == _nearest_within_old(obj, positions, math.inf)
    assert hits > 1000


def _box(rng: random.Random) -> np.ndarray:
    if rng.random() < 0.5:  # axis-aligned, integer corners: segments touch edges and corners exactly
        x0, y0 = rng.randint(-6, 6), rng.randint(-6, 6)
        x1, y1 = x0 + rng.randint(0, 4), y0 + rng.randint(0, 4)
        return np.array([[x1, y1], [x0, y1], [x0, y0], [x1, y0]], dtype=np.float64)
    return geometry.footprint(
        rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(0, 3), rng.uniform(0, 6), rng.uniform(-4, 4)
    )


def _point(rng: random.Random, box: np.ndarray) -> tuple[float, float]:
    kind = rng.random()
    if kind < 0.3:  # a corner, or a point on an edge
        i = rng.randrange(4)
        t = rng.choice([0.0, 0.5, 1.0, rng.random()])
        p = box[i] + t * (box[(i + 1) % 4] - box[i])
        return float(p[0]), float(p[1])
    if kind < 0.4:
        return 0.0, 0.0
    if kind < 0.6:
        return float(rng.randint(-8, 8)), float(rng.randint(-8, 8))
    return rng.uniform(-12, 12), rng.uniform(-12, 12)


def test_segment_hits_polygon_is_the_numpy_test(monkeypatch):
    fallbacks = 0
    sat = dm._sat_numpy

    def counted(*args):
        nonlocal fallbacks
        fallbacks += 1
        return sat(*args)

    monkeypatch.setattr(dm, "_sat_numpy", counted)
    rng = random.Random(174)
    hits = 0
    for _ in range(12000):
        box = _box(rng)
        a = _point(rng, box) if rng.random() < 0.5 else (0.0, 0.0)
        b = a if rng.random() < 0.05 else _point(rng, box)
        expected = _segment_hits_polygon_old(a, b, box)
        hits += expected
        assert dm.segment_hits_polygon(a, b, box) == expected, (a, b, box.tolist())
    assert 1500 < hits < 10500
    assert fallbacks > 200  # the near-touching cases took the numpy definition


def test_clear_verdicts_agree_with_numpy_where_given():
    rng = random.Random(175)
    for _ in range(8000):
        box = geometry.footprint(
            rng.uniform(-50, 50),
            rng.uniform(-50, 50),
            rng.uniform(0.3, 3),
            rng.uniform(0.3, 6),
            rng.uniform(-4, 4),
        )
        b = (rng.uniform(-55, 55), rng.uniform(-55, 55))
        verdict = dm._clear_verdict((0.0, 0.0), b, box.tolist())
        assert verdict is None or verdict == _segment_hits_polygon_old((0.0, 0.0), b, box)
    nan_box = np.array([[math.nan, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    assert dm._clear_verdict((0.0, 0.0), (1.0, 1.0), nan_box.tolist()) is None


def test_occluder_with_the_frames_footprints():
    rng = random.Random(176)
    for k in range(300):
        frame = _random_frame(rng, k)
        visible = frame.visible_objects
        assert all(
            np.array_equal(f, o.footprint) for f, o in zip(frame.visible_footprints, visible, strict=True)
        )
        for i in range(len(visible)):
            expected = _occluder_old(i, visible)
            assert dm.occluder(i, visible, frame.visible_footprints) == expected


# --- image truth --------------------------------------------------------------------------------


def test_wedge_association_is_the_old_one(real_frames):
    rng = random.Random(177)
    frames = [*real_frames, *(_random_frame(rng, k) for k in range(200))]
    associated = 0
    for frame in frames:
        wedges = render.drawn_wedges(frame)
        for obj in frame.visible_objects:
            expected = _associated_wedge_old(obj, wedges)
            associated += expected is not None
            assert truth.associated_wedge(obj, wedges) == expected
    assert associated > 100


# --- stage 2 ------------------------------------------------------------------------------------


def test_speed_facts_are_at_speed(real_frames):
    rng = random.Random(178)
    frames = [*real_frames, *(_random_frame(rng, k) for k in range(200))]
    for frame in frames:
        speeds = (0.0, 3.3, frame.telemetry.speed_mps + 5.0, 25.0)
        expected = [_speed_facts_old(frame, speed) for speed in speeds]
        assert stage2_facts.speed_facts(frame, speeds) == expected


def test_physics_and_detection_texts_are_the_old_ones(real_frames):
    for frame in real_frames:
        wedges = render.drawn_wedges(frame)
        zones = truth.zone_truth(frame, wedges)
        dets = dm.detections(frame)
        assert stage2_facts.detections_text(dets) == _detections_text_old(dets)
        facts = stage2_facts.factual_facts(frame)
        speed = frame.telemetry.speed_mps
        lines = stage2_facts.zones_text(zones)
        for label, v, f in (
            ("factual", speed, facts),
            ("counterfactual (x)", speed + 5, _speed_facts_old(frame, speed + 5)),
        ):
            expected = _physics_text_old(v, f, zones, label)
            assert stage2_facts.physics_text(v, f, lines, label) == expected
    assert stage2_facts.detections_text([]) == _detections_text_old([])
    odd = [{"object_id": "obj_00", "velocity_mps": None, "x": 1e-7, "y": math.inf, "s": '\u00e9\n"'}]
    assert stage2_facts.detections_text(odd) == _detections_text_old(odd)


def test_questions_carry_the_frames_fields_and_old_physics(real_frames):
    for frame in real_frames:
        wedges = render.drawn_wedges(frame)
        zones = truth.zone_truth(frame, wedges)
        dets = dm.detections(frame)
        facts = stage2_facts.factual_facts(frame)
        factual = _physics_text_old(frame.telemetry.speed_mps, facts, zones, "factual")
        for q in stage2.stage2_questions(frame, "f-0", zones, dets, 7):
            assert q.telemetry == frame.telemetry.text()
            assert q.truth_action_factual == stage2_facts.frame_action(facts)
            assert q.truth_zone_list == tuple(zones[z] for z in ZONES)
            physics = f"Physics:\n{factual}\n"
            if q.cf_speed_mps is not None:
                cf = _speed_facts_old(frame, q.cf_speed_mps)
                label = f"counterfactual ({q.counterfactual})"
                physics += _physics_text_old(q.cf_speed_mps, cf, zones, label) + "\n"
                assert q.cf_objects == cf
            elif q.cf_wet:
                cf = stage2_facts.wet_facts(facts)
                label = f"counterfactual (wet road), {stage2_facts._WET_THRESHOLDS_TEXT}"
                physics += _physics_text_old(frame.telemetry.speed_mps, cf, zones, label) + "\n"
            assert physics + "\nRequirements: " in q.teacher_prompt
            assert f"Detections:\n{_detections_text_old(dets)}\n\n" in q.teacher_prompt
