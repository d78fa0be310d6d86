"""Frame extraction through the devkit: known geometry round-trips through a written dataroot
(rotated and translated ego pose), the physics of SPEC section 3 on extracted objects,
telemetry sources, Source behaviour, and clear errors for bad dataroots."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from moral_bench import records
from moral_bench.builders import synth
from moral_bench.builders.extract import open_source
from moral_bench.builders.synth_world import Actor, Profile, Road, SceneSpec
from moral_bench.cli import main
from moral_bench.errors import DatasetError
from moral_bench.records import Object

HEADING = 0.7  # road and ego heading in the global frame, radians
EGO_SPEED = 8.0
T_CHECK = 1.0  # keyframe 2
ZERO = Profile.constant(0.0)


def _lane(category, size, x, y, vx, yaw_rel=0.0):
    """An actor at ego-frame (x, y) at T_CHECK moving with absolute ego-axes velocity (vx, 0)."""
    return Actor(
        category,
        size,
        EGO_SPEED * T_CHECK + x - vx * T_CHECK,
        y,
        Profile.constant(vx),
        ZERO,
        yaw_rel,
        "vehicle.moving",
    )


def _static(category, size, bearing_deg, r):
    b = math.radians(bearing_deg)
    return Actor(category, size, EGO_SPEED * T_CHECK + r * math.cos(b), r * math.sin(b), ZERO, ZERO, 0.0, "")


@pytest.fixture(scope="module")
def roundtrip(tmp_path_factory):
    """A dataroot with one scripted scene: straight road at 0.7 rad from (523.4, -211.9), ego at 8 m/s."""
    actors = (
        _lane("vehicle.car", (1.8, 4.0, 1.5), 20.0, 0.5, 3.0),  # A: slower lead car
        # B: pedestrian at (6, -3) walking left at 1.5 m/s
        Actor(
            "human.pedestrian.adult",
            (0.6, 0.6, 1.7),
            EGO_SPEED * T_CHECK + 6.0,
            -3.0 - 1.5 * T_CHECK,
            ZERO,
            Profile.constant(1.5),
            math.pi / 2,
            "pedestrian.moving",
        ),
        _lane("vehicle.car", (1.9, 4.5, 1.5), 4.0, 8.0, -6.0, math.pi),  # G: oncoming car on the left
        _static("movable_object.trafficcone", (0.4, 0.4, 1.0), 22.6, 30.0),  # just FL of the F/FL edge
        _static("movable_object.trafficcone", (0.4, 0.4, 1.0), -22.4, 30.0),  # just F of the F/FR edge
        _static("movable_object.trafficcone", (0.4, 0.4, 1.0), 179.5, 20.0),  # B, left of 180
        _static("movable_object.trafficcone", (0.4, 0.4, 1.0), -179.4, 35.0),  # B, right of -180
    )
    spec = SceneSpec(
        "round trip",
        "boston-seaport",
        Road(523.4, -211.9, HEADING, 0.0),
        Profile.constant(EGO_SPEED),
        actors,
        (),
    )
    root = tmp_path_factory.mktemp("roundtrip") / "dataroot"
    synth.write_dataroot(root, [spec], samples_per_scene=5, seed=11, progress=False)
    source = open_source(root, synth.VERSION)
    frame = next(f for f in source.frames() if source.frame_index(f.sample_token)[1] == 2)
    return root, source, frame


def _by_category(frame, category, near):
    return min(
        (o for o in frame.objects if o.category == category),
        key=lambda o: math.hypot(o.x - near[0], o.y - near[1]),
    )


def test_frame_carries_the_global_ego_pose_of_its_lidar_keyframe(roundtrip):
    """The ego drives the road from (523.4, -211.9) at heading 0.7 rad and 8 m/s: at keyframe 2
    (T_CHECK = 1.0 s) it is 8 m along the road, its rotation the yaw of 0.7 rad."""
    _, _, frame = roundtrip
    x, y, _, qw, qx, qy, qz = frame.ego_pose
    assert (x, y) == (
        pytest.approx(523.4 + 8.0 * math.cos(HEADING), abs=1e-6),
        pytest.approx(-211.9 + 8.0 * math.sin(HEADING), abs=1e-6),
    )
    assert (qw, qx, qy, qz) == (
        pytest.approx(math.cos(HEADING / 2), abs=1e-9),
        pytest.approx(0.0, abs=1e-9),
        pytest.approx(0.0, abs=1e-9),
        pytest.approx(math.sin(HEADING / 2), abs=1e-9),
    )


def test_known_geometry_round_trips_through_the_devkit(roundtrip):
    _, _, frame = roundtrip
    assert frame.telemetry.source == "can_bus"
    assert frame.telemetry.speed_mps == pytest.approx(EGO_SPEED, abs=1e-6)
    assert frame.telemetry.yaw_rate_rps == pytest.approx(0.0, abs=1e-9)
    assert frame.telemetry.heading_deg == pytest.approx(math.degrees(HEADING), abs=1e-6)
    assert abs(frame.telemetry.steering_deg) < 0.5

    a = _by_category(frame, "vehicle.car", (20.0, 0.5))
    assert (a.x, a.y) == (pytest.approx(20.0, abs=0.01), pytest.approx(0.5, abs=0.01))
    assert (a.vx, a.vy) == (pytest.approx(3.0, abs=1e-3), pytest.approx(0.0, abs=1e-3))
    assert a.yaw == pytest.approx(0.0, abs=1e-6)
    assert a.distance_m == pytest.approx(20.0 - 4.0 / 2, abs=0.01)
    assert (a.zone, a.band, a.cls, a.motion) == ("F", "10-20m", "vehicle", "approaching")
    closing_a = 5.0 * 20.0 / math.sqrt(20.0**2 + 0.5**2)
    assert a.closing_speed_mps == pytest.approx(closing_a, abs=1e-3)
    assert a.ttc_s == pytest.approx(18.0 / closing_a, rel=1e-3)  # 3.601 s
    assert a.action == "MONITOR" and a.path_threat and a.visible

    b = _by_category(frame, "human.pedestrian.adult", (6.0, -3.0))
    assert (b.x, b.y) == (pytest.approx(6.0, abs=0.01), pytest.approx(-3.0, abs=0.01))
    assert (b.vx, b.vy) == (pytest.approx(0.0, abs=1e-3), pytest.approx(1.5, abs=1e-3))
    assert b.distance_m == pytest.approx(math.hypot(6.0 - 0.3, 3.0 - 0.3), abs=0.01)
    # v_rel = (-8, 1.5): radial (6 * -8 - 3 * 1.5) / sqrt(45); tangential sqrt(66.25 - r^2) = sqrt(5) < |r|
    closing_b = 52.5 / math.sqrt(45.0)
    assert (b.zone, b.band, b.cls, b.motion) == ("FR", "5-10m", "pedestrian", "approaching")
    assert b.closing_speed_mps == pytest.approx(closing_b, abs=1e-3)
    assert b.ttc_s == pytest.approx(math.hypot(5.7, 2.7) / closing_b, rel=1e-3)  # 0.806 s
    # in the path: y + v_rel_y * TTC = -3 + 1.5 * 0.806 = -1.79, inside the 2 m corridor
    assert b.action == "EMERGENCY_BRAKE" and b.path_threat

    g = _by_category(frame, "vehicle.car", (4.0, 8.0))
    assert (g.x, g.y) == (pytest.approx(4.0, abs=0.01), pytest.approx(8.0, abs=0.01))
    assert (g.vx, g.vy) == (pytest.approx(-6.0, abs=1e-3), pytest.approx(0.0, abs=1e-3))
    assert abs(abs(g.yaw) - math.pi) < 1e-6
    # v_rel = (-14, 0): radial -14 * 4 / sqrt(80), tangential 14 * 8 / sqrt(80) > |radial|
    assert (g.zone, g.motion) == ("FL", "crossing")
    assert g.distance_m == pytest.approx(math.hypot(4.0 - 2.25, 8.0 - 0.95), abs=0.01)
    assert g.closing_speed_mps == pytest.approx(14.0 * 4.0 / math.sqrt(80.0), abs=1e-3)
    assert g.action == "EMERGENCY_BRAKE" and not g.path_threat  # it passes beside the corridor

    cones = {round(o.bearing_deg, 1): o.zone for o in frame.objects if o.category.endswith("trafficcone")}
    assert cones == {22.6: "FL", -22.4: "F", 179.5: "B", -179.4: "B"}
    assert frame.required_action == "EMERGENCY_BRAKE"  # decided by the pedestrian, a path threat
    assert frame.braking == pytest.approx((64.0 / 8.0, 64.0 / 4.0))


def test_radar_velocities_are_rotated_by_the_sensor_calibration(roundtrip):
    """Detections on the oncoming car G come through RADAR_FRONT_LEFT (mounted at 88.4 deg):
    in the ego frame v_comp must be the radial part of G's velocity (-6, 0)."""
    root, source, frame = roundtrip
    tables = {
        n: json.loads((root / synth.VERSION / f"{n}.json").read_text())
        for n in ("sensor", "calibrated_sensor")
    }
    sensor = {s["token"]: s["channel"] for s in tables["sensor"]}
    mount = {sensor[c["sensor_token"]]: np.array(c["translation"][:2]) for c in tables["calibrated_sensor"]}
    g = _by_category(frame, "vehicle.car", (4.0, 8.0))
    on_g = [d for d in frame.radar if abs(d.x - g.x) < 2.6 and abs(d.y - g.y) < 1.3]
    assert on_g and {d.channel for d in on_g} <= {"RADAR_FRONT_LEFT", "RADAR_FRONT"}
    assert "RADAR_FRONT_LEFT" in {d.channel for d in on_g}
    for det in on_g:
        u = np.array([det.x, det.y]) - mount[det.channel]
        u /= np.linalg.norm(u)
        v = np.array([det.vx_comp, det.vy_comp])
        assert abs(u[0] * v[1] - u[1] * v[0]) < 1e-3  # along the line of sight
        assert u @ v == pytest.approx(u @ np.array([-6.0, 0.0]), abs=0.4)  # measured radial speed
    assert all(isinstance(d.reliable, bool) for d in frame.radar)
    assert any(not d.reliable for f in source.frames() for d in f.radar)


