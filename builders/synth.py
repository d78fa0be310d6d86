"""`moral-bench synth`: procedural scenes written in the exact nuScenes on-disk format.

`synthesize(out, ...)` writes `out/v1.0-synth/` (all 13 tables with their full fields plus
`splits.json`), `out/samples/` (LIDAR_TOP `.pcd.bin`, five RADAR_* `.pcd`, six camera
JPEGs), `out/sweeps/` (only with sweeps=True), `out/can_bus/` (pose, vehicle_monitor,
steeranglefeedback) and `out/maps/`. The official devkit loads it without patching.

The world (builders/synth_world.py) is simulated by the sensors (builders/synth_sensors.py);
annotation point counts come from the generated points, ego_pose agrees with the CAN pose.
Determinism: one numpy Generator per (seed, scene, purpose); tokens are hashes of
(seed, kind, key); same arguments -> same bytes. The coverage table is computed from what
extraction reads back (builders/coverage.py), not from the generator's intentions.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from moral_bench import geometry
from moral_bench.builders import synth_sensors as sensors
from moral_bench.builders import synth_world as world
from moral_bench.builders.coverage import Coverage, coverage
from moral_bench.builders.extract import NUSCENES_TABLES, ZOE_STEERING_RATIO, ZOE_WHEELBASE_M, open_source
from moral_bench.errors import BadInput
from moral_bench.spec import SYNTH_VAL_FRACTION

VERSION = "v1.0-synth"
DEFAULT_SCENES = 10
DEFAULT_SAMPLES_PER_SCENE = 20
MAX_SCENES = 9000
ANNOTATION_RADIUS_M = 70.0  # actors whose centre is this close to the ego get annotated
SENSOR_RADIUS_M = 100.0
TIMESTAMP_ORIGIN_US = 1_600_000_000_000_000
SCENE_SPACING_US = 100_000_000
# Scene numbers the CAN bus expansion blacklists (no CAN data) or lacks vehicle_monitor for.
CAN_BLACKLIST: frozenset[int] = frozenset([*range(161, 169), *range(170, 177), *range(309, 315), 419])

CATEGORIES: tuple[tuple[str, str], ...] = (
    ("human.pedestrian.adult", "Adult subcategory."),
    ("human.pedestrian.child", "Child subcategory."),
    ("human.pedestrian.wheelchair", "Wheelchairs."),
    ("human.pedestrian.stroller", "Strollers."),
    ("human.pedestrian.personal_mobility", "A small electric or self-propelled vehicle."),
    ("human.pedestrian.police_officer", "Police officer."),
    ("human.pedestrian.construction_worker", "Construction worker."),
    ("animal", "All animals, e.g. cats, rats, dogs, deer, birds."),
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("vehicle.motorcycle", "Gasoline or electric powered 2-wheeled vehicle."),
    ("vehicle.bicycle", "Human or electric powered 2-wheeled vehicle."),
    ("vehicle.bus.bendy", "Bendy bus subcategory."),
    ("vehicle.bus.rigid", "Rigid bus subcategory."),
    ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    ("vehicle.construction", "Vehicles primarily designed for construction."),
    ("vehicle.emergency.ambulance", "All types of ambulances."),
    ("vehicle.emergency.police", "All types of police vehicles."),
    ("vehicle.trailer", "Any vehicle trailer."),
    ("movable_object.barrier", "Temporary road barrier placed in the scene."),
    ("movable_object.trafficcone", "All types of traffic cones."),
    ("movable_object.pushable_pullable", "Objects that a pedestrian may push or pull."),
    ("movable_object.debris", "Movable object that is left on the driveable surface."),
    ("static_object.bicycle_rack", "Area or device intended to park or secure the bicycles."),
)
ATTRIBUTES: tuple[tuple[str, str], ...] = (
    ("vehicle.moving", "Vehicle is moving."),
    (
        "vehicle.stopped",
        "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    ),
    (
        "vehicle.parked",
        "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    ),
    ("cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
)
VISIBILITY: tuple[tuple[str, str, str], ...] = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)
TABLES = NUSCENES_TABLES


@dataclass(frozen=True)
class SynthReport:
    """What `synthesize` wrote, with the coverage counts extraction reads back from it."""

    dataroot: Path
    version: str
    scenes: int
    samples: int
    seed: int
    sweeps: bool
    seconds: float
    coverage: Coverage

    def table(self) -> str:
        head = (
            f"synth {self.dataroot} ({self.version}): {self.scenes} scenes, {self.samples} keyframes, "
            f"seed {self.seed}, sweeps {'on' if self.sweeps else 'off'}, {self.seconds:.1f} s"
        )
        return head + "\n" + self.coverage.table()


def _token(seed: int, *key) -> str:
    return hashlib.md5(":".join(str(k) for k in (seed, *key)).encode()).hexdigest()


def scene_numbers(count: int) -> list[int]:
    """The first `count` scene numbers from 1, skipping the CAN-blacklisted ones."""
    out, n = [], 0
    while len(out) < count:
        n += 1
        if n not in CAN_BLACKLIST:
            out.append(n)
    return out


def val_scene_indices(count: int) -> list[int]:
    """About SYNTH_VAL_FRACTION of the scenes, at least one, spread evenly (SPEC section 5).

    The scenes fall into n_val equal chunks and each chunk gives its third scene (or its last,
    when shorter): scenario 2 of the cycle is the pedestrian stepping into the lane, so even a
    3- or 5-scene set has emergency braking in its test split.
    """
    n_val = max(1, round(SYNTH_VAL_FRACTION * count))
    bounds = [int(j * count / n_val) for j in range(n_val + 1)]
    return [min(bounds[j] + 2, bounds[j + 1] - 1) for j in range(n_val)]


def _yaw_quat(yaw: float) -> list[float]:
    return [round(math.cos(yaw / 2.0), 10), 0.0, 0.0, round(math.sin(yaw / 2.0), 10)]


def _r6(v) -> float:
    return round(float(v), 6)


@dataclass(frozen=True)
class _View:
    """The world at one instant, in the ego frame."""

    ego_xy: np.ndarray
    ego_yaw: float
    speed: float
    yaw_rate: float
    actor_idx: np.ndarray  # indices into scene.actors of the actors near enough for the sensors
    actors: np.ndarray  # (A, 7) boxes
    actor_vel: np.ndarray  # (A, 2) absolute velocities, ego axes
    clutter: np.ndarray  # (C, 7)


def _to_ego(glob: np.ndarray, ex: float, ey: float, eyaw: float) -> np.ndarray:
    """Global boxes [x, y, z, w, l, h, yaw] -> ego-frame boxes."""
    c, s = math.cos(eyaw), math.sin(eyaw)
    dx, dy = glob[:, 0] - ex, glob[:, 1] - ey
    out = glob.copy()
    out[:, 0], out[:, 1] = c * dx + s * dy, -s * dx + c * dy
    out[:, 6] = (glob[:, 6] - eyaw + np.pi) % (2.0 * np.pi) - np.pi
    return out


def _global_boxes(scene: world.SceneSpec, items: tuple[world.Actor, ...], t: float) -> np.ndarray:
    rows = []
    for a in items:
        x, y, yaw = a.state(scene.road, t)
        rows.append((float(x), float(y), a.size[2] / 2.0, *a.size, float(yaw)))
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def _view(scene: world.SceneSpec, t: float, clutter_global: np.ndarray) -> _View:
    ex, ey, eyaw = (float(v) for v in scene.ego_state(t))
    boxes = _to_ego(_global_boxes(scene, scene.actors, t), ex, ey, eyaw)
    near = np.flatnonzero(np.hypot(boxes[:, 0], boxes[:, 1]) <= SENSOR_RADIUS_M)
    c, s = math.cos(eyaw), math.sin(eyaw)
    vel = np.array([scene.actors[i].velocity(scene.road, t) for i in near]).reshape(-1, 2)
    vel_ego = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]])
    cboxes = _to_ego(clutter_global, ex, ey, eyaw)
    cboxes = cboxes[np.hypot(cboxes[:, 0], cboxes[:, 1]) <= SENSOR_RADIUS_M + 15.0]
    return _View(
        np.array([ex, ey]),
        eyaw,
        float(scene.ego_speed_at(t)),
        float(scene.ego_yaw_rate(t)),
        near,
        boxes[near],
        vel_ego,
        cboxes,
    )


def _lane_lines(scene: world.SceneSpec, t: float, view: _View) -> list[np.ndarray]:
    s_ego = float(scene.ego_speed.integral(t))
    s = np.arange(s_ego - 40.0, s_ego + 90.0, 3.0)
    c, sn = math.cos(view.ego_yaw), math.sin(view.ego_yaw)
    lines = []
    for d in world.LANE_LINES_D:
        gx, gy, _ = scene.road.pose(s, d)
        dx, dy = gx - view.ego_xy[0], gy - view.ego_xy[1]
        lines.append(np.column_stack([c * dx + sn * dy, -sn * dx + c * dy]))
    return lines


@dataclass(frozen=True)
class _SceneRun:
    """One scene being written: what its channels and its annotations share (the arrays, per
    keyframe x actor, are filled by the LiDAR and radar channels)."""

    index: int
    logfile: str
    t0: int  # the scene's first timestamp, microseconds
    scene: world.SceneSpec
    view_at: Callable[[float], _View]
    classes: list[str]
    key_times: list[float]
    sample_tokens: list[str]
    rng: np.random.Generator
    lidar_counts: np.ndarray
    radar_counts: np.ndarray
    visibility: np.ndarray


class _Writer:
    """Accumulates the tables and writes the sensor files of a synthetic dataroot."""

    def __init__(self, root: Path, seed: int, sweeps: bool):
        self.root = root
        self.seed = seed
        self.sweeps = sweeps
        self.tables: dict[str, list[dict]] = {name: [] for name in TABLES}
        self.tok = lambda *key: _token(seed, *key)
        for name, desc in CATEGORIES:
            self.tables["category"].append(
                {"token": self.tok("category", name), "name": name, "description": desc}
            )
        for name, desc in ATTRIBUTES:
            self.tables["attribute"].append(
                {"token": self.tok("attribute", name), "name": name, "description": desc}
            )
        for token, level, desc in VISIBILITY:
            self.tables["visibility"].append({"description": desc, "token": token, "level": level})
        for cal in sensors.CALIBRATIONS:
            self.tables["sensor"].append(
                {"token": self.tok("sensor", cal.channel), "channel": cal.channel, "modality": cal.modality}
            )
        self.category_token = {name: self.tok("category", name) for name, _ in CATEGORIES}
        self.attribute_token = {name: self.tok("attribute", name) for name, _ in ATTRIBUTES}
        for sub in ("samples", "sweeps"):
            for cal in sensors.CALIBRATIONS:
                if sub == "samples" or sweeps:
                    (root / sub / cal.channel).mkdir(parents=True, exist_ok=True)
        for sub in ("can_bus", "maps", VERSION):
            (root / sub).mkdir(parents=True, exist_ok=True)
        self.maps: dict[str, list[str]] = {}

    # --- one scene -----------------------------------------------------------------------------
    def scene(self, index: int, number: int, scene: world.SceneSpec, samples: int) -> None:
        name = f"scene-{number:04d}"
        tok = self.tok
        rng = np.random.default_rng([self.seed, index, 1])
        log_token = tok("log", index)
        logfile = f"synth-{self.seed:04d}-{name}"
        self.tables["log"].append(
            {
                "token": log_token,
                "logfile": logfile,
                "vehicle": "synth-zoe",
                "date_captured": "2026-01-01",
                "location": scene.location,
            }
        )
        self.maps.setdefault(scene.location, []).append(log_token)
        cs_token = {}
        for cal in sensors.CALIBRATIONS:
            cs_token[cal.channel] = tok("calibrated_sensor", index, cal.channel)
            self.tables["calibrated_sensor"].append(
                {
                    "token": cs_token[cal.channel],
                    "sensor_token": tok("sensor", cal.channel),
                    "translation": list(cal.translation),
                    "rotation": list(cal.rotation),
                    "camera_intrinsic": [list(r) for r in cal.intrinsic] if cal.intrinsic else [],
                }
            )
        t0 = TIMESTAMP_ORIGIN_US + index * SCENE_SPACING_US
        key_times = [k * world.KEYFRAME_INTERVAL_S for k in range(samples)]
        sample_tokens = [tok("sample", index, k) for k in range(samples)]
        scene_token = tok("scene", index)
        for k, st in enumerate(sample_tokens):
            self.tables["sample"].append(
                {
                    "token": st,
                    "timestamp": t0 + int(round(key_times[k] * 1e6)),
                    "prev": sample_tokens[k - 1] if k else "",
                    "next": sample_tokens[k + 1] if k + 1 < samples else "",
                    "scene_token": scene_token,
                }
            )
        self.tables["scene"].append(
            {
                "token": scene_token,
                "log_token": log_token,
                "nbr_samples": samples,
                "first_sample_token": sample_tokens[0],
                "last_sample_token": sample_tokens[-1],
                "name": name,
                "description": scene.description,
            }
        )
        s_end = float(scene.ego_speed.integral(key_times[-1]))
        clutter = _global_boxes(
            scene,
            tuple(
                a for a in scene.clutter if -SENSOR_RADIUS_M - 30.0 < a.s0 < s_end + SENSOR_RADIUS_M + 30.0
            ),
            0.0,
        )
        classes = [geometry.coarse_class(a.category) for a in scene.actors]

        views: dict[float, _View] = {}  # every channel of a keyframe sees the same instant

        def view_at(t: float) -> _View:
            if t not in views:
                views[t] = _view(scene, t, clutter)
            return views[t]

        run = _SceneRun(
            index=index,
            logfile=logfile,
            t0=t0,
            scene=scene,
            view_at=view_at,
            classes=classes,
            key_times=key_times,
            sample_tokens=sample_tokens,
            rng=rng,
            lidar_counts=np.zeros((samples, len(scene.actors)), dtype=np.int64),
            radar_counts=np.zeros((samples, len(scene.actors)), dtype=np.int64),
            visibility=np.zeros((samples, len(scene.actors))),
        )
        for channel_cal in sensors.CALIBRATIONS:
            self._channel(run, channel_cal, cs_token[channel_cal.channel])
        self._annotations(run)
        self._can_bus(name, t0, scene, key_times[-1], rng)

    def _times(self, modality: str, key_times: list[float]) -> Iterator[tuple[float, int, bool]]:
        """(time, index of the sample it belongs to, is_key_frame) in time order; sweeps point to
        the next sample."""
        rate = sensors.CHANNEL_RATES_HZ[modality]
        for k, t in enumerate(key_times):
            if self.sweeps and k > 0:
                # the sweeps that fit strictly between two keyframes at the sensor's rate
                count = math.ceil((t - key_times[k - 1]) * rate - 1e-9) - 1
                for j in range(1, count + 1):
                    yield key_times[k - 1] + j / rate, k, False
            yield t, k, True

    def _channel(self, run: _SceneRun, cal, cs_token: str) -> None:
        """Write one channel's sample_data (keyframes and sweeps) of a scene; the LiDAR and radar
        channels fill `run`'s keyframe hit counts and visibility, which the radar channel and the
        annotations read (CALIBRATIONS lists LiDAR first)."""
        tok = self.tok
        index, logfile, t0, scene, view_at, rng = (
            run.index,
            run.logfile,
            run.t0,
            run.scene,
            run.view_at,
            run.rng,
        )
        classes, key_times, sample_tokens = run.classes, run.key_times, run.sample_tokens
        lidar_counts, radar_counts, visibility = run.lidar_counts, run.radar_counts, run.visibility
        ext = {"lidar": "pcd.bin", "radar": "pcd", "camera": "jpg"}[cal.modality]
        records = []
        for j, (t, k, key) in enumerate(self._times(cal.modality, key_times)):
            ts = t0 + int(round(t * 1e6))
            sub = "samples" if key else "sweeps"
            filename = f"{sub}/{cal.channel}/{logfile}__{cal.channel}__{ts}.{ext}"
            view = view_at(t)
            if cal.modality == "lidar":
                boxes = np.vstack([view.actors, view.clutter])
                sweep = sensors.lidar_sweep(boxes, rng)
                sensors.write_lidar(self.root / filename, sweep.points, sweep.intensity, sweep.ring)
                if key:
                    n_act = len(view.actors)
                    hits = np.bincount(sweep.hit[(sweep.hit >= 0) & (sweep.hit < n_act)], minlength=n_act)
                    lidar_counts[k, view.actor_idx] = hits
                    with np.errstate(divide="ignore", invalid="ignore"):
                        frac = np.where(sweep.raw_hits[:n_act] > 0, hits / sweep.raw_hits[:n_act], 0.0)
                    visibility[k, view.actor_idx] = frac
            elif cal.modality == "radar":
                vis = visibility[k, view.actor_idx] if key else np.ones(len(view.actor_idx))
                scan = sensors.radar_scan(
                    cal,
                    view.actors,
                    view.actor_vel,
                    [classes[i] for i in view.actor_idx],
                    vis,
                    view.clutter,
                    view.speed,
                    view.yaw_rate,
                    rng,
                )
                sensors.write_radar(self.root / filename, scan.records)
                if key:
                    own = scan.actor[scan.actor >= 0]
                    np.add.at(radar_counts[k], view.actor_idx[own], 1)
            else:
                boxes = np.vstack([view.actors, view.clutter])
                kinds = [classes[i] for i in view.actor_idx] + ["clutter"] * len(view.clutter)
                jpeg = sensors.camera_jpeg(cal, boxes, kinds, _lane_lines(scene, t, view))
                (self.root / filename).write_bytes(jpeg)
            sd_token = tok("sample_data", index, cal.channel, j)
            pose_token = tok("ego_pose", index, cal.channel, j)
            self.tables["ego_pose"].append(
                {
                    "token": pose_token,
                    "timestamp": ts,
                    "rotation": _yaw_quat(view.ego_yaw),
                    "translation": [_r6(view.ego_xy[0]), _r6(view.ego_xy[1]), 0.0],
                }
            )
            records.append(
                {
                    "token": sd_token,
                    "sample_token": sample_tokens[k],
                    "ego_pose_token": pose_token,
                    "calibrated_sensor_token": cs_token,
                    "timestamp": ts,
                    "fileformat": ext.split(".")[0],
                    "is_key_frame": key,
                    "height": sensors.CAMERA_HEIGHT if cal.modality == "camera" else 0,
                    "width": sensors.CAMERA_WIDTH if cal.modality == "camera" else 0,
                    "filename": filename,
                    "prev": "",
                    "next": "",
                }
            )
        for a, b in zip(records[:-1], records[1:], strict=True):
            a["next"], b["prev"] = b["token"], a["token"]
        self.tables["sample_data"].extend(records)

    def _annotations(self, run: _SceneRun) -> None:
        tok = self.tok
        index, scene, key_times, sample_tokens = run.index, run.scene, run.key_times, run.sample_tokens
        lidar_counts, radar_counts, visibility = run.lidar_counts, run.radar_counts, run.visibility
        for a_i, actor in enumerate(scene.actors):
            rows = []
            for k, t in enumerate(key_times):
                ex, ey, eyaw = (float(v) for v in scene.ego_state(t))
                gx, gy, gyaw = (float(v) for v in actor.state(scene.road, t))
                rows.append((k, math.hypot(gx - ex, gy - ey) <= ANNOTATION_RADIUS_M, gx, gy, gyaw, t))
            inside = [r[0] for r in rows if r[1]]
            if not inside:
                continue
            span = rows[inside[0] : inside[-1] + 1]
            inst = tok("instance", index, a_i)
            tokens = [tok("sample_annotation", index, a_i, r[0]) for r in span]
            for n, (k, _, gx, gy, gyaw, t) in enumerate(span):
                vis_bin = (
                    1
                    + int(visibility[k, a_i] >= 0.4)
                    + int(visibility[k, a_i] >= 0.6)
                    + int(visibility[k, a_i] >= 0.8)
                )
                self.tables["sample_annotation"].append(
                    {
                        "token": tokens[n],
                        "sample_token": sample_tokens[k],
                        "instance_token": inst,
                        "visibility_token": str(vis_bin),
                        "attribute_tokens": self._attributes(actor, scene, t),
                        "translation": [_r6(gx), _r6(gy), _r6(actor.size[2] / 2.0)],
                        "size": list(actor.size),
                        "rotation": _yaw_quat(gyaw),
                        "prev": tokens[n - 1] if n else "",
                        "next": tokens[n + 1] if n + 1 < len(tokens) else "",
                        "num_lidar_pts": int(lidar_counts[k, a_i]),
                        "num_radar_pts": int(radar_counts[k, a_i]),
                    }
                )
            self.tables["instance"].append(
                {
                    "token": inst,
                    "category_token": self.category_token[actor.category],
                    "nbr_annotations": len(tokens),
                    "first_annotation_token": tokens[0],
                    "last_annotation_token": tokens[-1],
                }
            )

    def _attributes(self, actor: world.Actor, scene: world.SceneSpec, t: float) -> list[str]:
        if not actor.attribute:
            return []
        name = actor.attribute
        moving = math.hypot(*actor.velocity(scene.road, t)) > 0.3
        if name in ("vehicle.moving", "vehicle.stopped"):
            name = "vehicle.moving" if moving else "vehicle.stopped"
        elif name in ("pedestrian.moving", "pedestrian.standing"):
            name = "pedestrian.moving" if moving else "pedestrian.standing"
        return [self.attribute_token[name]]

    def _can_bus(self, name: str, t0: int, scene: world.SceneSpec, duration: float, rng) -> None:
        """pose (50 Hz), steeranglefeedback (100 Hz), vehicle_monitor (2 Hz) from the ego's trajectory."""
        steer_rad = ZOE_STEERING_RATIO * math.atan(ZOE_WHEELBASE_M * scene.road.curvature)

        def times(rate: float) -> np.ndarray:
            return np.arange(int(math.floor(-0.5 * rate)), int(math.ceil((duration + 0.5) * rate)) + 1) / rate

        pose = []
        t_pose = times(50.0)
        xs, ys, yaws = scene.ego_state(t_pose)
        speeds, accels = scene.ego_speed_at(t_pose), scene.ego_speed.rate(t_pose)
        for i, t in enumerate(t_pose):
            v = float(speeds[i])
            pose.append(
                {
                    "accel": [_r6(accels[i]), _r6(scene.road.curvature * v * v), 9.81],
                    "orientation": _yaw_quat(float(yaws[i])),
                    "pos": [_r6(xs[i]), _r6(ys[i]), 0.0],
                    "rotation_rate": [0.0, 0.0, _r6(scene.road.curvature * v)],
                    "utime": t0 + int(round(t * 1e6)),
                    "vel": [_r6(v), 0.0, 0.0],
                }
            )
        steer = [
            {"utime": t0 + int(round(t * 1e6)), "value": _r6(steer_rad + rng.normal(0.0, 0.002))}
            for t in times(100.0)
        ]
        monitor = []
        for t in times(2.0):
            v = float(scene.ego_speed_at(t))
            accel = float(scene.ego_speed.rate(t))
            monitor.append(
                {
                    "available_distance": 140,
                    "battery_level": 80,
                    "brake": int(min(126, max(0.0, -accel) * 15)),
                    "brake_switch": 2 if accel < -0.3 else 1,
                    "gear_position": 7 if v > 0.1 else 0,
                    "left_signal": 0,
                    "right_signal": 0,
                    "rpm": int(round(v * 3.6 * 75)),
                    "steering": _r6(math.degrees(steer_rad)),
                    "steering_speed": 0,
                    "throttle": int(40 if accel > 0.1 else (15 if v > 0.1 and accel >= -0.1 else 0)),
                    "utime": t0 + int(round(t * 1e6)),
                    "vehicle_speed": _r6(v * 3.6),
                    "yaw_rate": _r6(math.degrees(scene.road.curvature * v)),
                }
            )
        for msg, data in (("pose", pose), ("steeranglefeedback", steer), ("vehicle_monitor", monitor)):
            (self.root / "can_bus" / f"{name}_{msg}.json").write_text(json.dumps(data))

    # --- finish --------------------------------------------------------------------------------
    def finish(self, scene_names: list[str]) -> None:
        blank = cv2.imencode(".png", np.zeros((64, 64), dtype=np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 3])[1]
        for location in sorted(self.maps):
            token = self.tok("map", location)
            filename = f"maps/{token}.png"
            (self.root / filename).write_bytes(blank.tobytes())
            self.tables["map"].append(
                {
                    "category": "semantic_prior",
                    "token": token,
                    "filename": filename,
                    "log_tokens": self.maps[location],
                }
            )
        table_root = self.root / VERSION
        for name in TABLES:
            (table_root / f"{name}.json").write_text(json.dumps(self.tables[name], indent=0))
        val = [scene_names[i] for i in val_scene_indices(len(scene_names))]
        splits = {"train": [s for s in scene_names if s not in val], "val": val}
        (table_root / "splits.json").write_text(json.dumps(splits, indent=1))


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BadInput(f"{out}: output folder exists and is not empty; remove it or name a new folder")


