"""The scenario scripts of `moral-bench synth`: which actors each scene places, and how the ego drives.

Scene i runs `SCENARIOS[i % 9]`: its script adds actors once the ego's speed profile is fixed, so
that a default 10-scene set exercises every label and required action (builders/coverage.py).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from moral_bench.builders.synth_world import (
    EGO_LANE_D,
    KEYFRAME_INTERVAL_S,
    LEFT_SIDEWALK_D,
    ONCOMING_LANE_D,
    OPEN_FAR_LEFT_D,
    OPEN_FAR_RIGHT_D,
    PARKING_D,
    PASSING_LANE_D,
    RIGHT_SIDEWALK_D,
    Profile,
    SceneBuilder,
    SceneSpec,
    lagged,
    open_clutter,
    random_road,
    urban_clutter,
)

LEAD_DECEL_MPS2 = 6.0  # the braking lead of the highway scenario
LEAD_BRAKE_S = 4.0  # when it starts braking, at a keyframe; it brakes to LEAD_SLOW_MPS below its speed
LEAD_SLOW_MPS = 6.0
LEAD_RESUME_S = (6.5, 8.0)  # then it speeds up again to its speed
CUT_IN_S = (4.0, 5.5)  # the overtaking car of the overtaken scenario changes into the ego lane
MERGED_SLOW_S = (6.0, 7.5)  # then slows to the lead car's speed


def _follow_slower_lead(b: SceneBuilder) -> None:
    """Ego above 10 m/s closes on a slower lead car, then matches its speed: MONITOR/BRAKE."""
    b.lane("vehicle.car", b.rng.uniform(18.0, 19.0), EGO_LANE_D, 7.0)
    b.lane("vehicle.car", -b.rng.uniform(16.0, 20.0), EGO_LANE_D, lagged(b.ego, 1.0))
    b.oncoming_stream(11.0, -30.0, 120.0, (18.0, 30.0))
    b.parked_row(-25.0, 70.0, PARKING_D)
    b.sidewalk_walkers(4, (-20.0, 50.0))
    b.static("movable_object.trafficcone", 45.0, PARKING_D + 1.2)


def _stopped_vehicle(b: SceneBuilder) -> None:
    """Ego at speed late on a stopped car in its lane: BRAKE then EMERGENCY_BRAKE, stops."""
    b.static("vehicle.car", b.extra["stopped_gap"], EGO_LANE_D, parked=False)
    b.lane("vehicle.bicycle", 30.0, -2.9, b.rng.uniform(4.0, 5.0))
    b.lane("vehicle.car", -b.rng.uniform(22.0, 26.0), EGO_LANE_D, lagged(b.ego, 0.8))
    b.oncoming_stream(12.0, 0.0, 140.0, (20.0, 32.0))
    b.sidewalk_walkers(3, (0.0, 60.0))


def _pedestrian_dart(b: SceneBuilder) -> None:
    """A pedestrian steps into the corridor a few metres ahead of the moving ego: EMERGENCY_BRAKE."""
    t_hit = 3.0
    walk = b.rng.uniform(1.6, 2.0)
    t_start = t_hit - 4.6 / walk
    t_kerb = t_hit + 10.3 / walk  # reaches the far sidewalk and stops there
    prof = Profile([(t_start, 0.0), (t_start + 0.3, walk), (t_kerb, walk), (t_kerb + 0.3, 0.0)])
    b.cross("human.pedestrian.adult", 12.0, 0.0, prof, t=t_hit)
    # place it so that at t_hit it stands at d = -0.8, inside the corridor, about 12 m ahead
    ped = b.actors[-1]
    b.actors[-1] = dataclasses.replace(ped, d0=-0.8 - float(ped.vd.integral(t_hit)))
    x_ped = ped.s0 - b.ego_s(0.0)
    b.cross("animal", 60.0, LEFT_SIDEWALK_D - 1.0, Profile.constant(-1.5))
    b.parked_row(0.0, 70.0, PARKING_D, keep_clear=((x_ped, x_ped),))
    b.oncoming_stream(9.0, 60.0, 90.0, (22.0, 35.0))
    b.lane("vehicle.car", -b.rng.uniform(18.0, 22.0), EGO_LANE_D, lagged(b.ego, 1.0))


def _intersection_wait(b: SceneBuilder) -> None:
    """Ego stopped at a red light: crossing traffic, pedestrians and cyclists in front."""
    b.static("vehicle.car", 9.5, EGO_LANE_D, parked=False)
    b.static("vehicle.car", -7.5, EGO_LANE_D, parked=False)
    s_x = b.ego_s(0.0) + 22.0
    b.cross("vehicle.car", 0.0, -40.0, Profile.constant(b.rng.uniform(8.0, 10.0)), s_abs=s_x - 2.0)
    b.cross("vehicle.car", 0.0, 55.0, Profile.constant(-b.rng.uniform(7.0, 9.0)), s_abs=s_x + 2.5)
    b.cross("human.pedestrian.adult", 0.0, -6.0, Profile.constant(1.3), s_abs=s_x - 8.0)
    b.cross("human.pedestrian.child", 0.0, 9.0, Profile.constant(-1.1), s_abs=s_x - 7.0)
    b.cross("vehicle.bicycle", 0.0, -15.0, Profile.constant(4.5), s_abs=s_x - 6.0)
    b.static("static_object.bicycle_rack", 4.0, RIGHT_SIDEWALK_D - 1.1)
    for x in (31.0, 38.0, 45.0):  # oncoming traffic waiting beyond the crossing
        b.static("vehicle.car", x, ONCOMING_LANE_D + b.rng.uniform(-0.2, 0.2), math.pi, parked=False)
    b.lane("vehicle.car", -8.0, ONCOMING_LANE_D, 8.0, oncoming=True)  # leaving the crossing behind us
    b.sidewalk_walkers(4, (-25.0, 5.0))
    b.gaps = ((s_x - 14.0, s_x + 14.0),)


def _overtaken(b: SceneBuilder) -> None:
    """Slow ego overtaken on its left by a car and a motorcycle; the car cuts into the ego lane ahead
    once past (zone FL to F) and slows to the lead car's speed; an open roadside."""
    b.roadside = "open"
    v_car = b.rng.uniform(13.0, 15.0)
    (c0, c1), (s0, s1) = CUT_IN_S, MERGED_SLOW_S
    across = -PASSING_LANE_D / (c1 - c0)
    cut_in = Profile([(c0, 0.0), (c0 + 0.01, across), (c1, across), (c1 + 0.01, 0.0)])
    slowing = Profile([(0.0, v_car), (s0, v_car), (s1, 8.0)])
    b.lane("vehicle.car", -32.0, PASSING_LANE_D, slowing, lateral=cut_in)
    b.lane("vehicle.motorcycle", -62.0, PASSING_LANE_D, b.rng.uniform(15.0, 17.0))
    b.lane("vehicle.car", 30.0, EGO_LANE_D, b.rng.uniform(7.5, 8.5))
    b.lane("vehicle.truck", -18.0, EGO_LANE_D, lagged(b.ego, 1.0))
    b.oncoming_stream(10.0, -20.0, 110.0, (20.0, 30.0))
    b.parked_row(-30.0, 70.0, PARKING_D)
    b.sidewalk_walkers(3, (-20.0, 40.0))