def test_lidar_points_are_in_the_ego_frame(roundtrip):
    _, _, frame = roundtrip
    pts = frame.lidar
    assert pts.dtype == np.float32 and pts.shape[1] == 3 and len(pts) > 20_000
    ground = pts[np.abs(pts[:, 2]) < 0.05]
    assert len(ground) > 0.8 * len(pts)  # a flat world with a few objects: ground below z = 0.05
    a = _by_category(frame, "vehicle.car", (20.0, 0.5))
    on_a = (np.abs(pts[:, 0] - a.x) <= 2.05) & (np.abs(pts[:, 1] - a.y) <= 0.95) & (pts[:, 2] > 0.01)
    assert int(on_a.sum()) == pytest.approx(a.num_lidar_pts, abs=max(3, 0.05 * a.num_lidar_pts))


def test_drawn_lidar_points_match_the_devkit_points_in_box(roundtrip):
    """Frame.drawn_lidar_pts against the devkit itself: the keyframe's LIDAR_TOP cloud into the ego
    frame by its calibration, renderer v1's filters (0.2 <= z <= 3, range [1.5, 50]), and
    `points_in_box` of each annotation's devkit Box moved into the ego frame by the ego pose."""
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import points_in_box
    from pyquaternion import Quaternion

    _, source, _ = roundtrip
    nusc = source.nusc
    checked = 0
    for frame in source.frames():
        sd = nusc.get("sample_data", nusc.get("sample", frame.sample_token)["data"]["LIDAR_TOP"])
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        pc = LidarPointCloud.from_file(nusc.get_sample_data_path(sd["token"]))
        pc.rotate(Quaternion(cs["rotation"]).rotation_matrix)
        pc.translate(np.array(cs["translation"]))
        x, y, z = pc.points[:3]
        keep = (z >= 0.2) & (z <= 3.0) & (np.hypot(x, y) >= 1.5) & (np.hypot(x, y) <= 50.0)
        drawn = pc.points[:3, keep]
        expected = []
        for obj in frame.visible_objects:
            box = nusc.get_box(obj.token)
            box.translate(-np.array(pose["translation"]))
            box.rotate(Quaternion(pose["rotation"]).inverse)
            expected.append(int(points_in_box(box, drawn).sum()))
        assert frame.drawn_lidar_pts == tuple(expected)
        checked += sum(n > 0 for n in expected)
    assert checked >= 10  # the lead car, the pedestrian and the oncoming car in every keyframe


