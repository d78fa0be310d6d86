"""The 15-field anti-shortcut detection schema (SPEC section 4) and its JSON Schema contract."""

from __future__ import annotations

import math

import jsonschema
import numpy as np
import pytest
from shapely.geometry import LineString, Polygon

from moral_bench import detections as dm
from moral_bench import geometry, spec
from moral_bench.errors import DatasetError
from moral_bench.records import Frame, Object, RadarDetection, Telemetry
from moral_bench.results import schema as read_schema
from tests.handmade_frames import car as thing


def det(x, y, vx, vy, *, reliable=True) -> RadarDetection:
    return RadarDetection("RADAR_FRONT", x, y, vx, vy, 0, 0 if reliable else 1, 3, 1)


def make_frame(objects, radar=(), speed: float = 0.0) -> Frame:
    return Frame(
        sample_token="det-test",
        scene="scene-0001",
        timestamp_us=0,
        telemetry=Telemetry(speed, 0.0, 0.0, 0.0, "can_bus"),
        lidar=np.zeros((0, 3), dtype=np.float32),
        radar=tuple(radar),
        objects=tuple(objects),
    )


VALIDATOR = jsonschema.Draft202012Validator(read_schema(dm.SCHEMA_FILE))


def one(obj: Object, radar=(), speed: float = 0.0) -> dict:
    (d,) = dm.detections(make_frame([obj], radar, speed))
    VALIDATOR.validate(d)
    return d


# --- the schema ------------------------------------------------------------------------------


def test_schema_has_exactly_the_fifteen_fields():
    schema = read_schema(dm.SCHEMA_FILE)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert len(dm.FIELDS) == 15
    assert list(schema["properties"]) == list(dm.FIELDS)
    assert schema["required"] == list(dm.FIELDS)
    assert schema["additionalProperties"] is False


@pytest.mark.parametrize(
    ("field", "vocabulary"),
    [
        ("class", spec.CLASSES),
        ("zone", spec.ZONES),
        ("distance_band", spec.BANDS),
        ("heading", spec.HEADINGS),
        ("motion", spec.MOTIONS),
        ("speed_band", spec.SPEED_BANDS),
        ("radar_quality", spec.RADAR_QUALITY),
        ("lidar_density", spec.LIDAR_DENSITY),
        ("visibility", spec.VISIBILITY_LABELS),
        ("size_class", spec.SIZE_CLASSES),
        ("lateral_side", spec.LATERAL_SIDES),
    ],
)
def test_schema_enums_are_the_spec_vocabularies(field, vocabulary):
    assert read_schema(dm.SCHEMA_FILE)["properties"][field]["enum"] == list(vocabulary)


GOOD = {
    "object_id": "obj_00",
    "class": "vehicle",
    "zone": "F",
    "distance_band": "10-20m",
    "heading": "toward_ego",
    "motion": "approaching",
    "speed_band": "moderate",
    "velocity_mps": 4.5,
    "radar_quality": "reliable",
    "lidar_density": "dense",
    "visibility": "v80-100",
    "size_class": "large",
    "in_ego_path": True,
    "lateral_side": "center",
    "occluded_by": None,
}


@pytest.mark.parametrize(
    "change",
    [
        {"track_id": "abc"},  # a 16th field
        {"class": "car"},  # not a coarse class
        {"zone": "FF"},
        {"distance_band": "50-60m"},
        {"heading": "north"},
        {"motion": "moving"},
        {"speed_band": "medium"},
        {"radar_quality": "good"},
        {"lidar_density": "thin"},
        {"visibility": "v100"},
        {"size_class": "huge"},
        {"lateral_side": "middle"},
        {"object_id": "car_00"},
        {"occluded_by": "obj_x"},
        {"velocity_mps": 1.25},  # not rounded to 0.5 m/s
        {"velocity_mps": -0.5},
        {"in_ego_path": "yes"},
    ],
)
def test_schema_rejects_bad_detections(change):
    VALIDATOR.validate(GOOD)
    with pytest.raises(jsonschema.ValidationError):
        VALIDATOR.validate({**GOOD, **change})


