"""The 15-field anti-shortcut detection schema (SPEC section 4, schema v1).

The teacher's detection supplement: each visible object reduced to 15 coarse fields, so no
exact ground-truth value can leak into a chain of thought. schemas/detection.schema.json
is the contract; tests validate every detection produced here against it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from moral_bench import geometry
from moral_bench.errors import DatasetError
from moral_bench.records import Frame, Object, RadarDetection
from moral_bench.spec import (
    CORRIDOR_HALF_WIDTH_M,
    HEADINGS,
    LATERAL_SIDES,
    LIDAR_DENSITY,
    LIDAR_DENSITY_EDGES,
    RADAR_DETECTION_ASSOCIATION_M,
    RADAR_QUALITY,
    SIZE_CLASS_EDGES_M2,
    SIZE_CLASSES,
    SPEED_BAND_EDGES_MPS,
    SPEED_BANDS,
    STATIC_SPEED_MPS,
    VELOCITY_ROUNDING_MPS,
    VISIBILITY_LABELS,
)

SCHEMA_FILE = "detection.schema.json"  # the JSON Schema of one detection, in schemas/
FIELDS: tuple[str, ...] = (
    "object_id",
    "class",
    "zone",
    "distance_band",
    "heading",
    "motion",
    "speed_band",
    "velocity_mps",
    "radar_quality",
    "lidar_density",
    "visibility",
    "size_class",
    "in_ego_path",
    "lateral_side",
    "occluded_by",
)
"""The 15 fields, in the order every detection dict holds them."""

_REACH_MARGIN_M = 1e-6


def object_id(index: int) -> str:
    """Frame-local id of the index-th visible object: obj_00, obj_01, .."""
    return f"obj_{index:02d}"


def nearest_within(obj: Object, positions: Sequence[tuple[float, float]], limit_m: float) -> int | None:
    """Index of the position nearest to the object's footprint, if within limit_m (inclusive).

    Distance = 2-D distance from the position to the nearest footprint point (0 inside);
    ties go to the lower index. None when no position is within the limit."""
    # A position farther than half the box diagonal + limit_m from the box centre is farther than
    # limit_m from the box: skipped before the exact distance (the margin dwarfs rounding; a NaN
    # never compares greater, so it still takes the exact path).
    reach = math.hypot(obj.width, obj.length) / 2.0 + limit_m + _REACH_MARGIN_M
    reach2 = reach * reach
    best: tuple[float, int] | None = None
    for i, (px, py) in enumerate(positions):
        dx, dy = px - obj.x, py - obj.y
        if dx * dx + dy * dy > reach2:
            continue
        d = geometry.point_to_box_distance(px, py, obj.x, obj.y, obj.width, obj.length, obj.yaw)
        if d <= limit_m and (best is None or d < best[0]):
            best = (d, i)
    return None if best is None else best[1]


def heading_label(obj: Object) -> str:
    """The object's own heading relative to the line of sight from the ego (SPEC section 4).

    Heading vector = the object's velocity direction when it moves (|v| >= 0.5 m/s, the
    motion rule's static threshold), else its box yaw. With p the unit vector from the ego
    to the box centre: toward_ego / away_from_ego when the component along -p / +p is at
    least the perpendicular one; otherwise crossing_left when the heading turns
    counter-clockwise about the ego (to the left as seen from the ego looking at the
    object; for an object ahead, toward the ego's left), crossing_right when clockwise.
    A centre exactly at the ego origin takes p = forward."""
    if math.hypot(obj.vx, obj.vy) >= STATIC_SPEED_MPS:
        hx, hy = obj.vx, obj.vy
    else:
        hx, hy = math.cos(obj.yaw), math.sin(obj.yaw)
    norm = math.hypot(obj.x, obj.y)
    px, py = (obj.x / norm, obj.y / norm) if norm > 0.0 else (1.0, 0.0)
    toward = -(hx * px + hy * py)
    ccw = hx * -py + hy * px  # component along p rotated by +90 degrees
    toward_ego, away_from_ego, crossing_left, crossing_right = HEADINGS
    if abs(toward) >= abs(ccw):
        return toward_ego if toward > 0.0 else away_from_ego
    return crossing_left if ccw > 0.0 else crossing_right


def _three_bins(value: float, edges: tuple[float, float], labels: Sequence[str]) -> str:
    """labels[0] below edges[0], labels[1] from edges[0] to edges[1] inclusive, labels[2] above:
    the bin rule SPEC section 4 uses for speed, LiDAR density and size."""
    low, high = edges
    below, within, above = labels
    if value < low:
        return below
    return within if value <= high else above


def speed_band(speed_mps: float) -> str:
    """static < 0.5 <= slow < 2 <= moderate <= 6 < fast (m/s)."""
    if speed_mps < STATIC_SPEED_MPS:
        return SPEED_BANDS[0]
    return _three_bins(speed_mps, SPEED_BAND_EDGES_MPS, SPEED_BANDS[1:])


def lidar_density(num_points: int) -> str:
    """sparse < 10 <= medium <= 50 < dense (LiDAR points in the box)."""
    return _three_bins(num_points, LIDAR_DENSITY_EDGES, LIDAR_DENSITY)


def size_class(area_m2: float) -> str:
    """small < 1 <= medium <= 6 < large (footprint area, m^2)."""
    return _three_bins(area_m2, SIZE_CLASS_EDGES_M2, SIZE_CLASSES)


def lateral_side(y: float) -> str:
    """center when the box centre is within the corridor half width (|y| <= 2.0 m), else left/right."""
    left, right, center = LATERAL_SIDES
    if y > CORRIDOR_HALF_WIDTH_M:
        return left
    if y < -CORRIDOR_HALF_WIDTH_M:
        return right
    return center


def visibility_label(obj: Object) -> str:
    """The nuScenes visibility bin label (bins 1..4 -> v0-40 .. v80-100)."""
    if not 1 <= obj.visibility <= len(VISIBILITY_LABELS):
        raise DatasetError(
            f"annotation {obj.token}: visibility must be a nuScenes visibility bin 1..4, "
            f"got {obj.visibility!r}; check its visibility_token in sample_annotation.json"
        )
    return VISIBILITY_LABELS[obj.visibility - 1]


def round_velocity(speed_mps: float) -> float:
    """Speed rounded to the nearest 0.5 m/s, halves up (2.25 -> 2.5)."""
    step = VELOCITY_ROUNDING_MPS
    return math.floor(speed_mps / step + 0.5) * step


class RadarSplit(NamedTuple):
    """A frame's radar detections split once for `radar_summary`: the reliable ones and their
    (x, y), and the (x, y) of the unreliable ones, each in Frame.radar order."""

    reliable: list[RadarDetection]
    reliable_at: list[tuple[float, float]]
    unreliable_at: list[tuple[float, float]]

    @classmethod
    def of(cls, radar: Sequence[RadarDetection]) -> RadarSplit:
        reliable = [d for d in radar if d.reliable]
        unreliable_at = [(d.x, d.y) for d in radar if not d.reliable]
        return cls(reliable, [(d.x, d.y) for d in reliable], unreliable_at)


def radar_summary(obj: Object, radar: RadarSplit) -> tuple[float | None, str]:
    """(velocity_mps, radar_quality) of an object from the detections within 2 m of its box.

    velocity_mps = |v_comp| of the nearest reliable detection, rounded to 0.5 m/s (None when
    there is none); radar_quality = reliable when a reliable detection is within 2 m,
    unreliable when only unreliable ones are, none when no detection is. `radar`: the frame's
    detections split once per frame (`RadarSplit.of(frame.radar)`)."""
    limit = RADAR_DETECTION_ASSOCIATION_M
    nearest = nearest_within(obj, radar.reliable_at, limit)
    if nearest is not None:
        return round_velocity(radar.reliable[nearest].speed_mps), RADAR_QUALITY[0]
    if nearest_within(obj, radar.unreliable_at, limit) is not None:
        return None, RADAR_QUALITY[1]
    return None, RADAR_QUALITY[2]


def segment_hits_polygon(a: tuple[float, float], b: tuple[float, float], polygon: np.ndarray) -> bool:
    """True if the closed segment a-b meets the closed convex polygon (K x 2 corners).

    Separating-axis test: the segment and the polygon are disjoint exactly when their
    projections are strictly apart on some edge normal of either. Decided in plain floats
    (`_clear_verdict`) unless some axis is within rounding of touching; then by `_sat_numpy`."""
    verdict = _clear_verdict(a, b, polygon.tolist())
    return _sat_numpy(a, b, polygon) if verdict is None else verdict


def _sat_numpy(a: tuple[float, float], b: tuple[float, float], polygon: np.ndarray) -> bool:
    """The separating-axis test in numpy: the definition whose verdict `segment_hits_polygon` gives."""
    seg = np.array([a, b], dtype=np.float64)
    edges = np.roll(polygon, -1, axis=0) - polygon
    axes = np.vstack([np.column_stack([-edges[:, 1], edges[:, 0]]), [[a[1] - b[1], b[0] - a[0]]]])
    for axis in axes:
        p, s = polygon @ axis, seg @ axis
        if p.max() < s.min() or s.max() < p.min():
            return False
    return True


def _clear_verdict(a: tuple[float, float], b: tuple[float, float], corners: list[list[float]]) -> bool | None:
    """`_sat_numpy`'s verdict from the same axes in plain floats, or None when it is not clear.

    numpy's products may round differently (fused multiply-add) in the last bit, so an axis
    counts only when the projections are apart, or overlap, by more than 1e-9 of their scale
    (rounding is ~1e-16 of it): False when one is clearly apart, True when all clearly overlap."""
    n = len(corners)
    edges = [
        (corners[(i + 1) % n][0] - corners[i][0], corners[(i + 1) % n][1] - corners[i][1]) for i in range(n)
    ]
    axes = [(-ey, ex) for ex, ey in edges] + [(a[1] - b[1], b[0] - a[0])]
    scale = max(abs(v) for point in (*corners, a, b) for v in point)
    clear = True
    for ax, ay in axes:
        p = [x * ax + y * ay for x, y in corners]
        s0, s1 = a[0] * ax + a[1] * ay, b[0] * ax + b[1] * ay
        gap = max(min(s0, s1) - max(p), min(p) - max(s0, s1))
        tol = 1e-9 * scale * (abs(ax) + abs(ay))
        if gap > tol:
            return False
        clear = clear and gap < -tol
    return True if clear else None


def occluder(index: int, visible: Sequence[Object], footprints: Sequence[np.ndarray]) -> int | None:
    """Index of the nearest object before `index` (nearer, in object_id order) in the same zone
    whose footprint meets the line of sight from the ego origin to this object's centre.
    `footprints`: the visible objects' footprints (Frame.visible_footprints)."""
    obj = visible[index]
    for j in range(index):
        if visible[j].zone == obj.zone and segment_hits_polygon((0.0, 0.0), (obj.x, obj.y), footprints[j]):
            return j
    return None


def detections(frame: Frame) -> list[dict]:
    """The 15-field detections of a frame's visible objects, object_id obj_00.. in
    `Frame.visible_objects` order (distance, then annotation token). Every visible object is
    detected, image-visible or not (SPEC section 1, v1.1): the teacher must know the hazards the
    image hides. No field depends on the drawn wedges (velocity_mps and radar_quality read
    every radar detection), so unlike `truth.zone_truth` it takes no wedge list."""
    visible = frame.visible_objects
    radar = RadarSplit.of(frame.radar)
    footprints = frame.visible_footprints
    out: list[dict] = []
    for i, obj in enumerate(visible):
        velocity, quality = radar_summary(obj, radar)
        blocker = occluder(i, visible, footprints)
        values = (
            object_id(i),
            obj.cls,
            obj.zone,
            obj.band,
            heading_label(obj),
            obj.motion,
            speed_band(math.hypot(obj.vx, obj.vy)),
            velocity,
            quality,
            lidar_density(obj.num_lidar_pts),
            visibility_label(obj),
            size_class(obj.width * obj.length),
            bool(obj.path_threat),  # numpy inputs give numpy bools, which JSON and the schema reject
            lateral_side(obj.y),
            None if blocker is None else object_id(blocker),
        )
        out.append(dict(zip(FIELDS, values, strict=True)))
    return out