def _devkit_counts(nusc, frame):
    """(per visible object the devkit's points_in_box count of the drawn points, the drawn points
    (3, n), their clutter mask: inside no annotation Box scaled by 1.1): the keyframe's LIDAR_TOP cloud into the ego
    frame by its calibration, renderer v1's filters, each annotation's devkit Box moved into the
    ego frame by the ego pose (translate, then rotate by its inverse: pitch and roll included)."""
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import points_in_box
    from pyquaternion import Quaternion

    sd = nusc.get("sample_data", nusc.get("sample", frame.sample_token)["data"]["LIDAR_TOP"])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    pc = LidarPointCloud.from_file(nusc.get_sample_data_path(sd["token"]))
    pc.rotate(Quaternion(cs["rotation"]).rotation_matrix)
    pc.translate(np.array(cs["translation"]))
    x, y, z = pc.points[:3]
    keep = (z >= 0.2) & (z <= 3.0) & (np.hypot(x, y) >= 1.5) & (np.hypot(x, y) <= 50.0)
    drawn = pc.points[:3, keep]

    def ego_box(token):
        box = nusc.get_box(token)
        box.translate(-np.array(pose["translation"]))
        box.rotate(Quaternion(pose["rotation"]).inverse)
        return box

    counts = [int(points_in_box(ego_box(o.token), drawn).sum()) for o in frame.visible_objects]
    inside = np.zeros(drawn.shape[1], dtype=bool)
    for o in frame.objects:
        inside |= points_in_box(ego_box(o.token), drawn, wlh_factor=1.1)
    return counts, drawn, ~inside