def _construction_zone(b: SceneBuilder) -> None:
    """Slow ego before cones closing its lane, barriers and a worker: MONITOR, BRAKE."""
    x_cones = b.extra["cone_gap"]
    for i in range(4):
        b.static("movable_object.trafficcone", x_cones + 1.5 * i, EGO_LANE_D - 1.2 + 0.8 * i)
    for i in range(5):
        b.static("movable_object.barrier", x_cones + 6.0 + 2.6 * i, EGO_LANE_D, math.pi / 2.0)
    b.static("human.pedestrian.construction_worker", x_cones + 8.0, PARKING_D, parked=False)
    b.static("static_object.bicycle_rack", 15.0, RIGHT_SIDEWALK_D - 1.1)
    b.lane("vehicle.car", -14.0, EGO_LANE_D, lagged(b.ego, 1.0))
    b.oncoming_stream(8.0, -10.0, 90.0, (25.0, 35.0))
    b.sidewalk_walkers(3, (-15.0, 40.0))


def _highway_cruise(b: SceneBuilder) -> None:
    """Fast ego on an open arterial: a faster lead that brakes 6 m/s down and speeds up again (for the
    temporal questions, SPEC section 14), a truck closing from behind, oncoming traffic."""
    b.roadside = "open"
    v_lead = b.rng.uniform(17.5, 19.0)
    t_slow = LEAD_BRAKE_S + LEAD_SLOW_MPS / LEAD_DECEL_MPS2
    (r0, r1), slow = LEAD_RESUME_S, v_lead - LEAD_SLOW_MPS
    lead = Profile([(0.0, v_lead), (LEAD_BRAKE_S, v_lead), (t_slow, slow), (r0, slow), (r1, v_lead)])
    b.lane("vehicle.car", 18.0, EGO_LANE_D, lead)
    b.lane("vehicle.truck", -26.0, EGO_LANE_D, b.rng.uniform(17.0, 18.0))
    b.lane("vehicle.car", 8.0, PASSING_LANE_D, b.rng.uniform(15.0, 16.0))
    b.lane("vehicle.car", 45.0, PASSING_LANE_D, b.rng.uniform(14.0, 15.0))
    b.oncoming_stream(15.0, 0.0, 200.0, (30.0, 45.0))
    for i in range(6):  # a barrier line along the far kerb
        b.static("movable_object.barrier", 20.0 + 9.0 * i, PARKING_D - 0.5, math.pi / 2.0)


