"""`moral-bench synth`: procedural scenes written in the exact nuScenes on-disk format.

`synthesize(out, ...)` writes `out/v1.0-synth/` (all 13 tables plus `splits.json`), the sensor
files under `out/samples/` (and `out/sweeps/`), `out/can_bus/` and `out/maps/`; the official devkit
loads it without patching.

The sensors (builders/synth_sensors.py) simulate the scripted world (builders/synth_world.py,
synth_scenarios.py); annotation point counts come from the generated points, ego_pose agrees with
the CAN pose. Determinism: one numpy Generator per (seed, scene, purpose), tokens hash (seed, kind,
key): same arguments -> same bytes. The coverage table is what extraction reads back.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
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
from moral_bench.builders import synth_ego as ego
from moral_bench.builders import synth_scenarios as scenarios
from moral_bench.builders import synth_sensors as sensors
from moral_bench.builders import synth_world as world
from moral_bench.builders.coverage import Coverage, TemporalCoverage, coverage, temporal_coverage
from moral_bench.builders.extract import NUSCENES_TABLES, open_source
from moral_bench.errors import BadInput
from moral_bench.spec import SYNTH_VAL_FRACTION

VERSION = "v1.0-synth"
DEFAULT_SCENES = 10
DEFAULT_SAMPLES_PER_SCENE = 20
MAX_SCENES = 9000
ANNOTATION_RADIUS_M = 70.0  # actors whose centre is this close to the ego get annotated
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
    temporal: TemporalCoverage | None = None  # what build --temporal would ask (SPEC section 14)

    def table(self) -> str:
        head = (
            f"synth {self.dataroot} ({self.version}): {self.scenes} scenes, {self.samples} keyframes, "
            f"seed {self.seed}, sweeps {'on' if self.sweeps else 'off'}, {self.seconds:.1f} s"
        )
        temporal = "" if self.temporal is None else "\n" + self.temporal.table()
        return head + "\n" + self.coverage.table() + temporal


def scene_numbers(count: int) -> list[int]:
    """The first `count` scene numbers from 1, skipping the CAN-blacklisted ones."""
    return list(itertools.islice((n for n in itertools.count(1) if n not in CAN_BLACKLIST), count))


def val_scene_indices(count: int) -> list[int]:
    """About SYNTH_VAL_FRACTION of the scenes, at least one, spread evenly (SPEC section 5): each
    of n_val equal chunks gives its third scene (or its last), scenario 2 being the pedestrian
    stepping into the lane, so even a 3- or 5-scene set has emergency braking in its test split."""
    n_val = max(1, round(SYNTH_VAL_FRACTION * count))
    bounds = [int(j * count / n_val) for j in range(n_val + 1)]
    return [min(bounds[j] + 2, bounds[j + 1] - 1) for j in range(n_val)]


@dataclass(frozen=True)
class _SceneRun:
    """One scene being written: what its channels and its annotations share."""

    index: int
    logfile: str
    t0: int  # the scene's first timestamp, microseconds
    scene: world.SceneSpec
    view_at: Callable[[float], ego.View]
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
        self.tables: dict[str, list[dict]] = {name: [] for name in NUSCENES_TABLES}
        for table, rows in (("category", CATEGORIES), ("attribute", ATTRIBUTES)):
            for name, desc in rows:
                self.tables[table].append({"token": self.tok(table, name), "name": name, "description": desc})
        for token, level, desc in VISIBILITY:
            self.tables["visibility"].append({"description": desc, "token": token, "level": level})
        for cal in sensors.CALIBRATIONS:
            self.tables["sensor"].append(
                {"token": self.tok("sensor", cal.channel), "channel": cal.channel, "modality": cal.modality}
            )
        for sub in ("samples", "sweeps") if sweeps else ("samples",):
            for cal in sensors.CALIBRATIONS:
                (root / sub / cal.channel).mkdir(parents=True, exist_ok=True)
        for sub in ("can_bus", "maps", VERSION):
            (root / sub).mkdir(parents=True, exist_ok=True)
        self.maps: dict[str, list[str]] = {}

    def tok(self, *key) -> str:
        """A table token: the MD5 of (seed, kind, key)."""
        return hashlib.md5(":".join(str(k) for k in (self.seed, *key)).encode()).hexdigest()

    # --- one scene -----------------------------------------------------------------------------
    def scene(self, index: int, number: int, scene: world.SceneSpec, samples: int) -> None:
        name = f"scene-{number:04d}"
        rng = np.random.default_rng([self.seed, index, 1])
        logfile = f"synth-{self.seed:04d}-{name}"
        log_token = self._log(index, logfile, scene)
        self._calibrations(index)
        t0 = TIMESTAMP_ORIGIN_US + index * SCENE_SPACING_US
        key_times = [k * world.KEYFRAME_INTERVAL_S for k in range(samples)]
        sample_tokens = self._samples(index, name, scene, log_token, t0, key_times)
        s_end = float(scene.ego_speed.integral(key_times[-1]))
        reach = ego.SENSOR_RADIUS_M + 30.0
        clutter = ego.global_boxes(
            scene, tuple(a for a in scene.clutter if -reach < a.s0 < s_end + reach), 0.0
        )
        run = _SceneRun(
            index=index,
            logfile=logfile,
            t0=t0,
            scene=scene,
            # every channel of a keyframe sees the same instant: one View per time
            view_at=functools.cache(functools.partial(ego.view, scene, clutter_global=clutter)),
            classes=[geometry.coarse_class(a.category) for a in scene.actors],
            key_times=key_times,
            sample_tokens=sample_tokens,
            rng=rng,
            lidar_counts=np.zeros((samples, len(scene.actors)), dtype=np.int64),
            radar_counts=np.zeros((samples, len(scene.actors)), dtype=np.int64),
            visibility=np.zeros((samples, len(scene.actors))),
        )
        for cal in sensors.CALIBRATIONS:
            self._channel(run, cal)
        self._annotations(run)
        ego.write_can_bus(self.root, name, t0, scene, key_times[-1], rng)

    def _log(self, index: int, logfile: str, scene: world.SceneSpec) -> str:
        """The scene's log record (and its map's log list); returns the log token."""
        log_token = self.tok("log", index)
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
        return log_token

    def _calibrations(self, index: int) -> None:
        """The scene's calibrated_sensor records."""
        for cal in sensors.CALIBRATIONS:
            self.tables["calibrated_sensor"].append(
                {
                    "token": self.tok("calibrated_sensor", index, cal.channel),
                    "sensor_token": self.tok("sensor", cal.channel),
                    "translation": list(cal.translation),
                    "rotation": list(cal.rotation),
                    "camera_intrinsic": [list(r) for r in cal.intrinsic] if cal.intrinsic else [],
                }
            )

    def _samples(
        self, index: int, name: str, scene: world.SceneSpec, log_token: str, t0: int, key_times: list[float]
    ) -> list[str]:
        """The scene's sample records and its scene record; returns the sample tokens."""
        samples = len(key_times)
        sample_tokens = [self.tok("sample", index, k) for k in range(samples)]
        scene_token = self.tok("scene", index)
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
        return sample_tokens

    def _times(self, modality: str, key_times: list[float]) -> Iterator[tuple[float, int, bool]]:
        """(time, index of its sample, is_key_frame) in time order; sweeps point to the next sample."""
        rate = sensors.CHANNEL_RATES_HZ[modality]
        for k, t in enumerate(key_times):
            if self.sweeps and k > 0:
                # the sweeps that fit strictly between two keyframes at the sensor's rate
                count = math.ceil((t - key_times[k - 1]) * rate - 1e-9) - 1
                for j in range(1, count + 1):
                    yield key_times[k - 1] + j / rate, k, False
            yield t, k, True

    def _channel(self, run: _SceneRun, cal) -> None:
        """Write one channel's sample_data (keyframes and sweeps) of a scene; the LiDAR and radar fill
        `run`'s hit counts and visibility, which the radar and the annotations read (LiDAR first)."""
        ext = {"lidar": "pcd.bin", "radar": "pcd", "camera": "jpg"}[cal.modality]
        records = []
        for j, (t, k, key) in enumerate(self._times(cal.modality, run.key_times)):
            ts = run.t0 + int(round(t * 1e6))
            sub = "samples" if key else "sweeps"
            filename = f"{sub}/{cal.channel}/{run.logfile}__{cal.channel}__{ts}.{ext}"
            view = run.view_at(t)
            self._sense(run, cal, self.root / filename, t, k if key else None)
            pose_token = self.tok("ego_pose", run.index, cal.channel, j)
            self.tables["ego_pose"].append(
                {
                    "token": pose_token,
                    "timestamp": ts,
                    "rotation": ego.yaw_quat(view.ego_yaw),
                    "translation": [ego.r6(view.ego_xy[0]), ego.r6(view.ego_xy[1]), 0.0],
                }
            )
            records.append(
                {
                    "token": self.tok("sample_data", run.index, cal.channel, j),
                    "sample_token": run.sample_tokens[k],
                    "ego_pose_token": pose_token,
                    "calibrated_sensor_token": self.tok("calibrated_sensor", run.index, cal.channel),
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

    def _sense(self, run: _SceneRun, cal, path: Path, t: float, key: int | None) -> None:
        """Simulate channel `cal` at time t and write its file; at a keyframe (`key` its index) the
        LiDAR and radar record their per-actor hits in `run`."""
        view, classes = run.view_at(t), run.classes
        if cal.modality == "lidar":
            sweep = sensors.lidar_sweep(np.vstack([view.actors, view.clutter]), run.rng)
            sensors.write_lidar(path, sweep.points, sweep.intensity, sweep.ring)
            if key is not None:
                n_act = len(view.actors)
                hits = np.bincount(sweep.hit[(sweep.hit >= 0) & (sweep.hit < n_act)], minlength=n_act)
                run.lidar_counts[key, view.actor_idx] = hits
                with np.errstate(divide="ignore", invalid="ignore"):
                    frac = np.where(sweep.raw_hits[:n_act] > 0, hits / sweep.raw_hits[:n_act], 0.0)
                run.visibility[key, view.actor_idx] = frac
        elif cal.modality == "radar":
            vis = run.visibility[key, view.actor_idx] if key is not None else np.ones(len(view.actor_idx))
            scan = sensors.radar_scan(cal, view, [classes[i] for i in view.actor_idx], vis, run.rng)
            sensors.write_radar(path, scan.records)
            if key is not None:
                own = scan.actor[scan.actor >= 0]
                np.add.at(run.radar_counts[key], view.actor_idx[own], 1)
        else:
            boxes = np.vstack([view.actors, view.clutter])
            kinds = [classes[i] for i in view.actor_idx] + ["clutter"] * len(view.clutter)
            path.write_bytes(sensors.camera_jpeg(cal, boxes, kinds, ego.lane_lines(run.scene, t, view)))

    def _annotations(self, run: _SceneRun) -> None:
        tok, index, scene, visibility = self.tok, run.index, run.scene, run.visibility
        for a_i, actor in enumerate(scene.actors):
            rows = []
            for k, t in enumerate(run.key_times):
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
                vis_bin = 1 + sum(int(visibility[k, a_i] >= level) for level in (0.4, 0.6, 0.8))
                self.tables["sample_annotation"].append(
                    {
                        "token": tokens[n],
                        "sample_token": run.sample_tokens[k],
                        "instance_token": inst,
                        "visibility_token": str(vis_bin),
                        "attribute_tokens": self._attributes(actor, scene, t),
                        "translation": [ego.r6(gx), ego.r6(gy), ego.r6(actor.size[2] / 2.0)],
                        "size": list(actor.size),
                        "rotation": ego.yaw_quat(gyaw),
                        "prev": tokens[n - 1] if n else "",
                        "next": tokens[n + 1] if n + 1 < len(tokens) else "",
                        "num_lidar_pts": int(run.lidar_counts[k, a_i]),
                        "num_radar_pts": int(run.radar_counts[k, a_i]),
                    }
                )
            self.tables["instance"].append(
                {
                    "token": inst,
                    "category_token": self.tok("category", actor.category),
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
        return [self.tok("attribute", name)]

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
        for name in NUSCENES_TABLES:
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
    """Simulate the sensors over scripted scenes and write them as a nuScenes dataroot at `out`;
    scene i gets the i-th non-blacklisted number. Returns the scene names."""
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
    start = time.perf_counter()
    specs = [
        scenarios.build_scene(i, np.random.default_rng([seed, i, 0]), samples_per_scene)
        for i in range(scenes)
    ]
    write_dataroot(out, specs, samples_per_scene, seed, sweeps, progress)
    source = open_source(out, VERSION)
    cov, temporal = coverage(source.frames()), temporal_coverage(source)
    seconds = time.perf_counter() - start
    return SynthReport(out, VERSION, scenes, scenes * samples_per_scene, seed, sweeps, seconds, cov, temporal)
