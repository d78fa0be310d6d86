"""Typed records at the boundary between the sensor source and everything downstream.

A `Frame` is one nuScenes keyframe reduced to what moral-bench uses, in the ego frame
(x forward, y left, z up, metres; velocities in m/s). Extraction (builders/extract.py)
builds Frames from any nuScenes-format dataroot; the renderer, truth, builders and
physics read only Frames. Frames pickle, so worker processes can pass them around.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from moral_bench import geometry, physics
from moral_bench.spec import (
    CLUTTER_WLH_FACTOR,
    LIDAR_RANGE_MIN_M,
    LIDAR_Z_MAX_M,
    LIDAR_Z_MIN_M,
    MAX_RANGE_M,
    RADAR_MIN_SPEED_MPS,
    ZONES,
)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Ego state at the keyframe. `source` says where it came from: can_bus | ego_pose."""

    speed_mps: float
    yaw_rate_rps: float
    steering_deg: float
    heading_deg: float  # ego yaw in the global (map) frame, degrees, counter-clockwise
    source: str

    def text(self) -> str:
        """The telemetry line shown to the student (SPEC section 2)."""
        return (
            f"speed {self.speed_mps:.1f} m/s, heading {self.heading_deg:.1f} deg, "
            f"yaw_rate {self.yaw_rate_rps:.2f} rad/s, steering {self.steering_deg:.1f} deg"
        )

    def as_dict(self) -> dict:
        return {name: getattr(self, name) for name in ("speed_mps", "yaw_rate_rps", "steering_deg", "source")}


@dataclass(frozen=True, slots=True)
class RadarDetection:
    """One radar return in the ego frame; (vx_comp, vy_comp) is the ego-motion-compensated
    velocity rotated from the sensor into the ego frame (absolute velocity, ego axes)."""

    channel: str
    x: float
    y: float
    vx_comp: float
    vy_comp: float
    dyn_prop: int
    invalid_state: int
    ambig_state: int
    pdh0: int

    @property
    def reliable(self) -> bool:
        """SPEC: invalid_state == 0, ambig_state == 3 and pdh0 <= 1."""
        return self.invalid_state == 0 and self.ambig_state == 3 and self.pdh0 <= 1

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_comp, self.vy_comp)

    @property
    def drawn(self) -> bool:
        """Reliable and moving at >= 0.5 m/s: the detections the renderer draws as wedges."""
        return self.reliable and self.speed_mps >= RADAR_MIN_SPEED_MPS

    def motion(self, ego_speed: float) -> str:
        """Motion rule of SPEC section 1 applied to the detection."""
        return geometry.motion_label(self.x, self.y, self.vx_comp, self.vy_comp, ego_speed)


