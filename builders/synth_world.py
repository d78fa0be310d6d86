"""The procedural world behind `moral-bench synth`: roads, the ego, actors and clutter.

Everything lives on a flat ground plane (z = 0). A road is a circular arc (or a straight line);
positions on it are road coordinates (s along the centre line of the ego lane, d to its left,
metres). Motion is scripted as piecewise-linear speed profiles along s and d, so positions,
velocities and accelerations are exact closed forms, the same for every sensor, table and message.

The scenario scripts (builders/synth_scenarios.py) place the actors and line the roads with
unannotated structure of two kinds (`ROADSIDES`), so a known share of the zones holds LiDAR
clutter; the truth is extracted back from the written files, not taken from these intentions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

KEYFRAME_INTERVAL_S = 0.5
# Lane layout in road coordinates (d, metres, left positive); right-hand traffic.
EGO_LANE_D = 0.0
PASSING_LANE_D = 3.5
ONCOMING_LANE_D = 7.0
PARKING_D = -3.8
RIGHT_SIDEWALK_D = -6.0
LEFT_SIDEWALK_D = 10.0
FACADE_RIGHT_D = -9.5
FACADE_LEFT_D = 14.5
LANE_LINES_D: tuple[float, ...] = (-1.75, 1.75, 5.25, 8.75)
# Open country (no facades): the verge pole line, a fence now and then, and the far rows of
# parked cars and walkers either side that put the nearest object of most zones 30-50 m away.
OPEN_POLE_D = -6.5
OPEN_FENCE_D = 11.5
OPEN_FAR_LEFT_D = (31.0, 37.0)
OPEN_FAR_RIGHT_D = (-46.0, -40.0)
ROADSIDES = ("urban", "open")  # urban: facades, poles and trees (`urban_clutter`); open: `open_clutter`


class Profile:
    """A piecewise-linear function of time (constant outside its knots) and its exact integral
    (of a speed in m/s: the distance covered since t = 0)."""

    def __init__(self, knots: list[tuple[float, float]]):
        pts: list[tuple[float, float]] = []
        for t, v in sorted(knots):  # a repeated knot time keeps its last value (a step)
            if pts and t - pts[-1][0] < 1e-9:
                pts[-1] = (pts[-1][0], v)
            else:
                pts.append((t, v))
        if len(pts) == 1:  # a constant: one segment of length 1 s
            pts.append((pts[0][0] + 1.0, pts[0][1]))
        self.t = np.array([p[0] for p in pts], dtype=np.float64)
        self.v = np.array([p[1] for p in pts], dtype=np.float64)
        seg = np.diff(self.t)
        self.slope = np.diff(self.v) / seg
        self.cum = np.concatenate([[0.0], np.cumsum(0.5 * (self.v[:-1] + self.v[1:]) * seg)])
        self._zero = self._raw_integral(np.array([0.0]))[0]

    @classmethod
    def constant(cls, value: float) -> Profile:
        return cls([(0.0, value)])

    def value(self, t: np.ndarray | float) -> np.ndarray:
        return np.interp(t, self.t, self.v)

    def rate(self, t: np.ndarray | float) -> np.ndarray:
        """Derivative of `value` (e.g. acceleration), 0 outside the knots."""
        t = np.asarray(t, dtype=np.float64)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.slope) - 1)
        inside = (t >= self.t[0]) & (t < self.t[-1])
        return np.where(inside, self.slope[i], 0.0)

    def _raw_integral(self, t: np.ndarray) -> np.ndarray:
        t0, tn = self.t[0], self.t[-1]
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.slope) - 1)
        dt = t - self.t[i]
        mid = self.cum[i] + self.v[i] * dt + 0.5 * self.slope[i] * dt * dt
        before = self.v[0] * (t - t0)
        after = self.cum[-1] + self.v[-1] * (t - tn)
        return np.where(t < t0, before, np.where(t > tn, after, mid))

    def integral(self, t: np.ndarray | float) -> np.ndarray:
        """Integral of `value` from 0 to t."""
        return self._raw_integral(np.asarray(t, dtype=np.float64)) - self._zero


@dataclass(frozen=True)
class Road:
    """A circular-arc road (straight when curvature is 0) in the global frame."""

    x0: float
    y0: float
    heading0: float  # radians, counter-clockwise from global x
    curvature: float  # 1/m, positive = turning left

    def pose(self, s, d):
        """Global (x, y, tangent heading) of road coordinates (s, d); arrays broadcast."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        k = self.curvature
        phi = self.heading0 + k * s
        if k == 0.0:
            cx = self.x0 + s * math.cos(self.heading0)
            cy = self.y0 + s * math.sin(self.heading0)
        else:
            cx = self.x0 + (np.sin(phi) - math.sin(self.heading0)) / k
            cy = self.y0 - (np.cos(phi) - math.cos(self.heading0)) / k
        return cx - d * np.sin(phi), cy + d * np.cos(phi), phi