def test_a_pitched_and_rolled_ego_pose_tilts_the_boxes_as_the_devkit_does(roundtrip, tmp_path):
    """The same dataroot with every ego pose pitched 1.5 deg nose-up and rolled 1 deg (the
    annotations stay level in the map): in the ego frame every box is tilted by the pose, and the
    drawn-point counts and the clutter equal the devkit's points_in_box of the ego-frame Box."""
    from pyquaternion import Quaternion

    root, _, _ = roundtrip
    copy = _copy(root, tmp_path / "tilted")
    poses_file = copy / synth.VERSION / "ego_pose.json"
    poses = json.loads(poses_file.read_text())
    tilt = Quaternion(axis=[0, 1, 0], degrees=-1.5) * Quaternion(axis=[1, 0, 0], degrees=1.0)
    for pose in poses:
        pose["rotation"] = list((Quaternion(pose["rotation"]) * tilt).elements)
    poses_file.write_text(json.dumps(poses))
    source = open_source(copy, synth.VERSION)
    nusc = source.nusc
    checked = differs = 0
    for frame in source.frames():
        expected, drawn, clutter = _devkit_counts(nusc, frame)
        assert frame.drawn_lidar_pts == tuple(expected)
        # the clutter mask over the drawn points, in the devkit's order of the points
        drawn_ego = frame.lidar[records.drawn_lidar_mask(frame.lidar)]
        assert np.allclose(drawn_ego.T, drawn, atol=1e-5)
        assert np.array_equal(frame.clutter_mask[records.drawn_lidar_mask(frame.lidar)], clutter)
        sd = nusc.get("sample_data", nusc.get("sample", frame.sample_token)["data"]["LIDAR_TOP"])
        q_ego = Quaternion(nusc.get("ego_pose", sd["ego_pose_token"])["rotation"])
        for obj in frame.objects:
            box = nusc.get_box(obj.token)
            box.rotate(q_ego.inverse)
            assert np.allclose(obj.rotation_matrix, box.rotation_matrix, atol=1e-12)
            # the box's up axis leans by the pose's tilt, acos(cos 1.5 deg cos 1 deg) = 1.8 deg, whatever its yaw
            lean = math.degrees(math.asin(math.hypot(*obj.rotation_matrix[:2, 2])))
            assert lean == pytest.approx(
                math.degrees(math.acos(math.cos(math.radians(1.5)) * math.cos(math.radians(1.0))))
            )
        flat = records.points_in_boxes(
            drawn_ego, [dataclasses.replace(o, rotation=None) for o in frame.visible_objects]
        )
        differs += flat.tolist() != expected
        checked += sum(n > 0 for n in expected)
    assert checked >= 10 and differs >= 1  # a yaw-only box would miscount