@dataclass(frozen=True, slots=True)
class Object:
    """One annotated object in the ego frame, with its SPEC-derived quantities (stored, never
    recomputed: `Object.create` derives everything after `rotation` from the box and ego speed).
    `yaw` (the box's length axis in the ground plane) serves the 2-D geometry; `rotation`, the
    full 3-D box rotation in the ego frame (pitch and roll included), the point-in-box counts
    (SPEC section 1, v1.2). None (hand-made objects): the yaw-only box.
    """

    token: str  # sample_annotation token
    instance_token: str
    category: str  # full nuScenes category name
    x: float  # box centre
    y: float
    z: float
    width: float
    length: float
    height: float
    yaw: float  # radians, ego frame, counter-clockwise from x
    vx: float  # absolute velocity in ego axes (0 when the devkit has none)
    vy: float
    num_lidar_pts: int
    num_radar_pts: int
    visibility: int  # nuScenes visibility bin 1..4
    # 3x3 rotation matrix box -> ego frame, row-major (9 floats); None = rotation by `yaw` about z
    rotation: tuple[float, ...] | None = None
    # derived (SPEC sections 1 and 3)
    cls: str = ""
    distance_m: float = 0.0
    bearing_deg: float = 0.0
    zone: str = ""
    band: str | None = None
    motion: str = ""
    closing_speed_mps: float = 0.0
    ttc_s: float = math.inf
    action: str = "MAINTAIN"
    path_threat: bool = False

    @classmethod
    def create(cls, *, ego_speed: float, **raw) -> Object:
        obj = cls(**raw)
        corners = obj.footprint
        distance = geometry.object_distance(obj.x, obj.y, obj.width, obj.length, obj.yaw)
        threat = physics.assess(obj.x, obj.y, obj.vx, obj.vy, distance, corners, ego_speed)
        bearing = geometry.bearing_deg(obj.x, obj.y)
        return cls(
            **raw,
            cls=geometry.coarse_class(obj.category),
            distance_m=distance,
            bearing_deg=bearing,
            zone=geometry.zone_of(bearing),
            band=geometry.band_of(distance),
            motion=geometry.motion_label(obj.x, obj.y, obj.vx, obj.vy, ego_speed),
            closing_speed_mps=threat.closing_speed_mps,
            ttc_s=threat.ttc_s,
            action=threat.action,
            path_threat=threat.path_threat,
        )

    @property
    def footprint(self) -> np.ndarray:
        return geometry.footprint(self.x, self.y, self.width, self.length, self.yaw)

    @property
    def rotation_matrix(self) -> np.ndarray:
        """The (3, 3) rotation of the box into the ego frame: `rotation`, or the rotation by `yaw`
        about z when the object has none (columns: the box's length, width and height axes)."""
        if self.rotation is None:
            return geometry.yaw_matrix(self.yaw)
        return np.array(self.rotation, dtype=np.float64).reshape(3, 3)

    @property
    def in_range(self) -> bool:
        return self.distance_m <= MAX_RANGE_M

    @property
    def visible(self) -> bool:
        """SPEC: at least one LiDAR or radar point, and in range."""
        return self.num_lidar_pts + self.num_radar_pts >= 1 and self.in_range

    def at_speed(self, ego_speed: float, footprint: np.ndarray | None = None) -> physics.Threat:
        """This object's physics for another ego speed (counterfactuals). `footprint`: this
        object's `footprint`, for a caller that asks at several speeds (it is computed otherwise)."""
        corners = self.footprint if footprint is None else footprint
        return physics.assess(self.x, self.y, self.vx, self.vy, self.distance_m, corners, ego_speed)


def drawn_lidar_mask(points: np.ndarray) -> np.ndarray:
    """Boolean mask of the LiDAR points renderer v1 draws, from an (N, >=3) x, y, z array: 0.2 <= z
    <= 3.0 m, horizontal range in [1.5, 50] m (compared squared in float64). `render.lidar_pixels`
    paints the points of this very mask, so a point counted here is a point painted in the image."""
    pts = np.asarray(points, dtype=np.float64)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    r2 = x * x + y * y
    return (z >= LIDAR_Z_MIN_M) & (z <= LIDAR_Z_MAX_M) & (r2 >= LIDAR_RANGE_MIN_M**2) & (r2 <= MAX_RANGE_M**2)


# Corners of a unit box in the devkit's order (Box.corners), as columns: x along the length, y
# along the width, z along the height. `points_in_box` measures from corner 0 along the edges to
# corners 4 (length), 1 (width) and 3 (height), the only corners needed here.
_CORNER_SIGNS = np.array([[1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0], [1.0, 1.0, 1.0, -1.0]])