@dataclass(frozen=True)
class Actor:
    """A box that moves along the road: an annotated object, or clutter when `category` is None.
    At time t, s = s0 + vs.integral(t), d = d0 + vd.integral(t); yaw: the road tangent + `yaw_rel`."""

    category: str | None
    size: tuple[float, float, float]
    s0: float
    d0: float
    vs: Profile
    vd: Profile
    yaw_rel: float = 0.0
    attribute: str | None = None

    def state(self, road: Road, t):
        """Global (x, y, yaw) at time(s) t."""
        s = self.s0 + self.vs.integral(t)
        d = self.d0 + self.vd.integral(t)
        x, y, phi = road.pose(s, d)
        return x, y, phi + self.yaw_rel

    def velocity(self, road: Road, t: float) -> tuple[float, float]:
        """Global velocity (vx, vy) at time t: ds/dt (1 - curvature d) along the tangent, dd/dt across."""
        s = self.s0 + float(self.vs.integral(t))
        d = self.d0 + float(self.vd.integral(t))
        phi = road.heading0 + road.curvature * s
        along = float(self.vs.value(t)) * (1.0 - road.curvature * d)
        across = float(self.vd.value(t))
        return (
            along * math.cos(phi) - across * math.sin(phi),
            along * math.sin(phi) + across * math.cos(phi),
        )


@dataclass(frozen=True)
class SceneSpec:
    """One scene: a road, the ego's speed profile (on the ego lane, d = 0) and its actors."""

    description: str
    location: str
    road: Road
    ego_speed: Profile
    actors: tuple[Actor, ...]
    clutter: tuple[Actor, ...] = field(default_factory=tuple)

    def ego_state(self, t):
        """Global (x, y, yaw) of the ego pose at time(s) t."""
        s = self.ego_speed.integral(t)
        return self.road.pose(s, 0.0)

    def ego_yaw_rate(self, t) -> np.ndarray:
        return self.road.curvature * self.ego_speed.value(t)


# --- object sizes (nuScenes [w, l, h]) and categories -------------------------------------------
SIZES: dict[str, tuple[float, float, float]] = {
    "vehicle.car": (1.9, 4.6, 1.6),
    "vehicle.truck": (2.5, 7.5, 3.2),
    "vehicle.bus.rigid": (2.9, 11.0, 3.4),
    "vehicle.motorcycle": (0.8, 2.1, 1.5),
    "vehicle.bicycle": (0.6, 1.8, 1.7),
    "human.pedestrian.adult": (0.65, 0.7, 1.75),
    "human.pedestrian.child": (0.5, 0.5, 1.2),
    "human.pedestrian.construction_worker": (0.7, 0.7, 1.8),
    "movable_object.barrier": (2.4, 0.5, 1.0),
    "movable_object.trafficcone": (0.4, 0.4, 1.0),
    "static_object.bicycle_rack": (1.2, 5.0, 1.1),
    "animal": (0.35, 0.8, 0.6),
}


def _size(rng: np.random.Generator, category: str) -> tuple[float, float, float]:
    w, length, h = SIZES[category]
    j = rng.uniform(0.92, 1.08, size=3)
    return (round(w * j[0], 3), round(length * j[1], 3), round(h * j[2], 3))