@pytest.mark.parametrize("field", dm.FIELDS)
def test_schema_rejects_a_missing_field(field):
    bad = {k: v for k, v in GOOD.items() if k != field}
    with pytest.raises(jsonschema.ValidationError):
        VALIDATOR.validate(bad)


# --- field by field --------------------------------------------------------------------------


def test_ids_follow_visible_object_order_and_copy_object_labels():
    objects = [
        thing("far", 30.0, 0.0),
        thing("near", 10.0, 8.0, category="human.pedestrian.adult", width=0.6, length=0.6),
        thing("hidden", 5.0, 0.0, num_lidar_pts=0, num_radar_pts=0),  # not visible: no detection
        thing("gone", 60.0, 0.0),  # out of range
    ]
    dets = dm.detections(make_frame(objects))
    assert [d["object_id"] for d in dets] == ["obj_00", "obj_01"]
    assert list(dets[0]) == list(dm.FIELDS)
    near, far = dets
    # near: centre (10, 8), bearing 38.7 deg -> FL; distance hypot(9.7, 7.7) = 12.38 -> 10-20m
    assert (near["class"], near["zone"], near["distance_band"]) == ("pedestrian", "FL", "10-20m")
    assert (far["class"], far["zone"], far["distance_band"]) == ("vehicle", "F", "20-30m")
    for d in dets:
        VALIDATOR.validate(d)


def test_objects_the_image_does_not_show_keep_their_detections():
    """Detections cover every visible object (SPEC section 4), image-visible or not (v1.1): here no
    LiDAR point is drawn and no wedge either, yet both objects are detected, in distance order."""
    from moral_bench import truth

    objects = [
        thing("radar-only", 10.0, 0.0, num_lidar_pts=0, num_radar_pts=3),  # distance 10 - 2.25
        thing("lidar-only", 0.0, -12.0, num_radar_pts=0),  # distance 12 - 0.9; its points undrawn
    ]
    frame = make_frame(objects, radar=[det(8.0, 0.0, 0.0, 0.0)])  # static: not drawn
    assert truth.image_visibility(frame) == (False, False)
    dets = dm.detections(frame)
    assert [(d["object_id"], d["zone"], d["radar_quality"]) for d in dets] == [
        ("obj_00", "F", "reliable"),
        ("obj_01", "R", "none"),
    ]


@pytest.mark.parametrize(
    ("x", "y", "vx", "vy", "yaw", "heading"),
    [
        (20.0, 0.0, -5.0, 0.0, 0.0, "toward_ego"),  # moving: velocity wins over yaw
        (20.0, 0.0, 5.0, 0.0, math.pi, "away_from_ego"),
        (20.0, 0.0, 0.0, 0.0, 0.0, "away_from_ego"),  # parked, facing forward: box yaw
        (20.0, 0.0, 0.0, 0.0, math.pi, "toward_ego"),
        (20.0, 0.0, 0.3, 0.3, math.pi, "toward_ego"),  # |v| 0.42 < 0.5: still the yaw
        (20.0, 0.0, 0.0, 3.0, 0.0, "crossing_left"),  # ahead, moving to the ego's left
        (20.0, 0.0, 0.0, -3.0, 0.0, "crossing_right"),
        (0.0, 10.0, 4.0, 0.0, 0.0, "crossing_right"),  # on the left, moving forward: clockwise
        (-20.0, 0.0, 0.0, 3.0, 0.0, "crossing_right"),  # behind, moving to the ego's left
        (20.0, 0.0, -3.0, 3.0, 0.0, "toward_ego"),  # |radial| == |lateral|: radial wins
        (10.0, 10.0, 0.0, -1.0, 0.0, "toward_ego"),  # radial 0.707 vs lateral 0.707 at 45 degrees
    ],
)
def test_heading(x, y, vx, vy, yaw, heading):
    assert dm.heading_label(thing("a", x, y, vx=vx, vy=vy, yaw=yaw)) == heading


