"""Zone truth (SPEC sections 1 and 6): drawn LiDAR points per box, image visibility, the nearest
image-visible object per zone (image truth) and the nearest visible one (the world), and the
drawn-wedge label."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from moral_bench import detections, records, render, truth
from moral_bench.records import Frame, Object, RadarDetection, Telemetry
from moral_bench.spec import ZONES
from tests.handmade_frames import car


def det(x, y, vx, vy, *, invalid=0) -> RadarDetection:
    return RadarDetection("RADAR_FRONT", x, y, vx, vy, 0, invalid, 3, 1)


def make_frame(objects, radar=(), speed: float = 0.0, lidar=None) -> Frame:
    """`lidar` defaults to one point at each box centre, so every object is drawn (image-visible)."""
    if lidar is None:
        lidar = [[o.x, o.y, o.z] for o in objects]
    return Frame(
        sample_token="truth-test",
        scene="scene-0001",
        timestamp_us=0,
        telemetry=Telemetry(speed, 0.0, 0.0, 0.0, "can_bus"),
        lidar=np.asarray(lidar, dtype=np.float32).reshape(-1, 3),
        radar=tuple(radar),
        objects=tuple(objects),
    )


def test_all_zones_in_canonical_order_and_empty_zones_are_none():
    zones = truth.zone_truth(make_frame([car("a", 20.0, 0.0)]))
    assert list(zones) == list(ZONES)
    assert [z for z, t in zones.items() if t is None] == ["FL", "L", "RL", "B", "RR", "R", "FR"]
    f = zones["F"]
    # footprint x in [17.75, 22.25]: distance 17.75 m, band 10-20m
    assert (f.cls, f.band, f.distance_m, f.motion, f.wedge, f.object_token) == (
        "vehicle",
        "10-20m",
        17.75,
        "static",
        "none",
        "a",
    )
    assert truth.zone_truth(make_frame([])) == dict.fromkeys(ZONES)


def test_nearest_object_of_a_zone_wins():
    objects = [
        car("far", 30.0, 0.0),
        car("near", 12.0, 0.5),  # distance 12 - 2.25 = 9.75 (|y| 0.5 within the half width 0.9)
        car("mid", 15.0, -1.0),
        car("left", 0.0, 10.0),  # L: distance 10 - 0.9 = 9.1
        car("invisible", 5.0, 0.5, num_lidar_pts=0, num_radar_pts=0),  # nearer, but not visible
        car("out-of-range", -53.0, 0.0),  # B: distance 50.75 > 50
    ]
    zones = truth.zone_truth(make_frame(objects))
    assert zones["F"].object_token == "near" and zones["F"].distance_m == 12.0 - 2.25
    assert zones["F"].band == "5-10m"
    assert zones["L"].object_token == "left" and zones["L"].distance_m == pytest.approx(9.1)
    assert zones["B"] is None


def test_distance_tie_goes_to_the_lower_token():
    zones = truth.zone_truth(make_frame([car("bbb", 20.0, 1.0), car("aaa", 20.0, -1.0)]))
    assert zones["F"].object_token == "aaa"


@pytest.mark.parametrize(
    ("det_x", "wedge"),
    [
        (24.25, "approaching"),  # front face at 20 + 2.25 = 22.25: exactly 2.0 m away
        (24.2501, "none"),  # 2.0001 m
        (21.0, "approaching"),  # inside the footprint: 0 m
    ],
)
def test_wedge_association_at_the_two_metre_edge(det_x, wedge):
    frame = make_frame([car("a", 20.0, 0.0)], [det(det_x, 0.0, -3.0, 0.0)])
    assert truth.zone_truth(frame)["F"].wedge == wedge


def test_wedge_association_beside_the_box():
    # side face at y = 0.9; detection at y = 2.9 is 2.0 m away, at y = 2.91 it is 2.01 m away.
    assert (
        truth.zone_truth(make_frame([car("a", 20.0, 0.0)], [det(20.0, 2.9, 0.0, 4.0)]))["F"].wedge
        == "crossing"
    )
    assert (
        truth.zone_truth(make_frame([car("a", 20.0, 0.0)], [det(20.0, 2.91, 0.0, 4.0)]))["F"].wedge == "none"
    )


def test_nearest_drawn_wedge_wins():
    radar = [
        det(23.25, 0.0, 3.0, 0.0),  # receding, 1.0 m from the front face
        det(22.75, 0.0, 0.0, 3.0),  # crossing, 0.5 m
        det(22.5, 0.0, -3.0, 0.0, invalid=1),  # nearest, but unreliable: not drawn, not associated
    ]
    frame = make_frame([car("a", 20.0, 0.0)], radar)
    assert truth.zone_truth(frame)["F"].wedge == "crossing"
    (wedge,) = [w for w in render.drawn_wedges(frame) if w.label == "crossing"]
    assert truth.associated_wedge(frame.visible_objects[0], render.drawn_wedges(frame)) == wedge


def test_wedge_label_uses_relative_velocity():
    # the car ahead drives at 8 m/s, the ego at 10 m/s: the detection is drawn approaching.
    frame = make_frame([car("a", 20.0, 0.0, speed=10.0, vx=8.0)], [det(22.5, 0.0, 8.0, 0.0)], speed=10.0)
    zones = truth.zone_truth(frame)
    assert zones["F"].wedge == "approaching" and zones["F"].motion == "approaching"


def test_truth_reads_the_wedge_list_it_is_given():
    frame = make_frame([car("a", 20.0, 0.0)], [det(22.5, 0.0, -3.0, 0.0)])
    assert truth.zone_truth(frame, wedges=[])["F"].wedge == "none"
    assert truth.zone_truth(frame, wedges=render.drawn_wedges(frame)) == truth.zone_truth(frame)


def test_truth_and_pixels_agree_on_the_wedge_colour():
    frame = make_frame(
        [car("a", 20.0, 0.0), car("b", 0.0, -15.0), car("c", -30.0, 0.0)],
        [det(22.5, 0.0, 0.0, 5.0), det(0.0, -16.5, 0.0, -6.5), det(-33.0, 0.0, 6.0, 0.0)],
        speed=2.0,
    )
    wedges = render.drawn_wedges(frame)
    image = render.render_bev(frame, wedges)
    zones = truth.zone_truth(frame, wedges)
    colour = {"approaching": (230, 30, 30), "receding": (30, 100, 255), "crossing": (255, 220, 0)}
    seen = set()
    for obj in frame.visible_objects:
        wedge = truth.associated_wedge(obj, wedges)
        assert zones[obj.zone].wedge == wedge.label
        u, v = wedge.centroid_px
        assert tuple(image[v, u]) == colour[wedge.label]
        seen.add(wedge.label)
    assert seen == {"crossing", "receding", "approaching"}


# --- drawn LiDAR points and image visibility (SPEC section 1, v1.1) ------------------------------


def box(name: str, x: float, y: float, **kw) -> Object:
    """A 4 m x 2 m x 2 m car (binary-exact half sizes): centre z 0.8, so z spans [-0.2, 1.8]."""
    return car(name, x, y, width=2.0, length=4.0, height=2.0, **kw)


def test_drawn_lidar_points_are_counted_per_box_after_the_renderer_filters():
    a = box("a", 20.0, 0.0)  # x in [18, 22], y in [-1, 1], z in [-0.2, 1.8]
    r = box("r", 0.0, 10.0, yaw=np.pi / 2)  # rotated: x in [-1, 1], y in [8, 12]
    near = box("near", 1.0, 0.0)  # around the ego: its footprint holds the origin (distance 0)
    lidar = [
        (20.0, 0.0, 0.8),  # a: inside, drawn
        (22.0, 1.0, 1.8),  # a: on a corner: the box is closed, drawn
        (20.0, 0.0, 0.25),  # a: inside, drawn
        (20.0, 0.0, 0.125),  # a: inside the box, but below z 0.2: not drawn
        (22.125, 0.0, 1.0),  # beyond a's front face
        (20.0, 1.125, 1.0),  # beside a
        (20.0, 0.0, 1.875),  # above a
        (0.5, 11.5, 1.0),  # r: inside (length along y)
        (0.0, 11.875, 1.0),  # r: inside
        (1.5, 10.0, 1.0),  # inside r were it not rotated
        (1.0, 0.0, 1.0),  # near: inside, but 1.0 m from the ego (< 1.5): not drawn
    ]
    frame = make_frame([a, r, near], lidar=lidar)
    assert [o.token for o in frame.visible_objects] == ["near", "r", "a"]  # distances 0, 8, 18
    assert frame.drawn_lidar_pts == (0, 2, 3)
    assert truth.image_visibility(frame) == (False, True, True)


def test_points_in_boxes_matches_the_devkit_points_in_box():
    from nuscenes.utils.data_classes import Box
    from nuscenes.utils.geometry_utils import points_in_box
    from pyquaternion import Quaternion

    rng = np.random.default_rng(3)
    points = rng.uniform([-30.0, -30.0, -1.0], [30.0, 30.0, 3.0], size=(20000, 3))
    objects = [
        car(
            f"o{i}",
            *rng.uniform(-25.0, 25.0, size=2),
            z=float(rng.uniform(0.0, 1.5)),
            width=float(rng.uniform(0.5, 3.0)),
            length=float(rng.uniform(0.5, 12.0)),
            height=float(rng.uniform(0.5, 4.0)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
        )
        for i in range(40)
    ]
    expected = [
        int(
            points_in_box(
                Box(
                    [o.x, o.y, o.z], [o.width, o.length, o.height], Quaternion(axis=[0, 0, 1], radians=o.yaw)
                ),
                points.T,
            ).sum()
        )
        for o in objects
    ]
    assert sum(expected) > 1000  # the boxes do hold points
    assert records.points_in_boxes(points, objects).tolist() == expected


def test_the_lidar_filter_keeps_what_the_renderer_paints():
    edges = np.array(
        [
            (10.0, 0.0, 0.2),  # z at the lower edge: kept
            (10.0, 0.0, 3.0),  # z at the upper edge: kept
            (10.0, 0.0, 0.19),  # dropped
            (10.0, 0.0, 3.01),  # dropped
            (1.5, 0.0, 1.0),  # range exactly 1.5: kept
            (1.49, 0.0, 1.0),  # dropped
            (30.0, 40.0, 1.0),  # range exactly 50: kept
            (30.0, 40.01, 1.0),  # dropped
        ],
        dtype=np.float32,
    )
    assert records.drawn_lidar_mask(edges).tolist() == [True, True, False, False, True, False, True, False]
    rng = np.random.default_rng(5)
    points = np.vstack([edges, rng.uniform([-60, -60, -1], [60, 60, 4], size=(5000, 3)).astype(np.float32)])
    assert int(records.drawn_lidar_mask(points).sum()) == len(render.lidar_pixels(points)[0])


def test_a_radar_only_object_leaves_its_zone_empty_in_image_truth_but_decides_the_action():
    """num_radar_pts 3, no LiDAR point, its one radar return static (|v_comp| 0 < 0.5 m/s: not drawn);
    the only drawn wedge lies 20 m away. Ego at 10 m/s: footprint x in [7.75, 12.25] in the
    corridor, closing speed 10 m/s, TTC 7.75 / 10 = 0.775 s < 1.5 s: EMERGENCY_BRAKE."""
    hidden = car("hidden", 10.0, 0.0, speed=10.0, num_lidar_pts=0, num_radar_pts=3)
    radar = [det(8.0, 0.0, 0.0, 0.0), det(0.0, -20.0, 0.0, -4.0)]
    frame = make_frame([hidden], radar, speed=10.0, lidar=[])
    assert [w.index for w in render.drawn_wedges(frame)] == [1]
    assert frame.drawn_lidar_pts == (0,) and truth.image_visibility(frame) == (False,)
    assert truth.zone_truth(frame) == dict.fromkeys(ZONES)
    world = truth.world_zone_truth(frame)
    assert world["F"].object_token == "hidden" and world["F"].distance_m == 10.0 - 2.25
    assert hidden.ttc_s == (10.0 - 2.25) / 10.0 and hidden.path_threat
    assert frame.required_action == "EMERGENCY_BRAKE"
    assert [d["object_id"] for d in detections.detections(frame)] == ["obj_00"]


def test_lidar_points_below_the_z_filter_do_not_show_an_object():
    low = car("low", 0.0, -10.0, num_radar_pts=0)  # z in [0, 1.6]; its points all lie at z 0.125
    frame = make_frame([low], lidar=[(0.0, -10.0, 0.125), (0.5, -10.5, 0.1875)])
    assert frame.drawn_lidar_pts == (0,)
    assert truth.zone_truth(frame)["R"] is None
    assert truth.world_zone_truth(frame)["R"].object_token == "low"


@pytest.mark.parametrize(
    ("det_x", "shown"),
    [(23.0, True), (24.25, True), (24.2501, False)],  # front face at 22.25: 0.75, 2.0, 2.0001 m
)
def test_a_drawn_wedge_within_two_metres_shows_an_object_without_drawn_points(det_x, shown):
    frame = make_frame([car("w", 20.0, 0.0, num_lidar_pts=0)], [det(det_x, 0.0, -3.0, 0.0)], lidar=[])
    assert truth.image_visibility(frame) == (shown,)
    zone = truth.zone_truth(frame)["F"]
    assert (zone is not None and zone.wedge) == ("approaching" if shown else False)


def test_a_hidden_nearer_object_does_not_mask_a_shown_farther_one():
    hidden = car("hidden", 10.0, 0.0, num_lidar_pts=0, num_radar_pts=3)
    shown = car("shown", 30.0, 0.5)
    frame = make_frame([hidden, shown], lidar=[(30.0, 0.5, 0.8)])
    image, world = truth.zone_truth(frame)["F"], truth.world_zone_truth(frame)["F"]
    assert (image.object_token, image.distance_m) == ("shown", 30.0 - 2.25)
    assert (world.object_token, world.distance_m) == ("hidden", 10.0 - 2.25)


def test_truth_distances_are_unrounded():
    frame = make_frame([car("a", 20.123456789, 0.0)])
    assert truth.zone_truth(frame)["F"].distance_m == 20.123456789 - 2.25


# --- the full 3-D box (SPEC section 1, v1.2) ------------------------------------------------------

# Pitch nose-up and roll left by the 3-4-5 angle (sin 0.6, cos 0.8): rows of the box -> ego rotation.
PITCH = (0.8, 0.0, -0.6, 0.0, 1.0, 0.0, 0.6, 0.0, 0.8)  # length axis -> (0.8, 0, 0.6)
ROLL = (1.0, 0.0, 0.0, 0.0, 0.8, -0.6, 0.0, 0.6, 0.8)  # width axis -> (0, 0.8, 0.6)


def test_a_pitched_and_a_rolled_box_count_the_points_of_their_full_rotation():
    """Box p: centre (20, 0, 1.5), length 4, width 2, height 1, pitched (PITCH): a local point
    (a, b, e) lies at (20 + 0.8a - 0.6e, b, 1.5 + 0.6a + 0.8e). Box r: centre (0, 10, 1.5), same
    size, rolled (ROLL): (a, 10 + 0.8b - 0.6e, 1.5 + 0.6b + 0.8e). The yaw-only boxes would span
    z [1, 2] and count other points."""
    p = car("p", 20.0, 0.0, z=1.5, width=2.0, length=4.0, height=1.0, rotation=PITCH)
    r = car("r", 0.0, 10.0, z=1.5, width=2.0, length=4.0, height=1.0, rotation=ROLL)
    lidar = [
        (21.2, 0.0, 2.4),  # p: local (1.5, 0, 0), inside; above the yaw-only box (z > 2)
        (18.8, 0.5, 0.6),  # p: local (-1.5, 0.5, 0), inside; below the yaw-only box (z < 1)
        (21.0, 0.0, 1.2),  # p: local (0.62, 0, -0.84), |e| > 0.5: outside; inside the yaw-only box
        (20.0, 0.0, 1.5),  # p: the centre, inside both
        (0.0, 10.72, 2.04),  # r: local (0, 0.9, 0), inside; above the yaw-only box
        (0.0, 9.04, 1.28),  # r: local (0, -0.9, 0.4), inside; inside the yaw-only box too
        (0.0, 10.0, 2.1),  # r: local (0, 0.36, 0.48), inside; above the yaw-only box
        (0.0, 10.95, 1.05),  # r: local (0, 0.49, -0.93): outside; inside the yaw-only box
    ]
    frame = make_frame([p, r], lidar=lidar)
    assert [o.token for o in frame.visible_objects] == ["r", "p"]  # distances 9, 18
    assert frame.drawn_lidar_pts == (3, 3)
    flat = [dataclasses.replace(o, rotation=None) for o in frame.visible_objects]
    assert records.points_in_boxes(np.asarray(lidar), flat).tolist() == [2, 2]
    assert p.yaw == 0.0 and np.array_equal(p.rotation_matrix, np.array(PITCH).reshape(3, 3))
    assert np.array_equal(flat[0].rotation_matrix, np.eye(3))


def _tilted_boxes(rng, n):
    """n devkit Boxes with random yaw, pitch and roll (up to 0.35 rad) and the Objects holding them."""
    from nuscenes.utils.data_classes import Box
    from pyquaternion import Quaternion

    boxes, objects = [], []
    for i in range(n):
        q = (
            Quaternion(axis=[0, 0, 1], radians=rng.uniform(-np.pi, np.pi))
            * Quaternion(axis=[0, 1, 0], radians=rng.uniform(-0.35, 0.35))
            * Quaternion(axis=[1, 0, 0], radians=rng.uniform(-0.35, 0.35))
        )
        centre = [*rng.uniform(-25.0, 25.0, size=2), rng.uniform(0.5, 1.5)]
        wlh = rng.uniform([0.5, 0.5, 0.5], [3.0, 12.0, 4.0])
        b = Box(centre, wlh, q)
        m = b.rotation_matrix
        boxes.append(b)
        objects.append(
            car(f"o{i:02d}", centre[0], centre[1], z=centre[2], width=wlh[0], length=wlh[1], height=wlh[2],
                yaw=float(np.arctan2(m[1, 0], m[0, 0])), rotation=tuple(m.ravel().tolist()))
        )  # fmt: skip
    return boxes, objects


@pytest.mark.parametrize("wlh_factor", [1.0, 1.1])
def test_points_in_boxes_matches_the_devkit_for_pitched_and_rolled_boxes(wlh_factor):
    from nuscenes.utils.geometry_utils import points_in_box

    rng = np.random.default_rng(7)
    points = rng.uniform([-30.0, -30.0, -1.0], [30.0, 30.0, 4.0], size=(50000, 3))
    boxes, objects = _tilted_boxes(rng, 40)
    masks = [points_in_box(b, points.T, wlh_factor=wlh_factor) for b in boxes]
    expected = [int(m.sum()) for m in masks]
    assert sum(expected) > 2000
    assert records.points_in_boxes(points, objects, wlh_factor).tolist() == expected
    assert np.array_equal(records.points_in_any_box(points, objects, wlh_factor), np.logical_or.reduce(masks))
    # the yaw-only boxes miscount: the full rotation is what makes the counts agree
    flat = [dataclasses.replace(o, rotation=None) for o in objects]
    assert records.points_in_boxes(points, flat, wlh_factor).tolist() != expected


def test_drawn_lidar_points_equal_the_devkit_count_of_drawn_points_for_tilted_boxes():
    from nuscenes.utils.geometry_utils import points_in_box

    rng = np.random.default_rng(11)
    lidar = rng.uniform([-30.0, -30.0, -0.5], [30.0, 30.0, 3.5], size=(40000, 3)).astype(np.float32)
    boxes, objects = _tilted_boxes(rng, 30)
    frame = make_frame(objects, lidar=lidar)
    drawn = lidar[records.drawn_lidar_mask(lidar)].astype(np.float64).T
    by_token = {o.token: b for o, b in zip(objects, boxes, strict=True)}
    expected = tuple(int(points_in_box(by_token[o.token], drawn).sum()) for o in frame.visible_objects)
    assert sum(expected) > 1000 and frame.drawn_lidar_pts == expected


# --- clutter evidence (SPEC section 1, v1.2) -------------------------------------------------------


def _clutter_frame():
    """Car a at (20, 0): box x [17.75, 22.25], y [-0.9, 0.9], z [0, 1.6]; scaled by 1.1: x [17.525,
    22.475], y [-0.99, 0.99], z [-0.08, 1.68]. Car h at (0, -10) has no point (not visible) but its
    box still holds points that are then not clutter."""
    a = car("a", 20.0, 0.0)
    hidden = car("h", 0.0, -10.0, num_lidar_pts=0, num_radar_pts=0)
    lidar = [
        (20.0, 0.0, 1.0),  # in a
        (22.4, 0.0, 1.0),  # outside a, inside a scaled by 1.1: not clutter
        (20.0, 0.95, 1.65),  # outside a, inside a scaled by 1.1: not clutter
        (22.5, 0.0, 1.0),  # outside a scaled by 1.1: clutter, F, 22.5 m
        (30.0, 0.0, 1.0),  # clutter, F, 30 m
        (0.0, -10.0, 0.5),  # in h (not visible): not clutter
        (10.0, 10.0, 1.0),  # clutter, bearing 45: FL, hypot(10, 10)
        (0.0, 5.0, 1.0),  # clutter, bearing 90: L, 5 m
        (-5.0, 0.0, 0.1),  # below z 0.2: not drawn, not clutter
        (1.0, 0.0, 1.0),  # range 1 < 1.5: not drawn, not clutter
        (-40.0, 0.0, 2.0),  # clutter, B, 40 m
        (-40.0, 30.0, 2.0),  # range exactly 50: drawn; clutter, bearing 143.1: RL, 50 m
        (-40.0, 30.01, 2.0),  # range > 50: not drawn
        (-3.0, -3.0, 2.9),  # clutter, bearing -135: RR, hypot(3, 3)
    ]
    return make_frame([a, hidden], lidar=lidar), lidar


def test_clutter_is_drawn_points_inside_no_annotation_box_scaled_by_1_1_zoned_by_their_bearing():
    frame, _ = _clutter_frame()
    assert frame.clutter_mask.tolist() == [
        False, False, False, True, True, False, True, True, False, False, True, True, False, True,
    ]  # fmt: skip
    c = frame.clutter
    assert list(c) == list(ZONES)
    assert c == {
        "F": records.ZoneClutter(2, 22.5),
        "FL": records.ZoneClutter(1, float(np.hypot(10.0, 10.0))),
        "L": records.ZoneClutter(1, 5.0),
        "RL": records.ZoneClutter(1, 50.0),
        "B": records.ZoneClutter(1, 40.0),
        "RR": records.ZoneClutter(1, float(np.hypot(3.0, 3.0))),
        "R": records.ZoneClutter(0, None),
        "FR": records.ZoneClutter(0, None),
    }
    assert frame.drawn_lidar_pts == (1,)  # only the visible car's box counts drawn points


def test_clutter_zones_follow_the_zone_edges_and_an_empty_sweep_has_none():
    # bearings just either side of the F/FL edge (22.5) and of B's -180/180 wrap
    lidar = [(20.0, 8.2, 1.0), (20.0, 8.3, 1.0), (-20.0, 0.0, 1.0), (-20.0, -0.01, 1.0)]
    frame = make_frame([], lidar=lidar)
    assert {z: c.pts for z, c in frame.clutter.items() if c.pts} == {"F": 1, "FL": 1, "B": 2}
    assert frame.clutter["B"].nearest_m == 20.0
    assert make_frame([], lidar=[]).clutter == dict.fromkeys(ZONES, records.ZoneClutter(0, None))