def _attr(category: str, moving: bool, parked: bool = False) -> str:
    if category.startswith("vehicle.bicycle") or category.startswith("vehicle.motorcycle"):
        return "cycle.with_rider"
    if category.startswith("vehicle."):
        if parked:
            return "vehicle.parked"
        return "vehicle.moving" if moving else "vehicle.stopped"
    if category.startswith("human."):
        return "pedestrian.moving" if moving else "pedestrian.standing"
    return ""


_ONCOMING_MIX = ["vehicle.car", "vehicle.car", "vehicle.car", "vehicle.truck", "vehicle.bus.rigid"]


def lagged(profile: Profile, lag: float) -> Profile:
    """The profile delayed by `lag` seconds: a car following another with that reaction time."""
    return Profile([(t + lag, v) for t, v in zip(profile.t, profile.v, strict=True)])


class SceneBuilder:
    """Collects actors of one scene with small random jitter (one Generator per scene)."""

    def __init__(self, rng: np.random.Generator, ego: Profile):
        self.rng = rng
        self.ego = ego
        self.actors: list[Actor] = []
        self.gaps: tuple[tuple[float, float], ...] = ()  # s intervals without roadside structure
        self.extra: dict[str, float] = {}  # distances the ego profile fixes (e.g. where it stops)
        self.roadside = "urban"  # ROADSIDES: what unannotated structure lines the road

    def ego_s(self, t: float) -> float:
        return float(self.ego.integral(t))

    def lane(
        self,
        category: str,
        x: float,
        d: float,
        speed: Profile | float,
        *,
        t: float = 0.0,
        oncoming: bool = False,
        parked: bool = False,
        lateral: Profile | None = None,
    ) -> None:
        """A lane-following actor at ego-relative longitudinal offset x at time t; `lateral`: its
        speed across the road (d, left positive), for a lane change (none: it keeps lane d)."""
        prof = speed if isinstance(speed, Profile) else Profile.constant(speed)
        sign = -1.0 if oncoming else 1.0
        vs = Profile([(tt, sign * vv) for tt, vv in zip(prof.t, prof.v, strict=True)])
        s0 = self.ego_s(t) + x - float(vs.integral(t))
        moving = bool(np.any(np.abs(prof.v) > 0.2))
        vd = Profile.constant(0.0) if lateral is None else lateral
        self._add(category, s0, d, vs, vd, math.pi if oncoming else 0.0, _attr(category, moving, parked))

    def cross(
        self,
        category: str,
        x: float,
        d_start: float,
        lateral: Profile,
        *,
        t: float = 0.0,
        s_abs: float | None = None,
    ) -> None:
        """An actor crossing the road at ego-relative x (at time t), starting at d_start."""
        s0 = self.ego_s(t) + x if s_abs is None else s_abs
        direction = 1.0 if float(np.sum(lateral.v)) >= 0 else -1.0
        still = Profile.constant(0.0)
        self._add(category, s0, d_start, still, lateral, direction * math.pi / 2.0, _attr(category, True))

    def static(self, category: str, x: float, d: float, yaw_rel: float = 0.0, *, parked: bool = True) -> None:
        still = Profile.constant(0.0)
        self._add(category, self.ego_s(0.0) + x, d, still, still, yaw_rel, _attr(category, False, parked))

    def _add(self, category: str, s0: float, d0: float, vs: Profile, vd: Profile, yaw_rel: float, attr: str):
        """An annotated actor of a jittered size (the Generator's next three numbers)."""
        self.actors.append(Actor(category, _size(self.rng, category), s0, d0, vs, vd, yaw_rel, attr))

    def parked_row(
        self,
        x_from: float,
        x_to: float,
        d: float,
        gap: tuple[float, float] = (6.0, 14.0),
        keep_clear: tuple[tuple[float, float], ...] = (),
    ) -> None:
        """Parked cars from x_from to x_to, leaving the x intervals of `keep_clear` free (crossings)."""
        x = x_from + self.rng.uniform(0.0, 4.0)
        while x < x_to:
            truck = self.rng.uniform() < 0.1
            cat = "vehicle.truck" if truck else "vehicle.car"
            jitter_d, jitter_yaw = self.rng.uniform(-0.15, 0.15), self.rng.uniform(-0.04, 0.04)
            kerb = -0.25 if truck else 0.0  # wider trucks park closer to the kerb
            if not any(lo - 5.0 < x < hi + 5.0 for lo, hi in keep_clear):
                self.static(cat, x, d + kerb + jitter_d, jitter_yaw)
            x += self.rng.uniform(*gap)

    def oncoming_stream(self, speed: float, x_from: float, x_to: float, spacing: tuple[float, float]) -> None:
        x = x_from + self.rng.uniform(0.0, spacing[0])
        while x < x_to:
            cat = str(self.rng.choice(_ONCOMING_MIX))
            d = ONCOMING_LANE_D + self.rng.uniform(-0.3, 0.3)
            self.lane(cat, x, d, speed * self.rng.uniform(0.85, 1.15), oncoming=True)
            x += self.rng.uniform(*spacing)

    def sidewalk_walkers(self, n: int, x_range: tuple[float, float]) -> None:
        for _ in range(n):
            d = RIGHT_SIDEWALK_D if self.rng.uniform() < 0.6 else LEFT_SIDEWALK_D
            speed = self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.9, 1.6)
            x = self.rng.uniform(*x_range)
            d += self.rng.uniform(-0.3, 0.1) * (1.0 if d < 0 else -1.0)
            self.lane("human.pedestrian.adult", x, d, float(speed))


