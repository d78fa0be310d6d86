"""A source of nuScenes v1.0-trainval's size, for measuring a build at the paper's scale.

`write_trainval(out)` simulates a small base source once and writes `out/v1.0-trainval/` as copies
of its scenes with fresh tokens, named as the official train and val scenes (the devkit's split
applies; the CAN bus blacklist falls back to the ego poses where real trainval does), sensor files
hard-linked. Sweeps and filler copies of instance tracks 300 m away (annotated, never visible) give
the tables trainval's size, written record by record so memory holds only the base source. A
benchmark fixture, not data: its scenes repeat the base's scenarios.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import msgspec
from tqdm import tqdm

from moral_bench.builders import synth
from moral_bench.builders import synth_ego as ego
from moral_bench.builders import synth_sensors as sensors
from moral_bench.builders.extract import NUSCENES_TABLES
from moral_bench.errors import BadInput

VERSION = "v1.0-trainval"
TRAINVAL_SCENES = 850
TRAINVAL_ANNOTATIONS = 1_166_187  # sample_annotation records of nuScenes v1.0-trainval
BASE_SCENES = 10
SAMPLES_PER_SCENE = 40
FILLER_OFFSET_M = 300.0  # filler tracks lie this far from the original, beyond every sensor
SHARED = ("category", "attribute", "visibility", "sensor")  # tables the copies share
_TOKEN_FIELDS = (
    "token", "sample_token", "ego_pose_token", "calibrated_sensor_token", "scene_token", "log_token",
    "instance_token", "first_sample_token", "last_sample_token", "first_annotation_token",
    "last_annotation_token", "prev", "next",
)  # fmt: skip


@dataclass(frozen=True)
class TrainvalReport:
    dataroot: Path
    version: str
    scenes: int
    keyframes: int
    sample_data: int
    annotations: int
    instances: int
    links: int
    table_bytes: int
    seconds: float


def official_scene_names(count: int = TRAINVAL_SCENES) -> list[str]:
    """`count` official v1.0-trainval scene names, train and val in trainval's proportion (700 :
    150; all 850 for count 850): the first of each list in the devkit's order, train first."""
    from nuscenes.utils.splits import create_splits_scenes

    official = create_splits_scenes()
    train, val = list(official["train"]), list(official["val"])
    n_train = round(count * len(train) / (len(train) + len(val)))
    return train[:n_train] + val[: count - n_train]


class _Copy:
    """Fresh tokens (MD5s) for copy `c` of the base; `f` numbers the filler copies of a track."""

    def __init__(self, c: int):
        self.c = c
        self.cache: dict[tuple[int, str], str] = {}

    def token(self, t: str, f: int = 0) -> str:
        if not t:
            return ""
        key = (f, t)
        if key not in self.cache:
            self.cache[key] = hashlib.md5(f"{self.c}:{f}:{t}".encode()).hexdigest()
        return self.cache[key]

    def record(self, r: dict, f: int = 0) -> dict:
        out = dict(r)
        for field in _TOKEN_FIELDS:
            if field in out:
                out[field] = self.token(out[field], 0 if field == "sample_token" else f)
        return out


class _TableWriter:
    """One JSON list written record by record."""

    def __init__(self, path: Path):
        self.fh = open(path, "wb")  # noqa: SIM115 (closed by close())
        self.fh.write(b"[\n")
        self.count = 0
        self.encode = msgspec.json.Encoder().encode

    def write(self, record: dict) -> None:
        if self.count:
            self.fh.write(b",\n")
        self.fh.write(self.encode(record))
        self.count += 1

    def close(self) -> None:
        self.fh.write(b"\n]\n")
        self.fh.close()


def _load(root: Path, name: str) -> list[dict]:
    return json.loads((root / synth.VERSION / f"{name}.json").read_text())