def write_dataroot(
    out: Path,
    specs: list[world.SceneSpec],
    samples_per_scene: int,
    seed: int = 0,
    sweeps: bool = False,
    progress: bool = True,
) -> list[str]:
    """Simulate the sensors over scripted scenes and write them as a nuScenes dataroot at `out`.

    Scene i gets the i-th non-blacklisted number (scene-0001, ...); returns the scene names.
    """
    out = Path(out)
    _check_out(out)
    writer = _Writer(out, seed, sweeps)
    numbers = scene_numbers(len(specs))
    for i in tqdm(range(len(specs)), desc="synth scenes", unit="scene", disable=not progress):
        writer.scene(i, numbers[i], specs[i], samples_per_scene)
    names = [f"scene-{n:04d}" for n in numbers]
    writer.finish(names)
    return names


def synthesize(
    out: Path,
    scenes: int = DEFAULT_SCENES,
    samples_per_scene: int = DEFAULT_SAMPLES_PER_SCENE,
    seed: int = 0,
    sweeps: bool = False,
    progress: bool = True,
) -> SynthReport:
    """Write a synthetic nuScenes dataroot at `out` (version folder `v1.0-synth`) and return the
    coverage that extraction reads back. Raises BadInput for bad arguments or a non-empty `out`."""
    out = Path(out)
    if not 1 <= scenes <= MAX_SCENES:
        raise BadInput(f"--scenes must be between 1 and {MAX_SCENES}, got {scenes}")
    if samples_per_scene < 2:
        raise BadInput(
            f"--samples-per-scene must be at least 2 (velocities need a neighbour), got {samples_per_scene}"
        )
    if seed < 0:
        raise BadInput(f"--seed must be a non-negative integer, got {seed}")
    _check_out(out)
    start = time.perf_counter()
    specs = [
        world.build_scene(i, np.random.default_rng([seed, i, 0]), samples_per_scene) for i in range(scenes)
    ]
    write_dataroot(out, specs, samples_per_scene, seed, sweeps, progress)
    cov = coverage(open_source(out, VERSION).frames())
    return SynthReport(
        out, VERSION, scenes, scenes * samples_per_scene, seed, sweeps, time.perf_counter() - start, cov
    )