def urban_clutter(
    rng: np.random.Generator, s_from: float, s_to: float, gaps: tuple[tuple[float, float], ...]
) -> tuple[Actor, ...]:
    """Unannotated facades, poles and trees along both sides, the s intervals of `gaps` left open."""
    zero = Profile.constant(0.0)
    out: list[Actor] = []

    def free(lo: float, hi: float) -> bool:
        return not any(lo < g_hi and hi > g_lo for g_lo, g_hi in gaps)

    for side_d, sign in ((FACADE_RIGHT_D, -1.0), (FACADE_LEFT_D, 1.0)):
        s = s_from
        while s < s_to:
            length, depth, height = rng.uniform(10.0, 22.0), rng.uniform(0.0, 3.0), rng.uniform(6.0, 14.0)
            if free(s, s + length):
                out.append(
                    Actor(None, (1.0, length, height), s + length / 2, side_d + sign * depth, zero, zero)
                )
            s += length + rng.uniform(1.0, 6.0)
        s = s_from + rng.uniform(0.0, 8.0)
        while s < s_to:
            tree = rng.uniform() < 0.4
            size = (0.9, 0.9, 5.5) if tree else (0.25, 0.25, 4.5)
            edge = RIGHT_SIDEWALK_D - 2.0 if sign < 0 else LEFT_SIDEWALK_D + 1.5
            if free(s - 1.0, s + 1.0):
                out.append(Actor(None, size, s, edge, zero, zero))
            s += rng.uniform(9.0, 18.0)
    return tuple(out)


def open_clutter(rng: np.random.Generator, s_from: float, s_to: float) -> tuple[Actor, ...]:
    """Unannotated structure of an open road (verge poles, fence segments): no buildings, so far
    objects stay in view."""
    zero = Profile.constant(0.0)
    out: list[Actor] = []
    s = s_from + rng.uniform(0.0, 20.0)
    while s < s_to:
        out.append(Actor(None, (0.25, 0.25, 6.0), s, OPEN_POLE_D, zero, zero))
        s += rng.uniform(30.0, 45.0)
    s = s_from + rng.uniform(0.0, 60.0)
    while s < s_to:
        length = rng.uniform(6.0, 12.0)
        out.append(Actor(None, (0.15, length, 1.2), s + length / 2, OPEN_FENCE_D, zero, zero))
        s += length + rng.uniform(60.0, 110.0)
    return tuple(out)


def random_road(rng: np.random.Generator) -> Road:
    # gentle curves only: the SPEC corridor is straight, and a sharper curve would sweep the
    # parked cars beside the road into it
    curvature = float(rng.choice([0.0, 0.0, 1.0 / 1500.0, -1.0 / 1500.0, 1.0 / 2500.0, -1.0 / 2500.0]))
    return Road(
        float(rng.uniform(300.0, 1700.0)),
        float(rng.uniform(300.0, 1700.0)),
        float(rng.uniform(-math.pi, math.pi)),
        curvature,
    )