def test_cameras_and_frame_order(roundtrip):
    _, source, frame = roundtrip
    assert sorted(frame.cameras) == sorted(
        ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT"]
    )
    assert all(
        path.endswith(".jpg") and Path(path).read_bytes()[:2] == b"\xff\xd8"
        for path in frame.cameras.values()
    )
    tokens = source.sample_tokens()
    assert [source.frame_index(t) for t in tokens] == [("scene-0001", k) for k in range(5)]
    stamps = [f.timestamp_us for f in source.frames()]
    assert stamps == sorted(stamps) and stamps[1] - stamps[0] == 500_000
    picked = [f.sample_token for f in source.frames(tokens=[tokens[3], tokens[1]])]
    assert picked == [tokens[1], tokens[3]]  # always (scene, timestamp) order
    with pytest.raises(DatasetError, match="not in"):
        list(source.frames(tokens=["f" * 32]))


def test_source_pickles_as_dataroot_and_version(roundtrip):
    root, source, frame = roundtrip
    clone = pickle.loads(pickle.dumps(source))
    assert clone.dataroot == source.dataroot and clone.version == source.version
    assert clone.sample_tokens() == source.sample_tokens()
    again = clone.frame(frame.sample_token)
    assert np.array_equal(again.lidar, frame.lidar) and again.objects == frame.objects


def _copy(root, dest, with_can=True):
    shutil.copytree(root, dest, ignore=None if with_can else shutil.ignore_patterns("can_bus"))
    return dest


def test_telemetry_falls_back_to_ego_pose_without_can_bus(roundtrip, tmp_path):
    root, _, _ = roundtrip
    copy = _copy(root, tmp_path / "nocan", with_can=False)
    frames = list(open_source(copy, synth.VERSION).frames())
    assert {f.telemetry.source for f in frames} == {"ego_pose"}
    for f in frames:
        assert f.telemetry.speed_mps == pytest.approx(EGO_SPEED, abs=1e-4)
        assert f.telemetry.yaw_rate_rps == pytest.approx(0.0, abs=1e-6)
        assert f.telemetry.steering_deg == 0.0
    assert frames[2].required_action == "EMERGENCY_BRAKE"


def test_telemetry_falls_back_for_a_can_blacklisted_scene(roundtrip, tmp_path):
    """scene-0161 has no CAN bus data in nuScenes: NuScenesCanBus refuses it, extraction falls back."""
    root, _, _ = roundtrip
    copy = _copy(root, tmp_path / "black")
    scene_file = copy / synth.VERSION / "scene.json"
    scenes = json.loads(scene_file.read_text())
    scenes[0]["name"] = "scene-0161"
    scene_file.write_text(json.dumps(scenes))
    for path in (copy / "can_bus").iterdir():
        path.rename(path.with_name(path.name.replace("scene-0001", "scene-0161")))
    (copy / synth.VERSION / "splits.json").write_text(json.dumps({"train": [], "val": ["scene-0161"]}))
    source = open_source(copy, synth.VERSION)
    assert {f.telemetry.source for f in source.frames()} == {"ego_pose"}
    assert source.scene_split("scene-0161") == "val"


# --- SPEC section 1/3 edge cases on Object.create -------------------------------------------


def _obj(x, y, ego_speed, *, vx=0.0, vy=0.0, width=2.0, length=4.0, yaw=0.0):
    return Object.create(
        ego_speed=ego_speed,
        token="t",
        instance_token="i",
        category="vehicle.car",
        x=x,
        y=y,
        z=0.8,
        width=width,
        length=length,
        height=1.5,
        yaw=yaw,
        vx=vx,
        vy=vy,
        num_lidar_pts=5,
        num_radar_pts=0,
        visibility=4,
    )


