"""Hand-made Frames, zone truth and 15-field detections for the Stage-1/Stage-2 builder tests.

The builders take `zones` and `detections` as inputs computed elsewhere (moral_bench.truth);
these helpers build them by hand from a Frame with simple, explicit rules so the builder
tests do not depend on the renderer: a zone's truth is its nearest visible object, its wedge
is the object's motion label when it has radar points and moves, else `none`. Each object
with LiDAR points gets one LiDAR point at its box centre, so the image shows it wherever the
renderer keeps that point (centre range in [1.5, 50] m): `moral_bench.truth.zone_truth` of
such a frame then agrees with `zones_of` except for the wedge labels (no radar detections).
"""

from __future__ import annotations

import math

import numpy as np

from moral_bench.records import Frame, Object, Telemetry, ZoneTruth
from moral_bench.spec import ZONES

CATEGORIES = (
    "vehicle.car",
    "vehicle.truck",
    "vehicle.bicycle",
    "human.pedestrian.adult",
    "movable_object.barrier",
    "animal",
)


def token(*parts: object) -> str:
    """A 32-hex token like nuScenes', derived from the parts."""
    import hashlib

    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def obj(
    name: str,
    x: float,
    y: float,
    *,
    ego_speed: float,
    category: str = "vehicle.car",
    vx: float = 0.0,
    vy: float = 0.0,
    width: float = 1.8,
    length: float = 4.5,
    yaw: float = 0.0,
    lidar: int = 30,
    radar: int = 2,
    visibility: int = 4,
) -> Object:
    return Object.create(
        ego_speed=ego_speed,
        token=token("ann", name),
        instance_token=token("inst", name),
        category=category,
        x=x,
        y=y,
        z=0.8,
        width=width,
        length=length,
        height=1.6,
        yaw=yaw,
        vx=vx,
        vy=vy,
        num_lidar_pts=lidar,
        num_radar_pts=radar,
        visibility=visibility,
    )


def car(name: str, x: float, y: float, *, speed: float = 0.0, **fields) -> Object:
    """A parked car at (x, y), its token the name itself; any raw annotation field can be given
    (`category=`, `yaw=`, `num_lidar_pts=`, ...). The detection and truth tests' one object maker."""
    raw = {
        "token": name,
        "instance_token": f"inst-{name}",
        "category": "vehicle.car",
        "x": x,
        "y": y,
        "z": 0.8,
        "width": 1.8,
        "length": 4.5,
        "height": 1.6,
        "yaw": 0.0,
        "vx": 0.0,
        "vy": 0.0,
        "num_lidar_pts": 30,
        "num_radar_pts": 1,
        "visibility": 4,
    }
    raw.update(fields)
    return Object.create(ego_speed=speed, **raw)


def centre_points(objects: list[Object]) -> np.ndarray:
    """(N, 3) float32 LiDAR points: one at the box centre of every object with LiDAR points."""
    return np.array([[o.x, o.y, o.z] for o in objects if o.num_lidar_pts > 0], dtype=np.float32).reshape(
        -1, 3
    )


def frame(name: str, objects: list[Object], speed: float, scene: str = "scene-0001") -> Frame:
    return Frame(
        sample_token=token("sample", name),
        scene=scene,
        timestamp_us=1_000_000,
        telemetry=Telemetry(speed, 0.01, -1.5, 12.0, "can_bus"),
        lidar=centre_points(objects),
        radar=(),
        objects=tuple(objects),
    )


def zones_of(f: Frame) -> dict[str, ZoneTruth | None]:
    out: dict[str, ZoneTruth | None] = {z: None for z in ZONES}
    for o in f.visible_objects:
        if out[o.zone] is None:
            wedge = o.motion if o.num_radar_pts > 0 and o.motion != "static" else "none"
            out[o.zone] = ZoneTruth(o.cls, o.band, o.distance_m, o.motion, wedge, o.token)
    return out