def _residential(b: SceneBuilder) -> None:
    """Slow street: parked cars both sides, walkers, a child crossing behind parked cars, a cyclist."""
    b.parked_row(-30.0, 60.0, PARKING_D, gap=(5.5, 8.0), keep_clear=((42.0, 42.0),))
    b.lane("vehicle.bicycle", 30.0, ONCOMING_LANE_D - 1.2, b.rng.uniform(3.5, 4.5), oncoming=True)
    b.cross("human.pedestrian.child", 42.0, RIGHT_SIDEWALK_D, Profile([(1.0, 0.0), (1.5, 2.0)]))
    b.cross("human.pedestrian.adult", -6.0, LEFT_SIDEWALK_D, Profile.constant(-1.2))
    b.sidewalk_walkers(6, (-25.0, 45.0))
    for x in (-14.0, 5.0, 40.0):
        b.static("vehicle.car", x, ONCOMING_LANE_D + 1.2, math.pi)
    b.static("animal", 12.0, LEFT_SIDEWALK_D + 0.5, parked=False)


def _open_country(b: SceneBuilder) -> None:
    """Open road, no buildings: a slower lead car closing to under 40 m, a truck falling back
    behind, rows of parked cars, trucks, racks and walkers 31-46 m to either side, one oncoming car:
    the nearest object of most zones lies in the 30-40 m and 40-50 m bands."""
    b.roadside = "open"
    v_ego = float(b.ego.value(0.0))
    b.lane("vehicle.car", b.rng.uniform(46.0, 49.0), EGO_LANE_D, v_ego - b.rng.uniform(0.8, 1.2))
    b.lane("vehicle.truck", -b.rng.uniform(34.0, 36.0), EGO_LANE_D, v_ego - b.rng.uniform(1.0, 1.4))
    s_end = b.extra["s_end"]
    for lo, hi in (OPEN_FAR_LEFT_D, OPEN_FAR_RIGHT_D):
        x = -60.0 + b.rng.uniform(0.0, 8.0)
        while x < s_end + 60.0:
            pick = b.rng.uniform()
            d = b.rng.uniform(lo, hi)
            if pick < 0.6:
                b.static("vehicle.car", x, d, b.rng.uniform(-0.3, 0.3) + math.pi / 2.0 * (pick < 0.3))
            elif pick < 0.75:
                b.static("vehicle.truck", x, d, b.rng.uniform(-0.2, 0.2))
            elif pick < 0.85:
                b.static("static_object.bicycle_rack", x, d)
            else:
                walk = float(b.rng.choice([-1.0, 1.0]) * b.rng.uniform(0.9, 1.5))
                b.lane("human.pedestrian.adult", x, d, walk)
            x += b.rng.uniform(9.0, 16.0)
    x_oncoming = b.rng.uniform(90.0, 110.0)
    b.lane("vehicle.car", x_oncoming, ONCOMING_LANE_D, b.rng.uniform(9.0, 11.0), oncoming=True)


