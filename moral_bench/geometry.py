"""Ego-frame geometry of SPEC section 1: zones, bands, footprints, classes, motion.

Pure functions. Ego frame = nuScenes ego frame (x forward, y left, metres, origin at
the rear axle); bearings in degrees, left positive.
"""

from __future__ import annotations

import math

import numpy as np

from moral_bench.spec import (
    BAND_EDGES_M,
    BANDS,
    MAX_RANGE_M,
    STATIC_SPEED_MPS,
    ZONE_OFFSET_DEG,
    ZONE_WIDTH_DEG,
    ZONES,
)


def bearing_deg(x: float, y: float) -> float:
    """Bearing of an ego-frame point: atan2(y, x) in degrees, in (-180, 180]."""
    return math.degrees(math.atan2(y, x))


def zone_of(bearing: float) -> str:
    """Zone of a bearing in degrees; F covers [-22.5, 22.5), B covers [157.5, 180] and [-180, -157.5)."""
    index = math.floor((bearing + ZONE_OFFSET_DEG) / ZONE_WIDTH_DEG) % len(ZONES)
    return ZONES[index]


def zone_indices(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Index into ZONES of the zone of each ego-frame point (x, y), by its bearing: `zone_of`
    vectorised (int64 array)."""
    bearing = np.degrees(np.arctan2(np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64)))
    return (np.floor((bearing + ZONE_OFFSET_DEG) / ZONE_WIDTH_DEG).astype(np.int64)) % len(ZONES)


def band_of(distance_m: float) -> str | None:
    """Distance band label (half-open, 50 m itself in 40-50m); None when out of range."""
    if distance_m < 0 or distance_m > MAX_RANGE_M:
        return None
    for label, upper in zip(BANDS, BAND_EDGES_M[1:], strict=True):
        if distance_m < upper:
            return label
    return BANDS[-1]


def footprint(cx: float, cy: float, width: float, length: float, yaw: float) -> np.ndarray:
    """Corners (4 x 2, counter-clockwise) of a box footprint; `length` lies along `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about z (counter-clockwise seen from above)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def point_to_box_distance(
    px: float, py: float, cx: float, cy: float, width: float, length: float, yaw: float
) -> float:
    """2-D distance from a point to the nearest point of a box footprint (0 inside)."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = px - cx, py - cy
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    ex = max(abs(lx) - length / 2.0, 0.0)
    ey = max(abs(ly) - width / 2.0, 0.0)
    return math.hypot(ex, ey)


def object_distance(cx: float, cy: float, width: float, length: float, yaw: float) -> float:
    """SPEC distance of an object: ego origin to the nearest footprint point (0 if inside)."""
    return point_to_box_distance(0.0, 0.0, cx, cy, width, length, yaw)


def coarse_class(category: str) -> str:
    """Map a nuScenes category name to the five coarse classes of SPEC section 1."""
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "cyclist"
    if category.startswith("vehicle."):
        return "vehicle"
    if category.startswith("human.pedestrian"):
        return "pedestrian"
    if category.startswith("movable_object.") or category == "static_object.bicycle_rack":
        return "barrier"
    return "other"


def radial_tangential(x: float, y: float, vx_rel: float, vy_rel: float) -> tuple[float, float]:
    """Radial (along the unit vector to (x, y)) and tangential magnitude of a relative velocity."""
    norm = math.hypot(x, y)
    if norm == 0.0:
        return 0.0, math.hypot(vx_rel, vy_rel)
    px, py = x / norm, y / norm
    r = px * vx_rel + py * vy_rel
    t = math.hypot(vx_rel - r * px, vy_rel - r * py)
    return r, t


def motion_label(x: float, y: float, vx: float, vy: float, ego_speed: float) -> str:
    """Motion of a thing at (x, y) with absolute ego-frame velocity (vx, vy) (SPEC section 1).

    static when |v| < 0.5 m/s; otherwise with v_rel = v - (ego_speed, 0): crossing if the
    tangential part exceeds |radial|, else approaching if radial < 0, else receding.
    """
    if math.hypot(vx, vy) < STATIC_SPEED_MPS:
        return "static"
    r, t = radial_tangential(x, y, vx - ego_speed, vy)
    if t > abs(r):
        return "crossing"
    return "approaching" if r < 0 else "receding"


def closing_speed(x: float, y: float, vx: float, vy: float, ego_speed: float) -> float:
    """Closing speed -r of SPEC section 1 (positive when the gap shrinks), static objects included."""
    r, _ = radial_tangential(x, y, vx - ego_speed, vy)
    return -r