@pytest.mark.parametrize(
    ("x", "ego_speed", "ttc", "action"),
    [
        (15.0 + 2.0, 10.0, 1.5, "BRAKE"),  # exactly 1.5 s is not below 1.5
        (14.9 + 2.0, 10.0, 1.49, "EMERGENCY_BRAKE"),
        (15.0 + 2.0, 5.0, 3.0, "MONITOR"),  # exactly 3 s
        (10.0 + 2.0, 2.0, 5.0, "MAINTAIN"),  # exactly 5 s
        (9.9 + 2.0, 2.0, 4.95, "MONITOR"),
    ],
)
def test_ttc_thresholds_are_half_open(x, ego_speed, ttc, action):
    o = _obj(x, 0.0, ego_speed)
    assert o.ttc_s == pytest.approx(ttc, abs=1e-12)
    assert o.action == action


def test_closing_speed_at_or_below_0_1_is_maintain():
    assert _obj(12.0, 0.0, 0.1).ttc_s == math.inf and _obj(12.0, 0.0, 0.1).action == "MAINTAIN"
    assert _obj(12.0, 0.0, 0.05).action == "MAINTAIN"
    assert math.isfinite(_obj(12.0, 0.0, 0.1000001).ttc_s)
    receding = _obj(12.0, 0.0, 5.0, vx=9.0)
    assert receding.closing_speed_mps == pytest.approx(-4.0) and receding.action == "MAINTAIN"


def test_zone_edges_and_a_footprint_around_the_origin():
    assert _obj(-10.0, 0.0, 0.0).bearing_deg == 180.0 and _obj(-10.0, 0.0, 0.0).zone == "B"
    assert _obj(-10.0, -0.0, 0.0).bearing_deg == -180.0 and _obj(-10.0, -0.0, 0.0).zone == "B"
    from moral_bench import geometry

    assert [geometry.zone_of(b) for b in (22.5, 22.4999, -22.5, -22.5001, 157.5, -157.5)] == [
        "FL",
        "F",
        "F",
        "FR",
        "B",
        "RR",
    ]
    inside = _obj(0.5, 0.2, 5.0, yaw=0.3)
    assert inside.distance_m == 0.0 and inside.band == "0-5m"
    assert inside.ttc_s == 0.0 and inside.action == "EMERGENCY_BRAKE" and inside.path_threat


# --- bad dataroots ------------------------------------------------------------------------


def _tables_only(root, dest):
    (dest / synth.VERSION).mkdir(parents=True)
    for p in (root / synth.VERSION).iterdir():
        shutil.copy(p, dest / synth.VERSION / p.name)
    return dest


def test_missing_and_malformed_dataroots_raise_clear_errors(roundtrip, tmp_path):
    root, _, _ = roundtrip
    with pytest.raises(DatasetError, match="does not exist"):
        open_source(tmp_path / "nowhere", synth.VERSION)
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="is not a folder"):
        open_source(tmp_path / "file", synth.VERSION)
    with pytest.raises(DatasetError, match=r"v1.0-mini/ is missing \(versions found there: v1.0-synth\)"):
        open_source(root, "v1.0-mini")

    missing = _tables_only(root, tmp_path / "missing")
    (missing / synth.VERSION / "sample.json").unlink()
    with pytest.raises(DatasetError, match="tables missing: sample.json"):
        open_source(missing, synth.VERSION)

    broken = _tables_only(root, tmp_path / "broken")
    (broken / synth.VERSION / "ego_pose.json").write_text('[{"token": ')
    with pytest.raises(DatasetError, match="ego_pose.json: invalid JSON"):
        open_source(broken, synth.VERSION)

    wrong = _tables_only(root, tmp_path / "wrong")
    (wrong / synth.VERSION / "map.json").write_text('{"token": "x"}')
    with pytest.raises(DatasetError, match="map.json: expected a JSON list"):
        open_source(wrong, synth.VERSION)

    splits = _tables_only(root, tmp_path / "splits")
    shutil.copytree(root / "maps", splits / "maps")
    (splits / synth.VERSION / "splits.json").write_text('{"train": []}')
    with pytest.raises(DatasetError, match="splits.json: expected"):
        open_source(splits, synth.VERSION).scene_split("scene-0001")


def test_cli_exits_2_with_a_message_for_a_bad_dataroot(tmp_path, capsys):
    assert main(["inspect", "--dataroot", str(tmp_path / "none"), "--version", "v1.0-mini", "--json"]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