@pytest.mark.parametrize(
    ("speed", "band"),
    [
        (0.0, "static"),
        (0.49, "static"),
        (0.5, "slow"),
        (1.99, "slow"),
        (2.0, "moderate"),
        (6.0, "moderate"),
        (6.01, "fast"),
    ],
)
def test_speed_band(speed, band):
    assert dm.speed_band(speed) == band
    assert one(thing("a", 20.0, 0.0, vx=0.6 * speed, vy=0.8 * speed))["speed_band"] == band


def test_velocity_and_radar_quality():
    car = thing("a", 20.0, 0.0)  # front face at x = 22.25
    # nearest reliable within 2 m: |(3, 4)| = 5.0; the unreliable one is nearer but does not count
    d = one(
        car, [det(23.0, 0.0, 1.2, 0.0), det(22.5, 0.0, 3.0, 4.0), det(22.3, 0.0, 9.0, 0.0, reliable=False)]
    )
    assert (d["velocity_mps"], d["radar_quality"]) == (5.0, "reliable")
    assert one(car, [det(24.25, 0.0, 2.25, 0.0)])["velocity_mps"] == 2.5  # exactly 2.0 m; halves round up
    assert one(car, [det(22.5, 0.0, 2.2, 0.0)])["velocity_mps"] == 2.0
    assert one(car, [det(22.5, 0.0, 0.3, 0.0)])["velocity_mps"] == 0.5  # reliable but not drawn still counts
    d = one(car, [det(22.5, 0.0, 5.0, 0.0, reliable=False), det(24.26, 0.0, 5.0, 0.0)])  # 2.01 m: too far
    assert (d["velocity_mps"], d["radar_quality"]) == (None, "unreliable")
    assert (one(car)["velocity_mps"], one(car)["radar_quality"]) == (None, "none")


@pytest.mark.parametrize(
    ("points", "density"), [(0, "sparse"), (9, "sparse"), (10, "medium"), (50, "medium"), (51, "dense")]
)
def test_lidar_density(points, density):
    assert one(thing("a", 20.0, 0.0, num_lidar_pts=points))["lidar_density"] == density


@pytest.mark.parametrize(
    ("width", "length", "size"),
    [(0.6, 1.5, "small"), (0.5, 2.0, "medium"), (2.0, 3.0, "medium"), (2.0, 3.005, "large")],
)
def test_size_class(width, length, size):
    # areas 0.9, 1.0, 6.0, 6.01 m^2
    assert one(thing("a", 20.0, 0.0, width=width, length=length))["size_class"] == size


@pytest.mark.parametrize(
    ("y", "side"), [(0.0, "center"), (2.0, "center"), (-2.0, "center"), (2.01, "left"), (-2.01, "right")]
)
def test_lateral_side(y, side):
    assert one(thing("a", 20.0, y))["lateral_side"] == side


@pytest.mark.parametrize(("level", "label"), [(1, "v0-40"), (2, "v40-60"), (3, "v60-80"), (4, "v80-100")])
def test_visibility(level, label):
    assert one(thing("a", 20.0, 0.0, visibility=level))["visibility"] == label


def test_bad_visibility_names_the_annotation():
    with pytest.raises(DatasetError, match="annotation bad-vis: visibility must be"):
        dm.detections(make_frame([thing("bad-vis", 20.0, 0.0, visibility=0)]))


def test_in_ego_path():
    assert one(thing("a", 10.0, 0.0), speed=10.0)["in_ego_path"] is True
    assert one(thing("a", 10.0, 8.0), speed=10.0)["in_ego_path"] is False