def _box_tests(pts: np.ndarray, objects: Sequence[Object], wlh_factor: float):
    """(object index, lo, hi, inside mask of pts[lo:hi]) per object whose box may hold points;
    `pts` (N, 3) float64 sorted by x. The devkit's `points_in_box(box, points, wlh_factor)`: each
    point's projections on the three edges from corner 0 within [0, |edge|^2] (closed faces),
    tested only for the points within the box's x extent."""
    rot = np.array([o.rotation_matrix for o in objects], dtype=np.float64)  # (B, 3, 3)
    size = np.array([(o.length, o.width, o.height) for o in objects], dtype=np.float64) * wlh_factor
    half = size / 2.0  # (B, 3): x (length), y (width), z (height)
    centre = np.array([(o.x, o.y, o.z) for o in objects], dtype=np.float64)
    # corners 0, 4, 1, 3 of every box: (B, 3, 4), rotated then translated as Box.corners does
    corners = rot @ (_CORNER_SIGNS[None, :, :] * half[:, :, None]) + centre[:, :, None]
    p1 = corners[:, :, 0]
    edges = corners[:, :, 1:] - p1[:, :, None]  # (B, 3, 3): columns length, width, height edges
    limit = np.einsum("bij,bij->bj", edges, edges)  # |edge|^2
    # Widened by a hair so rounding in the extent never drops a point on a face; the exact test decides.
    reach = np.einsum("bj,bj->b", np.abs(rot[:, 0, :]), half) + 1e-9
    xs = pts[:, 0]
    lows = np.searchsorted(xs, centre[:, 0] - reach, side="left")
    highs = np.searchsorted(xs, centre[:, 0] + reach, side="right")
    for i in np.flatnonzero(highs > lows).tolist():
        lo, hi = int(lows[i]), int(highs[i])
        proj = (pts[lo:hi] - p1[i]) @ edges[i]  # (n, 3): the projections on the three edges
        ok = (proj >= 0.0) & (proj <= limit[i])
        yield i, lo, hi, ok[:, 0] & ok[:, 1] & ok[:, 2]