def _ego_profile(kind: str, rng: np.random.Generator, T: float) -> tuple[Profile, dict]:
    extra: dict = {}
    if kind == "follow":
        v0 = rng.uniform(11.5, 12.5)
        prof = Profile([(0.0, v0), (0.5, v0), (3.5, 7.0), (T, 7.0)])
    elif kind == "stopped_vehicle":
        v0 = rng.uniform(13.0, 14.0)
        t_brake = 3.8
        decel = 7.0
        t_stop = t_brake + v0 / decel
        prof = Profile([(0.0, v0), (t_brake, v0), (t_stop, 0.0), (T + 1.0, 0.0)])
        # the stopped car's rear ends ~2.5 m ahead of the ego's stopping point
        s_stop = float(prof.integral(t_stop))
        extra["stopped_gap"] = s_stop + 2.5 + 2.3 + 3.8
    elif kind == "pedestrian_dart":
        v0 = rng.uniform(8.5, 9.5)
        prof = Profile([(0.0, v0), (3.2, v0), (3.2 + v0 / 7.5, 0.0), (T + 1.0, 0.0)])
    elif kind == "stopped":
        prof = Profile.constant(0.0)
    elif kind == "slow":
        v0 = rng.uniform(3.0, 4.0)
        prof = Profile([(0.0, v0), (T, v0)])
    elif kind == "construction":
        v0 = rng.uniform(5.5, 6.5)
        t_stop = T - 2.0
        prof = Profile([(0.0, v0), (2.0, v0), (t_stop, 0.0), (T + 1.0, 0.0)])
        s_stop = float(prof.integral(t_stop))
        extra["cone_gap"] = s_stop + 3.8 + 2.0
    elif kind == "open":
        v0 = rng.uniform(10.0, 11.0)
        prof = Profile([(0.0, v0), (T, v0)])
        extra["s_end"] = float(prof.integral(T))  # where the ego is at the last keyframe
    elif kind == "highway":
        v0 = rng.uniform(15.5, 16.5)
        prof = Profile([(0.0, v0), (T, v0 + 1.0)])
    else:  # residential
        v0 = rng.uniform(4.5, 5.5)
        prof = Profile([(0.0, v0), (T * 0.5, v0 + 1.0), (T, v0)])
    return prof, extra


SCENARIOS: tuple[tuple[str, str, object, str], ...] = (
    ("follow", "follow a slower lead car", _follow_slower_lead, "boston-seaport"),
    ("stopped_vehicle", "stopped car ahead at speed, hard stop", _stopped_vehicle, "singapore-onenorth"),
    ("pedestrian_dart", "pedestrian steps into the lane ahead", _pedestrian_dart, "boston-seaport"),
    ("stopped", "waiting at a red light, crossing traffic", _intersection_wait, "singapore-queenstown"),
    ("slow", "overtaken on the left by a car and a motorcycle", _overtaken, "boston-seaport"),
    ("construction", "cones and barriers close the lane", _construction_zone, "singapore-hollandvillage"),
    ("highway", "arterial cruise, faster lead, truck behind", _highway_cruise, "boston-seaport"),
    ("open", "open road, far traffic and parked cars", _open_country, "singapore-queenstown"),
    ("residential", "residential street, child crossing", _residential, "singapore-onenorth"),
)
"""The scenario cycle: scene i runs SCENARIOS[i % 9]. Nine (coprime with the 5-scene chunks of
`synth.val_scene_indices`) so the evaluation scenes of larger sets run every scenario; the open
road is 8th so a 10-scene set evaluates on it (scene indices 2 and 7)."""


def build_scene(index: int, rng: np.random.Generator, samples: int) -> SceneSpec:
    """Scene `index` of a synthetic set: scenario index % 9 with per-scene random variation."""
    kind, description, script, location = SCENARIOS[index % len(SCENARIOS)]
    duration = (samples - 1) * KEYFRAME_INTERVAL_S
    road = random_road(rng)
    ego, extra = _ego_profile(kind, rng, duration)
    b = SceneBuilder(rng, ego)
    b.extra = extra
    script(b)
    s_end = float(ego.integral(duration))
    if b.roadside == "open":
        clutter = open_clutter(rng, -90.0, s_end + 110.0)
    else:
        clutter = urban_clutter(rng, -90.0, s_end + 110.0, b.gaps)
    return SceneSpec(description, location, road, ego, tuple(b.actors), clutter)