def test_occluded_by():
    objects = [
        thing("blocker", 10.0, 0.0),  # obj_00, F, footprint y in [-0.9, 0.9]
        thing("behind", 20.0, 0.0),  # obj_01: line of sight (0,0)-(20,0) crosses the blocker
        thing("beside", 20.0, 5.0),  # obj_02, F: at x = 10 the sight line is at y = 2.5, clear
        thing("fl-near", 10.0, 4.3),  # obj_03, FL (bearing 23.3), footprint y in [3.4, 5.2]
        thing("f-far", 30.0, 11.9),  # obj_04, F (bearing 21.6): sight line at x = 10 is y = 3.97
    ]
    dets = dm.detections(make_frame(objects))
    by_token = dict(zip([o.token for o in make_frame(objects).visible_objects], dets, strict=True))
    assert by_token["blocker"]["occluded_by"] is None
    assert by_token["behind"]["occluded_by"] == by_token["blocker"]["object_id"]
    assert by_token["beside"]["occluded_by"] is None
    # blocked by fl-near's footprint, but that one lies in another zone
    assert by_token["fl-near"]["zone"] == "FL" and by_token["f-far"]["zone"] == "F"
    assert dm.segment_hits_polygon((0.0, 0.0), (30.0, 11.9), objects[3].footprint)
    assert by_token["f-far"]["occluded_by"] is None


def test_occluder_is_the_nearest_blocker():
    objects = [thing("a", 10.0, 0.0), thing("b", 20.0, 0.0), thing("c", 30.0, 0.0)]
    dets = dm.detections(make_frame(objects))
    assert [d["occluded_by"] for d in dets] == [None, "obj_00", "obj_00"]


def test_segment_polygon_test_matches_shapely():
    rng = np.random.default_rng(7)
    agree = hits = 0
    for _ in range(600):
        centre = rng.uniform(-20, 20, 2)
        corners = geometry.footprint(
            *centre, *rng.uniform(0.3, 5.0, 2), float(rng.uniform(-math.pi, math.pi))
        )
        # sight lines from the ego origin (or a random start) to points around the box
        a = (0.0, 0.0) if rng.random() < 0.7 else tuple(rng.uniform(-25, 25, 2))
        b = tuple(centre + rng.uniform(-6, 6, 2))
        ours = dm.segment_hits_polygon(a, b, corners)
        theirs = LineString([a, b]).intersects(Polygon(corners))
        agree += ours == theirs
        hits += theirs
    assert agree == 600 and 100 < hits < 500


def test_random_frames_validate_against_the_schema():
    rng = np.random.default_rng(11)
    categories = (
        "vehicle.car",
        "vehicle.bicycle",
        "human.pedestrian.adult",
        "movable_object.barrier",
        "animal",
    )
    total = 0
    for k in range(20):
        speed = float(rng.uniform(0, 15))
        objects = [
            thing(
                f"{k}-{i}",
                *rng.uniform(-50, 50, 2),
                speed=speed,
                category=categories[int(rng.integers(0, 5))],
                vx=float(rng.uniform(-10, 10)),
                vy=float(rng.uniform(-3, 3)),
                yaw=float(rng.uniform(-math.pi, math.pi)),
                width=float(rng.uniform(0.4, 2.5)),
                length=float(rng.uniform(0.4, 6.0)),
                num_lidar_pts=int(rng.integers(0, 100)),
                num_radar_pts=int(rng.integers(0, 3)),
                visibility=int(rng.integers(1, 5)),
            )
            for i in range(15)
        ]
        radar = [
            det(
                *map(float, rng.uniform(-50, 50, 2)),
                *map(float, rng.uniform(-8, 8, 2)),
                reliable=rng.random() < 0.7,
            )
            for _ in range(40)
        ]
        dets = dm.detections(make_frame(objects, radar, speed))
        total += len(dets)
        for d in dets:
            VALIDATOR.validate(d)
    assert total > 100


def test_extracted_synthetic_frames_validate_against_the_schema(synth_root):
    import json

    from moral_bench.builders.extract import open_source

    total = 0
    for frame in open_source(synth_root.dataroot, synth_root.version).frames():
        dets = dm.detections(frame)
        assert [d["object_id"] for d in dets] == [dm.object_id(i) for i in range(len(frame.visible_objects))]
        for d in dets:
            VALIDATOR.validate(json.loads(json.dumps(d)))  # what a JSON consumer reads
        total += len(dets)
    assert total > 0