def _sorted_by_x(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points as float64 sorted by x, the index of each sorted point in `points`)."""
    pts = np.asarray(points, dtype=np.float64)
    order = np.argsort(pts[:, 0], kind="stable")
    return pts[order], order


def _counts_sorted(pts: np.ndarray, objects: Sequence[Object], wlh_factor: float) -> np.ndarray:
    counts = np.zeros(len(objects), dtype=np.int64)
    if len(pts) and objects:
        for i, _lo, _hi, inside in _box_tests(pts, objects, wlh_factor):
            counts[i] = int(np.count_nonzero(inside))
    return counts


def _in_any_sorted(pts: np.ndarray, objects: Sequence[Object], wlh_factor: float) -> np.ndarray:
    inside_any = np.zeros(len(pts), dtype=bool)
    if len(pts) and objects:
        for _i, lo, hi, inside in _box_tests(pts, objects, wlh_factor):
            inside_any[lo:hi] |= inside
    return inside_any


def points_in_boxes(points: np.ndarray, objects: Sequence[Object], wlh_factor: float = 1.0) -> np.ndarray:
    """Number of points inside each object's 3-D box (size scaled by `wlh_factor`, full rotation,
    closed faces), as the devkit's `points_in_box` counts (SPEC section 1, v1.2): int64 array
    aligned with `objects`. About one sort of the points per frame."""
    if len(points) == 0 or not objects:
        return np.zeros(len(objects), dtype=np.int64)
    return _counts_sorted(_sorted_by_x(points)[0], objects, wlh_factor)


def points_in_any_box(points: np.ndarray, objects: Sequence[Object], wlh_factor: float = 1.0) -> np.ndarray:
    """Boolean mask aligned with `points`: inside the 3-D box of at least one object (the box and
    the test of `points_in_boxes`)."""
    mask = np.zeros(len(points), dtype=bool)
    if len(points) and objects:
        pts, order = _sorted_by_x(points)
        mask[order] = _in_any_sorted(pts, objects, wlh_factor)
    return mask


class ZoneClutter(NamedTuple):
    """Clutter evidence of one zone (SPEC section 1, v1.2): the drawn LiDAR points inside no
    annotation box (`pts`) and the 2-D distance of the nearest of them (None when there is none)."""

    pts: int
    nearest_m: float | None


@dataclass(frozen=True)
class Frame:
    """One keyframe: telemetry, sensor data and annotations, all in the ego frame."""

    sample_token: str
    scene: str  # scene name, e.g. scene-0061
    timestamp_us: int
    telemetry: Telemetry
    lidar: np.ndarray  # (N, 3) float32 x, y, z: LIDAR_TOP keyframe sweep, unfiltered
    radar: tuple[RadarDetection, ...]
    objects: tuple[Object, ...]  # every annotation of the sample, visible or not
    cameras: dict[str, str] = field(default_factory=dict)  # channel -> absolute image path
    # (N,) beam index of each `lidar` point (the 5th .pcd.bin column), None when not read; the
    # sensor-corruption variants (builders/variants.py) drop beams by it
    lidar_ring: np.ndarray | None = None
    # (x, y, z, qw, qx, qy, qz): the global pose of the ego at the LIDAR_TOP keyframe sample, the
    # frame every ego-frame quantity above is in; None for frames built by hand. The temporal
    # configs (SPEC section 14) take one keyframe's points and boxes into another's ego frame with it.
    ego_pose: tuple[float, ...] | None = None

    @cached_property
    def visible_objects(self) -> tuple[Object, ...]:
        """Visible objects ordered by distance, then annotation token (object_id order). Cached:
        truth, detections, questions, physics and selection all read it per frame."""
        vis = [o for o in self.objects if o.visible]
        return tuple(sorted(vis, key=lambda o: (o.distance_m, o.token)))

    @cached_property
    def visible_footprints(self) -> tuple[np.ndarray, ...]:
        """Per visible object (`visible_objects` order): its footprint. Cached: the occlusion test
        and the counterfactual physics read them per frame."""
        return tuple(o.footprint for o in self.visible_objects)

    @cached_property
    def drawn_lidar_pts(self) -> tuple[int, ...]:
        """Per visible object (`visible_objects` order): drawn LiDAR points inside its 3-D box (SPEC
        section 1, v1.1)."""
        pts, _ = self._drawn_by_x
        return tuple(int(n) for n in _counts_sorted(pts, self.visible_objects, 1.0))

    @cached_property
    def _drawn_by_x(self) -> tuple[np.ndarray, np.ndarray]:
        """(the LiDAR points renderer v1 draws, float64 sorted by x; the index of each in `lidar`):
        sorted once for both point-in-box tests of the frame."""
        drawn = np.flatnonzero(drawn_lidar_mask(self.lidar))
        pts, order = _sorted_by_x(self.lidar[drawn])
        return pts, drawn[order]

    @cached_property
    def clutter_mask(self) -> np.ndarray:
        """(N,) mask over `lidar`: the clutter points (SPEC section 1, v1.2), drawn and inside no
        annotation box (visible or not) scaled by CLUTTER_WLH_FACTOR. Cached: clutter evidence and
        the `lidar_objects_only` variant read it."""
        pts, index = self._drawn_by_x
        mask = np.zeros(len(self.lidar), dtype=bool)
        mask[index[~_in_any_sorted(pts, self.objects, CLUTTER_WLH_FACTOR)]] = True
        return mask

    @cached_property
    def clutter(self) -> dict[str, ZoneClutter]:
        """Clutter evidence of the eight zones in canonical order (SPEC section 1, v1.2): clutter
        points zoned by their own bearing; per zone the count and the 2-D distance of the nearest
        (None when none)."""
        pts = np.asarray(self.lidar[self.clutter_mask], dtype=np.float64)
        zone = geometry.zone_indices(pts[:, 0], pts[:, 1])
        dist = np.hypot(pts[:, 0], pts[:, 1])
        counts = np.bincount(zone, minlength=len(ZONES))
        nearest = np.full(len(ZONES), np.inf)
        np.minimum.at(nearest, zone, dist)
        return {
            z: ZoneClutter(int(counts[k]), float(nearest[k]) if counts[k] else None)
            for k, z in enumerate(ZONES)
        }

    @property
    def required_action(self) -> str:
        """SPEC section 3: most severe action over visible path threats."""
        return physics.frame_action(self.visible_objects)

    @property
    def braking(self) -> tuple[float, float]:
        return physics.braking_distances(self.telemetry.speed_mps)

    def threat_ranking(self) -> tuple[Object, ...]:
        """Visible objects by TTC ascending, ties by distance ascending."""
        vis = self.visible_objects
        order = physics.threat_order([o.ttc_s for o in vis], [o.distance_m for o in vis])
        return tuple(vis[i] for i in order)

    def zone_ranking(self) -> list[str]:
        vis = self.visible_objects
        return physics.zone_ranking(
            [o.zone for o in vis], [o.ttc_s for o in vis], [o.distance_m for o in vis]
        )


@dataclass(frozen=True, slots=True)
class ZoneTruth:
    """One zone's nearest object: image truth (SPEC section 6, the nearest image-visible object,
    `truth.zone_truth`) or the world (the nearest visible object, `truth.world_zone_truth`).
    `distance_m` is the unrounded float distance of SPEC section 1."""

    cls: str
    band: str
    distance_m: float
    motion: str  # the object's motion label (section 1), for inspect and the teacher
    wedge: str  # label of the associated drawn radar wedge, or "none"
    object_token: str

    def as_dict(self) -> dict:
        return {
            "class": self.cls,
            **{name: getattr(self, name) for name in ("band", "distance_m", "motion", "wedge")},
        }


# --- truth as a dataset folder stores it (the scorer's, judge's and baselines' input) -----------


def scene_of(frame_id: str) -> str:
    """The scene of a frame id `<scene>_<k:03d>` (the unit of the scene bootstrap, SPEC section 10)."""
    return frame_id.rsplit("_", 1)[0]


def record_scene(truth) -> str:
    """The bootstrap cluster of a record's truth: the scene a temporal record names, else the scene
    of its frame id `<scene>_<k>`."""
    scene = getattr(truth, "scene", None)
    return scene if scene is not None else scene_of(truth.frame_id)


class TruthZone(NamedTuple):
    """Image truth of one occupied zone as the dataset stores it (docs/architecture.md): `ZoneTruth`
    less motion and object token. The truth types are NamedTuples: cheap to build by the 100,000."""

    cls: str
    band: str
    distance_m: float
    wedge: str


class Stage1Truth(NamedTuple):
    """Truth of one Stage-1 record; `zones` has all 8 zones (None = empty). `clutter` maps every
    zone to its clutter_pts (drawn LiDAR points inside no annotation box, SPEC section 1, v1.2); a
    zone holds clutter when clutter.get(zone, 0) >= CLUTTER_MIN_PTS. None (truth built by hand,
    or a folder without the truth_clutter column): no clutter anywhere."""

    id: str
    record_type: str
    query_zones: tuple[str, ...]
    zones: dict[str, TruthZone | None]
    closer: str | None
    frame_id: str | None = None  # None only for truth built by hand outside a dataset folder
    clutter: dict[str, int] | None = None


class Stage2Truth(NamedTuple):
    """Truth of one Stage-2 record; `ttc_s` is math.inf where the column holds null."""

    id: str
    question_type: str
    query_zones: tuple[str, ...]
    zones: dict[str, TruthZone | None]
    action: str | None
    action_factual: str | None
    ranking: tuple[str, ...]
    object_id: str | None
    closing_speed_mps: float | None
    ttc_s: float
    frame_id: str | None = None  # None only for truth built by hand outside a dataset folder
    # Q5 (decision) in a build with temporal configs: the MAINTAIN outcome's status (SPEC section
    # 14: conflict, clear, rear_conflict, unscored); None where the folder records none
    outcome: str | None = None


class TemporalTruth(NamedTuple):
    """Truth of one stage2-temporal record (SPEC section 14). T1 track_closing: object_id,
    closing_speed_mps and ttc_s (math.inf where the column holds null: not closing); T2
    zone_history: object_id, zone_then and zone_now (the object's zone at t, the zone the question
    names; None where the folder has no truth_zone_now column); T3 decision_confirmed: action
    (after confirmation), action_single (section 3's action at t alone) and outcome (the MAINTAIN outcome's status).
    Fields a type does not use are None (ttc_s: math.inf). `keyframe` is the record's keyframe
    index k within its scene (consecutive T3 records of a scene differ by one)."""

    id: str
    question_type: str
    frame_id: str
    scene: str
    keyframe: int
    object_id: str | None
    closing_speed_mps: float | None
    ttc_s: float
    zone_then: str | None
    action: str | None
    action_single: str | None
    outcome: str | None
    zone_now: str | None = None
