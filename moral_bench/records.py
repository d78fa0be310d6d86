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
    LIDAR_RANGE_MIN_M,
    LIDAR_Z_MAX_M,
    LIDAR_Z_MIN_M,
    MAX_RANGE_M,
    RADAR_MIN_SPEED_MPS,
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
        return {
            "speed_mps": self.speed_mps,
            "yaw_rate_rps": self.yaw_rate_rps,
            "steering_deg": self.steering_deg,
            "source": self.source,
        }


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
    """One annotated object in the ego frame, with its SPEC-derived quantities.

    Build with `Object.create`, which derives everything after `visibility` from the raw
    box and the ego speed; the fields are stored so downstream code never recomputes them.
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
    """Boolean mask of the LiDAR points renderer v1 draws, from an (N, >=3) x, y, z array.

    Kept: 0.2 <= z <= 3.0 m and horizontal range in [1.5, 50] m, ranges compared squared in
    float64 exactly as `render.lidar_pixels` does (tests hold the two to the same count), so a
    point counted here is a point painted in the image.
    """
    pts = np.asarray(points, dtype=np.float64)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    r2 = x * x + y * y
    return (z >= LIDAR_Z_MIN_M) & (z <= LIDAR_Z_MAX_M) & (r2 >= LIDAR_RANGE_MIN_M**2) & (r2 <= MAX_RANGE_M**2)


def points_in_boxes(points: np.ndarray, objects: Sequence[Object]) -> np.ndarray:
    """Number of points inside each object's 3-D box: int64 array aligned with `objects`.

    The box is the object's (x, y, z centre, width, length, height, yaw) in the points' frame,
    closed on every face, as the devkit's `points_in_box(box, points)` (wlh_factor 1) counts
    for a yaw-only box. Points are sorted by x once; each box then tests only the points whose
    x lies within its footprint's axis-aligned extent, so the cost is about one sort per frame.
    """
    pts = np.asarray(points, dtype=np.float64)
    counts = np.zeros(len(objects), dtype=np.int64)
    if len(pts) == 0 or not objects:
        return counts
    order = np.argsort(pts[:, 0], kind="stable")
    pts = pts[order]
    xs = pts[:, 0]
    for i, obj in enumerate(objects):
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        hl, hw, hh = obj.length / 2.0, obj.width / 2.0, obj.height / 2.0
        # Widened by a hair so rounding in the extent never drops a point on a face; the exact
        # test below decides.
        reach = abs(c) * hl + abs(s) * hw + 1e-9
        lo = int(np.searchsorted(xs, obj.x - reach, side="left"))
        hi = int(np.searchsorted(xs, obj.x + reach, side="right"))
        if hi <= lo:
            continue
        cand = pts[lo:hi]
        dx, dy = cand[:, 0] - obj.x, cand[:, 1] - obj.y
        inside = (
            (np.abs(dx * c + dy * s) <= hl)
            & (np.abs(dy * c - dx * s) <= hw)
            & (np.abs(cand[:, 2] - obj.z) <= hh)
        )
        counts[i] = int(np.count_nonzero(inside))
    return counts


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

    @cached_property
    def visible_objects(self) -> tuple[Object, ...]:
        """Visible objects ordered by distance, then annotation token (object_id order).

        Cached: truth, detections, questions, physics and selection all read it per frame."""
        vis = [o for o in self.objects if o.visible]
        return tuple(sorted(vis, key=lambda o: (o.distance_m, o.token)))

    @cached_property
    def visible_footprints(self) -> tuple[np.ndarray, ...]:
        """Per visible object (`visible_objects` order): its footprint (Object.footprint). Cached:
        the occlusion test and the counterfactual physics read them per frame."""
        return tuple(o.footprint for o in self.visible_objects)

    @cached_property
    def drawn_lidar_pts(self) -> tuple[int, ...]:
        """Per visible object (`visible_objects` order): LiDAR points of the keyframe sweep inside
        its 3-D box that renderer v1 draws (SPEC section 1, v1.1). Cached: computed once per frame."""
        drawn = self.lidar[drawn_lidar_mask(self.lidar)]
        return tuple(int(n) for n in points_in_boxes(drawn, self.visible_objects))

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
            "band": self.band,
            "distance_m": self.distance_m,
            "motion": self.motion,
            "wedge": self.wedge,
        }


# --- truth as a dataset folder stores it (the scorer's, judge's and baselines' input) -----------


class TruthZone(NamedTuple):
    """Image truth of one occupied zone as the dataset stores it (the truth zone struct of
    docs/architecture.md): the `ZoneTruth` above less what the folder does not store (motion,
    object token). Built by moral_bench.dataset from the truth_zones column.

    The truth types are NamedTuples: immutable, typed and cheap to build by the 100,000."""

    cls: str
    band: str
    distance_m: float
    wedge: str


class Stage1Truth(NamedTuple):
    """Truth of one Stage-1 record; `zones` has all 8 zones (None = empty)."""

    id: str
    record_type: str
    query_zones: tuple[str, ...]
    zones: dict[str, TruthZone | None]
    closer: str | None
    frame_id: str | None = None  # None only for truth built by hand outside a dataset folder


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
