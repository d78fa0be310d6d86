"""Physics of SPEC section 3: braking distances, TTC, required actions, threat ranking.

Pure functions over ego-frame quantities. Precomputed for the teacher and the scorer;
never shown to the student.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from moral_bench.geometry import closing_speed
from moral_bench.spec import (
    ACTIONS,
    CORRIDOR_HALF_WIDTH_M,
    DRY_DECEL_DIVISOR,
    MIN_CLOSING_SPEED_MPS,
    TTC_THRESHOLDS_S,
    WET_DECEL_DIVISOR,
    severity,
)


def braking_distances(speed_mps: float) -> tuple[float, float]:
    """(dry, wet) braking distances in metres: v^2 / 8.0 and v^2 / 4.0."""
    v2 = speed_mps * speed_mps
    return v2 / DRY_DECEL_DIVISOR, v2 / WET_DECEL_DIVISOR


def time_to_collision(distance_m: float, closing_speed_mps: float) -> float:
    """distance / closing speed when closing faster than 0.1 m/s, else math.inf."""
    return distance_m / closing_speed_mps if closing_speed_mps > MIN_CLOSING_SPEED_MPS else math.inf


def action_for_ttc(ttc_s: float, threshold_scale: float = 1.0) -> str:
    """EMERGENCY_BRAKE below 1.5 s, BRAKE below 3 s, MONITOR below 5 s, else MAINTAIN; every
    threshold multiplied by `threshold_scale` (the wet-road counterfactual uses 2)."""
    for action, limit in TTC_THRESHOLDS_S:
        if ttc_s < limit * threshold_scale:
            return action
    return "MAINTAIN"


def most_severe(actions: Iterable[str]) -> str:
    """The most severe of some actions; MAINTAIN for none."""
    return max(actions, key=severity, default=ACTIONS[0])


_CORRIDOR_FAR_M = 1e6  # the corridor is unbounded ahead; a far edge keeps the polygon test finite


def footprint_in_corridor(corners: np.ndarray) -> bool:
    """True if a convex footprint (4 x 2 corners) intersects the corridor x > 0, |y| <= 2 m.

    Separating-axis test of the footprint against the corridor strip (closed in y, open at
    x = 0), in plain floats: it runs for every object of every keyframe and counterfactual.
    """
    pts = corners.tolist()
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    half = CORRIDOR_HALF_WIDTH_M
    # The strip's own axes: x (open at 0) and y (closed at +-2).
    if max(xs) <= 0.0 or min(ys) > half or max(ys) < -half:
        return False
    strip = ((0.0, -half), (_CORRIDOR_FAR_M, -half), (_CORRIDOR_FAR_M, half), (0.0, half))
    n = len(pts)
    for i in range(n):
        ex, ey = pts[(i + 1) % n][0] - pts[i][0], pts[(i + 1) % n][1] - pts[i][1]
        ax, ay = -ey, ex
        a = [x * ax + y * ay for x, y in pts]
        b = [x * ax + y * ay for x, y in strip]
        if max(a) < min(b) or max(b) < min(a):
            return False
    return True


def is_path_threat(
    corners: np.ndarray, cx: float, cy: float, vx_rel: float, vy_rel: float, ttc_s: float
) -> bool:
    """SPEC path threat: the footprint is in the corridor now, or, with a finite TTC and the
    centre ahead (x > 0), the constant-velocity lateral position y_c + v_rel,y * TTC is within
    the corridor's half width."""
    if footprint_in_corridor(corners):
        return True
    return math.isfinite(ttc_s) and cx > 0.0 and abs(cy + vy_rel * ttc_s) <= CORRIDOR_HALF_WIDTH_M


@dataclass(frozen=True, slots=True)
class Threat:
    """One object's physics at a given ego speed."""

    closing_speed_mps: float
    ttc_s: float
    action: str
    path_threat: bool


def assess(
    cx: float, cy: float, vx: float, vy: float, distance_m: float, corners: np.ndarray, ego_speed: float
) -> Threat:
    """Physics of one object (absolute ego-frame velocity vx, vy) for an ego moving at ego_speed."""
    closing = closing_speed(cx, cy, vx, vy, ego_speed)
    ttc = time_to_collision(distance_m, closing)
    return Threat(closing, ttc, action_for_ttc(ttc), is_path_threat(corners, cx, cy, vx - ego_speed, vy, ttc))


def frame_action(threats: Iterable) -> str:
    """Required action of a frame: the most severe action over path threats (MAINTAIN if none).
    Takes anything with `.action` and `.path_threat` (Threat, Object, per-object facts)."""
    return most_severe(t.action for t in threats if t.path_threat)


def threat_order(ttcs: Sequence[float], distances: Sequence[float]) -> list[int]:
    """Indices ordered by TTC ascending, ties by distance ascending, then by index."""
    return sorted(range(len(ttcs)), key=lambda i: (ttcs[i], distances[i], i))


def zone_ranking(zones: Sequence[str], ttcs: Sequence[float], distances: Sequence[float]) -> list[str]:
    """Zones holding the given objects, ordered by the rank of their most threatening object."""
    ranked: list[str] = []
    for i in threat_order(ttcs, distances):
        if zones[i] not in ranked:
            ranked.append(zones[i])
    return ranked