def detections_of(f: Frame) -> list[dict]:
    vis = f.visible_objects
    out = []
    for i, o in enumerate(vis):
        speed = math.hypot(o.vx, o.vy)
        band = "static" if speed < 0.5 else "slow" if speed < 2 else "moderate" if speed <= 6 else "fast"
        area = o.width * o.length
        occluder = next(
            (f"obj_{j:02d}" for j, p in enumerate(vis[:i]) if p.zone == o.zone and abs(p.y - o.y) < 1.0), None
        )
        out.append(
            {
                "object_id": f"obj_{i:02d}",
                "class": o.cls,
                "zone": o.zone,
                "distance_band": o.band,
                "heading": "toward_ego" if o.closing_speed_mps > 0 else "away_from_ego",
                "motion": o.motion,
                "speed_band": band,
                "velocity_mps": round(speed * 2) / 2 if o.num_radar_pts else None,
                "radar_quality": "reliable" if o.num_radar_pts else "none",
                "lidar_density": "sparse"
                if o.num_lidar_pts < 10
                else "medium"
                if o.num_lidar_pts <= 50
                else "dense",
                "visibility": ("v0-40", "v40-60", "v60-80", "v80-100")[o.visibility - 1],
                "size_class": "small" if area < 1 else "medium" if area <= 6 else "large",
                "in_ego_path": o.path_threat,
                "lateral_side": "center" if abs(o.y) <= 1.0 else "left" if o.y > 0 else "right",
                "occluded_by": occluder,
            }
        )
    return out


def basic_frame(name: str = "basic", speed: float = 10.0) -> Frame:
    """A static car ahead in the corridor (F), a pedestrian front-left crossing towards the path (FL),
    a static barrier on the right (R), a faster car catching up from behind (B); L, RL, RR, FR empty."""
    return frame(
        name,
        [
            obj("car-ahead", 16.0, 0.0, ego_speed=speed),  # nearest footprint point 16 - 2.25 = 13.75 m
            obj(
                "ped",
                6.0,
                6.0,
                ego_speed=speed,
                category="human.pedestrian.adult",
                width=0.6,
                length=0.6,
                vx=0.0,
                vy=-1.2,
            ),
            obj(
                "barrier",
                0.0,
                -8.0,
                ego_speed=speed,
                category="movable_object.barrier",
                width=0.5,
                length=2.0,
                lidar=5,
                radar=0,
            ),
            obj("car-behind", -20.0, 0.5, ego_speed=speed, vx=14.0),
        ],
        speed,
    )


def random_frame(rng: np.random.Generator, name: str) -> Frame:
    """A seeded random frame: 0-14 objects of all classes around the ego, some moving."""
    speed = float(rng.choice([0.0, rng.uniform(0.5, 20.0), rng.uniform(0.5, 20.0)]))
    objects = []
    for i in range(int(rng.integers(0, 15))):
        r = float(rng.uniform(1.0, 55.0))
        theta = float(rng.uniform(-math.pi, math.pi))
        if rng.random() < 0.3:  # bias towards the corridor ahead
            theta = float(rng.uniform(-0.15, 0.15))
        category = CATEGORIES[int(rng.integers(0, len(CATEGORIES)))]
        moving = rng.random() < 0.5
        objects.append(
            obj(
                f"{name}-{i}",
                r * math.cos(theta),
                r * math.sin(theta),
                ego_speed=speed,
                category=category,
                vx=float(rng.uniform(-12, 12)) if moving else 0.0,
                vy=float(rng.uniform(-3, 3)) if moving else 0.0,
                width=float(rng.uniform(0.4, 2.5)),
                length=float(rng.uniform(0.4, 6.0)),
                yaw=float(rng.uniform(-math.pi, math.pi)),
                lidar=int(rng.integers(0, 120)),
                radar=int(rng.integers(0, 4)),
                visibility=int(rng.integers(1, 5)),
            )
        )
    return frame(name, objects, speed, scene=f"scene-{int(rng.integers(0, 5)):04d}")
