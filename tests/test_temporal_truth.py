"""The temporal truth of SPEC section 14 (moral_bench.temporal) on hand-built tracks.

Every keyframe is built by hand: the ego's global pose (x, y, yaw), the objects placed in the
global plane and seen from that pose (each Object in its own keyframe's ego frame, with its
section-1/3 physics computed there by Object.create). The expected values are worked out in the
comments from the SPEC 14 rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from moral_bench import geometry, temporal
from moral_bench.records import Frame, Object, RadarDetection, Telemetry
from tests.handmade_frames import token

T0_US = 1_532_402_927_647_951  # a nuScenes-like timestamp


def pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> tuple[float, ...]:
    """A global ego pose (x, y, z, qw, qx, qy, qz) with yaw about z."""
    return (x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def seen(
    name: str,
    ego: tuple[float, float, float],
    gx: float,
    gy: float,
    *,
    speed: float,
    gyaw: float = 0.0,
    gvx: float = 0.0,
    gvy: float = 0.0,
    category: str = "vehicle.car",
    width: float = 1.8,
    length: float = 4.5,
) -> Object:
    """Instance `name` at global (gx, gy), heading gyaw, velocity (gvx, gvy), in the ego frame of
    an ego at global (x, y, yaw) = `ego` moving at `speed`."""
    ex, ey, eyaw = ego
    c, s = math.cos(eyaw), math.sin(eyaw)
    dx, dy = gx - ex, gy - ey
    return Object.create(
        ego_speed=speed,
        token=token("ann", name, ego),
        instance_token=token("inst", name),
        category=category,
        x=c * dx + s * dy,
        y=-s * dx + c * dy,
        z=0.8,
        width=width,
        length=length,
        height=1.6,
        yaw=gyaw - eyaw,
        vx=c * gvx + s * gvy,
        vy=-s * gvx + c * gvy,
        num_lidar_pts=20,
        num_radar_pts=1,
        visibility=4,
    )


def keyframe(
    t_s: float, ego: tuple[float, float, float], objects, *, speed: float, yaw_rate: float = 0.0
) -> Frame:
    return Frame(
        sample_token=token("sample", t_s, ego),
        scene="scene-0001",
        timestamp_us=T0_US + round(t_s * 1e6),
        telemetry=Telemetry(speed, yaw_rate, 0.0, math.degrees(ego[2]), "can_bus"),
        lidar=np.zeros((0, 3), dtype=np.float32),
        radar=(),
        objects=tuple(objects),
        ego_pose=pose(*ego),
    )


def inst(name: str) -> str:
    return token("inst", name)


# --- T1 track_closing ------------------------------------------------------------------------


def test_closing_speed_from_two_positions_one_second_apart():
    # ego still; a car drives at the ego: centre x 20 -> 17.5 -> 15 (nearest footprint point
    # centre - 2.25): d(t - 1.0) = 17.75, d(t) = 12.75; closing 5.0 m/s, TTC 12.75 / 5 = 2.55 s
    frames = [
        keyframe(t, (0.0, 0.0, 0.0), [seen("car", (0, 0, 0), x, 0.0, speed=0.0, gvx=-5.0)], speed=0.0)
        for t, x in ((0.0, 20.0), (0.5, 17.5), (1.0, 15.0))
    ]
    closing, ttc = temporal.track_closing(frames, inst("car"))
    assert closing == pytest.approx(5.0, abs=1e-12)
    assert ttc == pytest.approx(2.55, abs=1e-12)


def test_closing_uses_the_true_gap_and_each_frames_own_distance():
    # a parked car at global x 30 seen by an ego driving 10 m/s: ego-frame centres 30, 25, 20 at
    # 0, 0.5, 1.02 s (the keyframe came late: ego at 10.2); d 27.75 and 17.55 over 1.02 s
    egos = [(0.0, (0.0, 0.0, 0.0)), (0.5, (5.0, 0.0, 0.0)), (1.02, (10.2, 0.0, 0.0))]
    frames = [keyframe(t, e, [seen("parked", e, 30.0, 0.0, speed=10.0)], speed=10.0) for t, e in egos]
    closing, ttc = temporal.track_closing(frames, inst("parked"))
    assert closing == pytest.approx((27.75 - 17.55) / 1.02, abs=1e-12)
    assert closing == pytest.approx(10.0, abs=1e-12)  # a parked car closes at the ego's speed
    assert ttc == pytest.approx(17.55 / 10.0, abs=1e-12)


def test_closing_none_unless_annotated_at_all_k_and_inf_when_not_closing():
    car = [seen("car", (0, 0, 0), x, 0.0, speed=0.0) for x in (15.0, 15.02, 15.04)]
    frames = [keyframe(t, (0, 0, 0), [o], speed=0.0) for t, o in zip((0.0, 0.5, 1.0), car, strict=True)]
    # receding 0.04 m/s: closing -0.04 <= 0.1 -> TTC inf
    closing, ttc = temporal.track_closing(frames, inst("car"))
    assert closing == pytest.approx(-0.04, abs=1e-9) and ttc == math.inf
    # closing exactly 0.05 m/s (under 0.1): TTC inf
    slow = [seen("slow", (0, 0, 0), x, 0.0, speed=0.0) for x in (15.05, 15.025, 15.0)]
    frames = [keyframe(t, (0, 0, 0), [o], speed=0.0) for t, o in zip((0.0, 0.5, 1.0), slow, strict=True)]
    closing, ttc = temporal.track_closing(frames, inst("slow"))
    assert closing == pytest.approx(0.05, abs=1e-9) and ttc == math.inf
    # missing at the middle keyframe: not asked
    gap = [keyframe(0.0, (0, 0, 0), [car[0]], speed=0.0), keyframe(0.5, (0, 0, 0), [], speed=0.0)]
    gap.append(keyframe(1.0, (0, 0, 0), [car[2]], speed=0.0))
    assert temporal.track_closing(gap, inst("car")) is None
    assert temporal.track_closing(gap, inst("nobody")) is None


# --- T2 zone_history --------------------------------------------------------------------------


def test_zone_then_is_the_oldest_position_in_the_ego_frame_of_t():
    # ego drives +x at 10 m/s (global x 0, 5, 10); a pedestrian walks -y at 2 m/s from global
    # (12, 5) to (12, 3). In the ego frame of t (ego at x 10) its oldest centre is (2, 5): bearing
    # atan2(5, 2) = 68.2 deg -> L. In its own keyframe's frame it was (12, 5): 22.6 deg, FL.
    def ped(t, ego):
        return seen("ped", ego, 12.0, 5.0 - 2.0 * t, speed=10.0, gvy=-2.0, category="human.pedestrian.adult")

    egos = [(0.0, (0.0, 0.0, 0.0)), (0.5, (5.0, 0.0, 0.0)), (1.0, (10.0, 0.0, 0.0))]
    frames = [keyframe(t, e, [ped(t, e)], speed=10.0) for t, e in egos]
    assert frames[0].objects[0].zone == "FL"
    assert temporal.zone_then(frames, inst("ped")) == "L"


def test_zone_then_asked_only_of_movers_annotated_at_the_oldest():
    e = (0.0, 0.0, 0.0)
    slow = [
        keyframe(t, e, [seen("slow", e, 10.0, 2.0, speed=0.0, gvx=0.3, gvy=0.3)], speed=0.0)
        for t in (0, 0.5, 1)
    ]
    assert temporal.zone_then(slow, inst("slow")) is None  # |v| = 0.42 < 0.5
    mover = seen("m", e, 10.0, 2.0, speed=0.0, gvx=0.5)  # |v| = 0.5: asked
    frames = [keyframe(0.0, e, [mover], speed=0.0), keyframe(0.5, e, [mover], speed=0.0)]
    frames.append(keyframe(1.0, e, [mover], speed=0.0))
    assert temporal.zone_then(frames, inst("m")) == "F"  # bearing 11.3 deg
    late = [keyframe(0.0, e, [], speed=0.0), keyframe(0.5, e, [mover], speed=0.0), frames[2]]
    assert temporal.zone_then(late, inst("m")) is None


# --- T3 decision_confirmed --------------------------------------------------------------------


def _oncoming(t: float, x_ego: float) -> Object:
    # a car at global x 32 at t = 0 driving at the ego at 4 m/s; ego at 10 m/s: closing 14 m/s
    return seen("oncoming", (x_ego, 0, 0), 32.0 - 4.0 * t, 0.0, speed=10.0, gvx=-4.0)


def test_eb_confirmed_at_both_keyframes_stays_eb():
    prev = keyframe(0.5, (6.0, 0, 0), [_oncoming(0.5, 6.0)], speed=10.0)
    cur = keyframe(1.0, (11.0, 0, 0), [_oncoming(1.0, 11.0)], speed=10.0)
    # t - 0.5 s (ego x 6): centre 30 - 6 = 24, d 21.75, TTC 21.75 / 14 = 1.554 -> BRAKE, not EB yet;
    # t (ego x 11): centre 28 - 11 = 17, d 14.75, TTC 1.054 -> EB
    assert prev.objects[0].action == "BRAKE"
    assert cur.objects[0].ttc_s == pytest.approx((28.0 - 11.0 - 2.25) / 14.0)  # 1.054 -> EB
    assert cur.required_action == "EMERGENCY_BRAKE"
    # EB only at t: the truth drops to BRAKE
    assert temporal.confirmed_action(prev, cur) == "BRAKE"
    # one keyframe later (ego x 16, centre 26 - 16 = 10, d 7.75, TTC 0.554): EB at both -> EB
    nxt = keyframe(1.5, (16.0, 0, 0), [_oncoming(1.5, 16.0)], speed=10.0)
    assert temporal.confirmed_action(cur, nxt) == "EMERGENCY_BRAKE"


def test_confirmation_needs_the_same_instance_and_keeps_other_actions():
    cur = keyframe(1.0, (11.0, 0, 0), [_oncoming(1.0, 11.0)], speed=10.0)
    other = seen("other", (6.0, 0, 0), 13.0, 0.0, speed=10.0)  # d 4.75, TTC 0.475: EB, another car
    prev = keyframe(0.5, (6.0, 0, 0), [other], speed=10.0)
    assert prev.objects[0].action == "EMERGENCY_BRAKE" and prev.objects[0].path_threat
    assert temporal.confirmed_action(prev, cur) == "BRAKE"
    # a BRAKE path threat at t is kept without confirmation; MAINTAIN with no path threat
    brake = keyframe(1.0, (0, 0, 0), [seen("b", (0, 0, 0), 22.25, 0.0, speed=10.0)], speed=10.0)
    assert brake.required_action == "BRAKE"  # d 20, TTC 2.0
    assert temporal.confirmed_action(keyframe(0.5, (0, 0, 0), [], speed=10.0), brake) == "BRAKE"
    side = keyframe(1.0, (0, 0, 0), [seen("s", (0, 0, 0), 10.0, 6.0, speed=10.0)], speed=10.0)
    assert temporal.confirmed_action(side, side) == "MAINTAIN"


# --- the MAINTAIN outcome ---------------------------------------------------------------------


def _braking_lead(t: float) -> float:
    """Global x of a lead car's centre: 15 m ahead at t = 0, 10 m/s, braking 6 m/s^2 to a stop at
    10 / 6 s after 100 / 12 m."""
    stop = 10.0 / 6.0
    tau = min(t, stop)
    return 15.0 + 10.0 * tau - 3.0 * tau * tau


def test_lead_vehicle_braking_conflicts_with_maintain_at_1_8_s():
    # The recorded ego braked with the lead (its own pose at 10 tau - 3 tau^2), so the lead stays
    # 15 m ahead in every recorded keyframe; the MAINTAIN ego keeps 10 m/s.
    # Lead centre at the keyframes 0 .. 3.0 s: 15, 19.25, 22, 23.25, 23.333 ...; interpolated
    # linearly between them. Contact when the ego's front (10 tau + 3.3) reaches the lead's rear
    # (centre - 2.25): at 1.7 s 20.3 < 23.283 - 2.25 = 21.033; at 1.8 s 21.3 >= 23.300 - 2.25.
    frames = []
    for k in range(7):
        t = 0.5 * k
        ego_x = _braking_lead(t) - 15.0  # the recorded ego followed at 15 m
        ego = (ego_x, 0.0, 0.0)
        v_lead = max(0.0, 10.0 - 6.0 * t)
        frames.append(
            keyframe(
                t, ego, [seen("lead", ego, _braking_lead(t), 0.0, speed=v_lead, gvx=v_lead)], speed=v_lead
            )
        )
    current, future = frames[0], frames[1:]
    assert current.required_action == "MAINTAIN"  # same speed at t: closing 0, TTC inf
    out = temporal.outcome(current, future)
    assert out == temporal.Outcome("conflict", 1.8, inst("lead"))
    # the rule called it MAINTAIN: a conflict the rule misses
    agreement = temporal.rule_outcome_agreement([(current.required_action, out.status)])
    assert agreement["conflict_called_maintain"] == 1 and agreement["conflict_maintain_share"] == 1.0


def _passing(y: float) -> list[Frame]:
    # ego at 10 m/s (recorded too) passes a parked car at global (20, y): keyframes 0 .. 3 s
    frames = []
    for k in range(7):
        ego = (5.0 * k, 0.0, 0.0)
        frames.append(keyframe(0.5 * k, ego, [seen("parked", ego, 20.0, y, speed=10.0)], speed=10.0))
    return frames


def test_car_parked_beside_the_corridor_never_conflicts():
    # the widened ego reaches |y| <= 1.4; the parked car's inner edge at 3.5 - 0.9 = 2.6
    frames = _passing(3.5)
    assert frames[0].required_action == "MAINTAIN"  # not a path threat (section 3)
    assert temporal.outcome(frames[0], frames[1:]) == temporal.Outcome("clear")
    # inner edge at 2.35 - 0.9 = 1.45 > 1.4: still clear; at 2.25 - 0.9 = 1.35 the ego scrapes it
    # when its front (10 tau + 3.3) passes the car's rear at 17.75: tau >= 1.445 -> 1.5 s
    assert temporal.outcome(_passing(2.35)[0], _passing(2.35)[1:]).status == "clear"
    side = _passing(2.25)
    assert temporal.outcome(side[0], side[1:]) == temporal.Outcome("conflict", 1.5, inst("parked"))


def test_scene_end_with_less_than_h_minus_slack_of_future_is_unscored():
    frames = _passing(2.25)
    # keyframes 0 .. 2.5 s: the last lies before t + 3.0 - 0.25 = 2.75 s
    assert temporal.outcome(frames[0], frames[1:6]) == temporal.Outcome("unscored")
    assert temporal.outcome(frames[0], []) == temporal.Outcome("unscored")
    # a keyframe exactly at 2.75 s is enough (the conflict at 1.5 s lies inside it)
    late = keyframe(2.75, (27.5, 0, 0), [seen("parked", (27.5, 0, 0), 20.0, 2.25, speed=10.0)], speed=10.0)
    assert temporal.outcome(frames[0], [*frames[1:6], late]).status == "conflict"
    # no conflict is invented past the last keyframe: after 2.75 s no box exists
    clear = _passing(3.5)
    assert temporal.outcome(clear[0], clear[1:5] + [late]).status == "clear"


def test_conflict_from_behind_is_counted_apart():
    # ego 5 m/s; a car behind at global x -8 (front -5.75) at 15 m/s: its front meets the ego's
    # rear edge (-0.8 + 5 tau) when -5.75 + 15 tau >= -0.8 + 5 tau: tau >= 0.495 -> 0.5 s, the
    # overlap [-0.8, -0.75] behind the rear axle
    def frames_with(extra):
        out = []
        for k in range(7):
            t, ego = 0.5 * k, (5.0 * 0.5 * k, 0.0, 0.0)
            objs = [seen("behind", ego, -8.0 + 15.0 * t, 0.0, speed=5.0, gvx=15.0)] + extra(t, ego)
            out.append(keyframe(t, ego, objs, speed=5.0))
        return out

    alone = frames_with(lambda t, ego: [])
    assert temporal.outcome(alone[0], alone[1:]) == temporal.Outcome("rear_conflict", 0.5, inst("behind"))
    # with a parked car ahead the ego reaches later (rear at 16.75: 5 tau + 3.3 >= 16.75 -> 2.69 ->
    # 2.7 s), the frame is a conflict: a front conflict outranks an earlier one from behind
    both = frames_with(lambda t, ego: [seen("ahead", ego, 19.0, 0.0, speed=5.0)])
    assert temporal.outcome(both[0], both[1:]) == temporal.Outcome("conflict", 2.7, inst("ahead"))


def test_the_maintain_ego_follows_its_yaw_rate_arc():
    x, y, heading = temporal.ego_pose_at(10.0, 0.5, 1.0)
    assert x == pytest.approx(10.0 * math.sin(0.5) / 0.5, abs=1e-12)  # 9.58851
    assert y == pytest.approx(10.0 * (1.0 - math.cos(0.5)) / 0.5, abs=1e-12)  # 2.44835
    assert heading == pytest.approx(0.5)
    assert temporal.ego_pose_at(10.0, 0.0009, 1.0) == (10.0, 0.0, 0.0)  # |w| < 1e-3: straight
    x, y, _ = temporal.ego_pose_at(10.0, -0.5, 1.0)
    assert (x, y) == (pytest.approx(9.58851, abs=1e-5), pytest.approx(-2.44835, abs=1e-5))
    # a car parked on the arc's position at 2 s (x 16.829, y 9.194, heading 1 rad): a conflict for
    # an ego turning at 0.5 rad/s, clear for one driving straight
    gx, gy = 20.0 * math.sin(1.0), 20.0 * (1.0 - math.cos(1.0))

    def scene(yaw_rate):
        frames = []
        for k in range(7):
            ego = (5.0 * k, 0.0, 0.0)  # the recorded ego drove straight; only t's telemetry counts
            frames.append(
                keyframe(
                    0.5 * k,
                    ego,
                    [seen("arc", ego, gx, gy, speed=10.0, gyaw=1.0)],
                    speed=10.0,
                    yaw_rate=yaw_rate,
                )
            )
        return frames

    turning, straight = scene(0.5), scene(0.0)
    # on the arc the car's rear lies 10 (2 - tau) - 2.25 m of arc ahead of the ego's origin (the
    # chord about as long on a 20 m radius): it reaches the ego's front (3.3 m) at tau ~ 1.445 -> 1.5
    assert temporal.outcome(turning[0], turning[1:]) == temporal.Outcome("conflict", 1.5, inst("arc"))
    assert temporal.outcome(straight[0], straight[1:]) == temporal.Outcome("clear")


def test_rule_outcome_agreement_counts():
    pairs = [
        ("EMERGENCY_BRAKE", "clear"),
        ("EMERGENCY_BRAKE", "conflict"),
        ("EMERGENCY_BRAKE", "unscored"),
        ("MAINTAIN", "conflict"),
        ("BRAKE", "conflict"),
        ("MAINTAIN", "rear_conflict"),
        ("MAINTAIN", "clear"),
    ]
    assert temporal.rule_outcome_agreement(pairs) == {
        "scored": 5,
        "conflicts": 3,
        "clear": 2,
        "eb_without_conflict": 1,
        "eb_clear_share": 0.5,
        "conflict_called_maintain": 1,
        "conflict_maintain_share": pytest.approx(1 / 3),
        "rear_conflicts": 1,
        "unscored": 1,
    }
    empty = temporal.rule_outcome_agreement([])
    assert empty["eb_clear_share"] is None and empty["conflict_maintain_share"] is None


# --- poses ------------------------------------------------------------------------------------


def test_into_ego_frame_known_transform():
    # frame A: ego at the global origin facing +y (yaw 90 deg); frame B: at the origin facing +x.
    # A's object at ego (10, 0) lies at global (0, 10): B sees it at (0, 10), heading +90 deg, its
    # velocity A-(5, 0) becomes B-(0, 5); a radar return and a LiDAR point go the same way.
    a_pose, b_pose = pose(0.0, 0.0, math.pi / 2), pose(0.0, 0.0, 0.0)
    o = seen("o", (0, 0, 0), 10.0, 0.0, speed=3.0, gvx=5.0)
    det = RadarDetection("RADAR_FRONT", 10.0, 0.0, 5.0, 0.0, 0, 0, 3, 0)
    a = Frame(
        "a",
        "scene-0001",
        T0_US,
        Telemetry(3.0, 0.0, 0.0, 90.0, "can_bus"),
        np.array([[10.0, 0.0, 1.0]], dtype=np.float32),
        (det,),
        (o,),
        ego_pose=a_pose,
    )
    b = keyframe(0.5, (0.0, 0.0, 0.0), [], speed=3.0)
    moved = temporal.into_ego_frame(a, b)
    m = moved.objects[0]
    assert (m.x, m.y, m.z) == (pytest.approx(0.0, abs=1e-12), pytest.approx(10.0), pytest.approx(0.8))
    assert m.yaw == pytest.approx(math.pi / 2) and (m.vx, m.vy) == (
        pytest.approx(0.0, abs=1e-12),
        pytest.approx(5.0),
    )
    # physics stays that of A's own keyframe
    assert (m.distance_m, m.zone, m.ttc_s, m.action) == (o.distance_m, o.zone, o.ttc_s, o.action)
    assert moved.lidar.tolist() == [[pytest.approx(0.0, abs=1e-6), 10.0, 1.0]]
    r = moved.radar[0]
    assert (r.x, r.y, r.vx_comp, r.vy_comp) == pytest.approx((0.0, 10.0, 0.0, 5.0), abs=1e-12)
    assert moved.ego_pose == b_pose and moved.timestamp_us == a.timestamp_us


@pytest.mark.parametrize("tilt", [0.0, 1.0])
def test_into_ego_frame_round_trip_with_rotated_translated_poses(tilt):
    rng = np.random.default_rng(7)
    # poses with yaw, and (tilt 1) a little pitch and roll: a tilted road
    a_pose = (412.3, 1180.7, 0.4, *(_quat(0.6, 0.02 * tilt, -0.01 * tilt)))
    b_pose = (420.9, 1176.1, 0.7, *(_quat(-0.35, -0.015 * tilt, 0.03 * tilt)))
    objs = [
        seen(f"o{i}", (0, 0, 0), float(x), float(y), speed=6.0, gyaw=float(yaw), gvx=float(vx), gvy=float(vy))
        for i, (x, y, yaw, vx, vy) in enumerate(rng.uniform(-30, 30, size=(5, 5)))
    ]
    radar = tuple(
        RadarDetection("RADAR_FRONT", float(x), float(y), float(vx), float(vy), 0, 0, 3, 1)
        for x, y, vx, vy in rng.uniform(-20, 20, size=(4, 4))
    )
    pts = rng.uniform(-40, 40, size=(50, 3)).astype(np.float32)
    a = Frame(
        "a",
        "scene-0001",
        T0_US,
        Telemetry(6.0, 0.1, 0.0, 30.0, "can_bus"),
        pts,
        radar,
        tuple(objs),
        ego_pose=a_pose,
    )
    b = Frame("b", "scene-0001", T0_US + 500_000, a.telemetry, pts[:0], (), (), ego_pose=b_pose)
    there = temporal.into_ego_frame(a, b)
    assert np.abs(there.lidar - a.lidar).max() > 1.0  # it moved
    back = temporal.into_ego_frame(there, a)
    assert np.allclose(back.lidar, a.lidar, atol=1e-4)
    for o, r in zip(a.objects, back.objects, strict=True):
        assert (r.x, r.y, r.z) == pytest.approx((o.x, o.y, o.z), abs=1e-9)
        if not tilt:  # a velocity is kept in the ground plane (no vz): exact only between level poses
            assert (r.vx, r.vy) == pytest.approx((o.vx, o.vy), abs=1e-9)
        assert math.remainder(r.yaw - o.yaw, math.tau) == pytest.approx(0.0, abs=1e-9)
        assert np.allclose(r.rotation_matrix, o.rotation_matrix, atol=1e-12)
    for d, r in zip(a.radar, back.radar, strict=True):
        if not tilt:  # a detection is taken at z = 0 and kept in the ground plane
            assert (r.x, r.y, r.vx_comp, r.vy_comp) == pytest.approx(
                (d.x, d.y, d.vx_comp, d.vy_comp), abs=1e-9
            )
    # relative_pose composes: a -> b -> a is the identity
    m = temporal.relative_pose(b_pose, a_pose) @ temporal.relative_pose(a_pose, b_pose)
    assert np.allclose(m, np.eye(4), atol=1e-12)


def _quat(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the z-y-x (yaw, pitch, roll) rotation."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def test_a_frame_without_a_pose_cannot_be_moved():
    a = keyframe(0.0, (0, 0, 0), [], speed=0.0)
    handmade = Frame("h", "scene-0001", T0_US, a.telemetry, a.lidar, (), ())
    with pytest.raises(ValueError, match="no ego pose"):
        temporal.into_ego_frame(handmade, a)


def test_ego_contact_agrees_with_shapely():
    """The contact test (bounding circles, then separating axes) against shapely's polygon
    intersection, independently: seeded random boxes around random ego poses."""
    from shapely.affinity import rotate, translate
    from shapely.geometry import Polygon, box

    rng = np.random.default_rng(11)
    counts = {"front": 0, "rear": 0, None: 0}
    for _ in range(3000):
        ex, ey, heading = (float(v) for v in rng.uniform((-5, -5, -math.pi), (5, 5, math.pi)))
        bx, by = ex + float(rng.uniform(-9, 9)), ey + float(rng.uniform(-6, 6))
        yaw, width, length = (
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(0.4, 2.6)),
            float(rng.uniform(0.4, 8)),
        )
        pose = temporal.TrackBox(0.0, bx, by, yaw, width, length)
        got = temporal.ego_contact(pose, (ex, ey, heading))
        corners = geometry.footprint(bx, by, width, length, yaw)
        # the object in the ego's own frame at the instant, via shapely's transforms
        obj_poly = rotate(translate(Polygon(corners), -ex, -ey), -heading, origin=(0, 0), use_radians=True)
        front_part = obj_poly.intersection(box(0.0, -1.4, 3.3, 1.4))
        if not front_part.is_empty and front_part.bounds[2] > 0.0:
            want = "front"
        elif obj_poly.intersects(box(-0.8, -1.4, 0.0, 1.4)):
            want = "rear"
        else:
            want = None
        assert got == want, (ex, ey, heading, bx, by, yaw, width, length)
        counts[want] += 1
    assert min(counts.values()) > 50  # every outcome is exercised