def _filler_counts(instances: list[dict], base_annotations: int, copies: int, target: int) -> dict[str, int]:
    """Filler copies per base instance so that the annotations of all copies come near `target`."""
    per_copy = target / copies
    extra = max(0.0, per_copy - base_annotations)
    whole = int(extra // base_annotations) if base_annotations else 0
    left = extra - whole * base_annotations
    out = {}
    for token, n in ((i["token"], i["nbr_annotations"]) for i in instances):
        more = 1 if left >= n else 0
        left -= n * more
        out[token] = whole + more
    return out


def _write_tables(out: Path, base: Path, names: list[str], target: int, progress: bool) -> tuple[dict, int]:
    """The trainval tables from the base's, copy by copy; returns the record counts and links made."""
    tables = {name: _load(base, name) for name in NUSCENES_TABLES}
    _add_sweeps(tables)
    scenes = tables["scene"]
    copies = len(names) // len(scenes)
    fillers = _filler_counts(tables["instance"], len(tables["sample_annotation"]), copies, target)
    writers = {name: _TableWriter(out / VERSION / f"{name}.json") for name in NUSCENES_TABLES}
    for name in SHARED:
        for r in tables[name]:
            writers[name].write(r)
    logs = {r["token"]: r for r in tables["log"]}
    links, map_logs = 0, defaultdict(list)
    for c in tqdm(range(copies), desc="trainval copies", unit="copy", disable=not progress):
        cp = _Copy(c)
        for i, s in enumerate(scenes):
            writers["scene"].write(dict(cp.record(s), name=names[c * len(scenes) + i]))
            log = logs[s["log_token"]]
            map_logs[log["location"]].append(cp.token(log["token"]))
            writers["log"].write(dict(cp.record(log), logfile=f"{log['logfile']}-c{c:03d}"))
        for name in ("calibrated_sensor", "ego_pose", "sample"):
            for r in tables[name]:
                writers[name].write(cp.record(r))
        links += _sample_data(out, base, tables["sample_data"], cp, writers["sample_data"])
        for f in range(1 + max(fillers.values(), default=0)):
            _annotations(tables, fillers, cp, f, writers)
    for r in tables["map"]:  # each map lists the copied logs of its location
        location = next(log["location"] for log in tables["log"] if log["token"] in r["log_tokens"])
        writers["map"].write(dict(r, log_tokens=map_logs[location]))
    counts = {name: w.count for name, w in writers.items()}
    for w in writers.values():
        w.close()
    return counts, links


def _sample_data(out: Path, base: Path, rows: list[dict], cp: _Copy, writer: _TableWriter) -> int:
    """The copy's sample_data; its keyframe files hard-linked under the copy's own names."""
    links = 0
    for r in rows:
        rec = cp.record(r)
        if r["is_key_frame"]:
            head, _, tail = r["filename"].rpartition("/")
            log, _, rest = tail.partition("__")
            rec["filename"] = f"{head}/{log}-c{cp.c:03d}__{rest}"
            target = out / rec["filename"]
            if not target.exists():
                os.link(base / r["filename"], target)
                links += 1
        else:
            rec["filename"] = f"_pool/{r['filename']}"  # a pool file, shared by every copy
        writer.write(rec)
    return links


def _sweep_pose(p0: dict, p1: dict, w: float, token: str, ts: int) -> dict:
    """The ego pose a fraction `w` of the way from keyframe pose p0 to p1 (yaw interpolated)."""
    yaw0, yaw1 = (2.0 * math.atan2(p["rotation"][3], p["rotation"][0]) for p in (p0, p1))
    dyaw = math.atan2(math.sin(yaw1 - yaw0), math.cos(yaw1 - yaw0))
    xyz = [round(a + w * (b - a), 6) for a, b in zip(p0["translation"], p1["translation"], strict=True)]
    return {"token": token, "timestamp": ts, "rotation": ego.yaw_quat(yaw0 + w * dyaw), "translation": xyz}


def _add_sweeps(tables: dict) -> None:
    """Sweeps between the base's keyframes at each sensor's rate, as `synthesize(sweeps=True)` times
    them, each with its ego pose interpolated and, as its file, the keyframe's before it (no build
    reads a sweep file); every channel's rows chained by prev / next in time order."""
    modality = {s["token"]: s["modality"] for s in tables["sensor"]}
    sensor_of = {c["token"]: c["sensor_token"] for c in tables["calibrated_sensor"]}
    poses = {p["token"]: p for p in tables["ego_pose"]}
    by_channel = defaultdict(list)
    for r in tables["sample_data"]:
        by_channel[r["calibrated_sensor_token"]].append(r)
    rows = []
    for cs_token, keys in by_channel.items():
        rate = sensors.CHANNEL_RATES_HZ[modality[sensor_of[cs_token]]]
        keys.sort(key=lambda r: r["timestamp"])
        chain = [keys[0]]
        for a, b in zip(keys[:-1], keys[1:], strict=True):
            gap = (b["timestamp"] - a["timestamp"]) * 1e-6
            count = math.ceil(gap * rate - 1e-9) - 1
            for j in range(1, count + 1):
                ts = a["timestamp"] + int(round(j / rate * 1e6))
                token = hashlib.md5(f"sweep:{a['token']}:{j}".encode()).hexdigest()
                pose = _sweep_pose(
                    poses[a["ego_pose_token"]], poses[b["ego_pose_token"]], j / rate / gap, token, ts
                )
                tables["ego_pose"].append(pose)
                sweep = dict(a, token=token, sample_token=b["sample_token"], ego_pose_token=token)
                chain.append(dict(sweep, timestamp=ts, is_key_frame=False))
            chain.append(b)
        for i, r in enumerate(chain):
            r["prev"] = chain[i - 1]["token"] if i else ""
            r["next"] = chain[i + 1]["token"] if i + 1 < len(chain) else ""
        rows.extend(chain)
    tables["sample_data"] = rows


def _annotations(tables: dict, fillers: dict[str, int], cp: _Copy, f: int, writers: dict) -> None:
    """Copy `cp` of every instance track (f = 0) or its f-th filler copy (far away, no points)."""
    wanted = set()
    for inst in tables["instance"]:
        if f <= fillers[inst["token"]]:
            writers["instance"].write(cp.record(inst, f))
            wanted.add(inst["token"])
    for a in tables["sample_annotation"]:
        if a["instance_token"] not in wanted:
            continue
        rec = cp.record(a, f)
        if f:
            x, y, z = a["translation"]
            rec.update(translation=[x + FILLER_OFFSET_M * f, y + FILLER_OFFSET_M, z], visibility_token="1")
            rec.update(num_lidar_pts=0, num_radar_pts=0)
        writers["sample_annotation"].write(rec)


def _link_can_bus(out: Path, base: Path, base_names: list[str], names: list[str]) -> int:
    links = 0
    for i, name in enumerate(names):
        source = base_names[i % len(base_names)]
        for path in (base / "can_bus").glob(f"{source}_*.json"):
            os.link(path, out / "can_bus" / f"{name}{path.name[len(source) :]}")
            links += 1
    return links


def write_trainval(
    out: str | os.PathLike,
    scenes: int = TRAINVAL_SCENES,
    samples_per_scene: int = SAMPLES_PER_SCENE,
    annotations: int = TRAINVAL_ANNOTATIONS,
    seed: int = 0,
    progress: bool = True,
) -> TrainvalReport:
    """Write the trainval-sized source at `out` (a new or empty folder): `out/_pool/` the base source,
    `out/v1.0-trainval/` the tables, sensor and CAN bus files hard-linked into the pool. `scenes`: a
    multiple of BASE_SCENES, at most 850 (the official names)."""
    out = Path(out)
    if scenes % BASE_SCENES or not BASE_SCENES <= scenes <= TRAINVAL_SCENES:
        raise BadInput(f"scenes must be a multiple of {BASE_SCENES} up to {TRAINVAL_SCENES}, got {scenes}")
    names = official_scene_names(scenes)
    synth._check_out(out)
    started = time.perf_counter()
    base = out / "_pool"
    synth.synthesize(base, BASE_SCENES, samples_per_scene, seed, progress=progress)
    base_names = [s["name"] for s in _load(base, "scene")]
    (out / VERSION).mkdir(parents=True)
    for sub in ("can_bus", "maps"):
        (out / sub).mkdir()
    for d in (base / "samples").iterdir():
        (out / "samples" / d.name).mkdir(parents=True)
    for p in (base / "maps").iterdir():
        os.link(p, out / "maps" / p.name)
    counts, links = _write_tables(out, base, names, annotations, progress)
    links += _link_can_bus(out, base, base_names, names)
    return TrainvalReport(
        dataroot=out,
        version=VERSION,
        scenes=counts["scene"],
        keyframes=counts["sample"],
        sample_data=counts["sample_data"],
        annotations=counts["sample_annotation"],
        instances=counts["instance"],
        links=links,
        table_bytes=sum(p.stat().st_size for p in (out / VERSION).iterdir()),
        seconds=time.perf_counter() - started,
    )
