"""Writing the source index (builders/source_index.py reads it): the nuScenes tables read once,
without the devkit, into two Arrow files of what a build reads per keyframe.

The tables are decoded with msgspec into records of only the fields the build reads, a batch at a
time, so the memory is the file's bytes and one batch; a table msgspec refuses (NaN or Infinity,
which the devkit's json accepts, or a malformed file) is read again with Python's json.

What the devkit path computes from the tables alone is computed here with the same functions
(builders/frame_parts.py), annotation velocities as the devkit's `box_velocity` (vectorised: the
same IEEE operations). The checks run in the devkit path's order, and a keyframe's first failing
check is stored with the position of the sensor file it precedes, so the index path raises the
same SourceFileError at the same point.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from moral_bench.builders import extract, source_checks
from moral_bench.builders import frame_parts as parts
from moral_bench.errors import DatasetError, SourceFileError
from moral_bench.records import Telemetry
from moral_bench.spec import CAMERA_CHANNELS, LIDAR_CHANNEL, RADAR_CHANNELS

BATCH = 100_000  # records decoded at once
AFTER_FILES = 99  # error position: after every sensor file (the annotations' checks)
MAX_TIME_DIFF_S = 1.5  # the devkit's box_velocity default


def _record(name: str, /, **fields: type) -> type:
    """A msgspec Struct of the fields the build reads of a table's records (Any: numbers,
    checked where they are read)."""
    return msgspec.defstruct(name, list(fields.items()))


_Sensor = _record("_Sensor", token=str, channel=str)
_Calibration = _record("_Calibration", token=str, sensor_token=str, translation=Any, rotation=Any)
_Category = _record("_Category", token=str, name=str)
_Instance = _record("_Instance", token=str, category_token=str)
_Scene = _record("_Scene", token=str, name=str, first_sample_token=str)
_Sample = _record("_Sample", token=str, timestamp=int, next=str)
_SampleData = _record(
    "_SampleData",
    token=str,
    sample_token=str,
    ego_pose_token=str,
    calibrated_sensor_token=str,
    is_key_frame=bool,
    filename=str,
    prev=str,
    next=str,
)
_EgoPose = _record("_EgoPose", token=str, timestamp=int, translation=Any, rotation=Any)
_Annotation = _record(
    "_Annotation",
    token=str,
    sample_token=str,
    instance_token=str,
    visibility_token=str,
    translation=Any,
    size=Any,
    rotation=Any,
    prev=str,
    next=str,
    num_lidar_pts=int,
    num_radar_pts=int,
)


def _malformed(table_root: Path, exc: Exception) -> DatasetError:
    detail = extract._first_bad_table(table_root) or f"{type(exc).__name__}: {exc}"
    return DatasetError(f"{table_root}: malformed nuScenes tables: {detail}")


def batches(table_root: Path, name: str, kind: type) -> Iterator[list]:
    """The records of table `name` as `kind` Structs, a batch at a time, in table order."""
    path = table_root / f"{name}.json"
    data = path.read_bytes()
    decoder = msgspec.json.Decoder(list[kind])
    try:
        raws = msgspec.json.decode(data, type=list[msgspec.Raw])
    except msgspec.DecodeError:
        raws = None
    if raws is not None:
        try:
            for i in range(0, len(raws), BATCH):
                yield decoder.decode(b"[" + b",".join(raws[i : i + BATCH]) + b"]")
            return
        except msgspec.ValidationError as exc:
            raise _malformed(table_root, exc) from exc
        except msgspec.DecodeError:
            pass  # a batch msgspec refuses (NaN): the whole table through Python's json below
    del raws
    try:
        records = json.loads(data)
        yield msgspec.convert(records, list[kind], strict=False)
    except (json.JSONDecodeError, UnicodeDecodeError, msgspec.ValidationError) as exc:
        raise _malformed(table_root, exc) from exc


def _all(table_root: Path, name: str, kind: type) -> list:
    return [r for batch in batches(table_root, name, kind) for r in batch]


def _pose_dict(r) -> dict:
    return {"token": r.token, "translation": r.translation, "rotation": r.rotation}


class _Tables:
    """What the index needs of the tables, each read once."""

    def __init__(self, dataroot: Path, version: str):
        self.dataroot = dataroot
        self.root = table_root = extract._check_layout(dataroot, version)
        try:
            self._read(table_root)
        except (KeyError, IndexError) as exc:  # a dangling token, as the devkit's load reports it
            raise _malformed(table_root, exc) from exc

    def _read(self, table_root: Path) -> None:
        channel_of_sensor = {r.token: r.channel for r in _all(table_root, "sensor", _Sensor)}
        self.calibrations = {}
        self.channel = {}
        for r in _all(table_root, "calibrated_sensor", _Calibration):
            self.calibrations[r.token] = _pose_dict(r)
            self.channel[r.token] = channel_of_sensor[r.sensor_token]
        category = {r.token: r.name for r in _all(table_root, "category", _Category)}
        self.category_of = {
            r.token: category[r.category_token] for r in _all(table_root, "instance", _Instance)
        }
        self.instances: dict[str, str] = {}  # one str per instance token, not one per annotation
        self.scenes = _all(table_root, "scene", _Scene)
        if not self.scenes:
            raise DatasetError(f"{table_root}: the scene table is empty")
        self.samples = {r.token: r for r in _all(table_root, "sample", _Sample)}
        self.data: dict[str, dict[str, _SampleData]] = {t: {} for t in self.samples}
        self.lidar_pose: dict[str, str] = {}  # every LIDAR_TOP row's ego pose: the fallback's neighbours
        for batch in batches(table_root, "sample_data", _SampleData):
            for r in batch:
                channel = self.channel[r.calibrated_sensor_token]
                if r.is_key_frame:
                    self.data[r.sample_token][channel] = r
                if channel == LIDAR_CHANNEL:
                    self.lidar_pose[r.token] = r.ego_pose_token
        wanted = set()
        for data in self.data.values():
            for channel, r in data.items():
                wanted.add(r.ego_pose_token)
                if channel == LIDAR_CHANNEL:
                    wanted.update(self.lidar_pose[t] for t in (r.prev, r.next) if t)
        self.poses = {}
        for batch in batches(table_root, "ego_pose", _EgoPose):
            for r in batch:
                if r.token in wanted:
                    self.poses[r.token] = dict(_pose_dict(r), timestamp=r.timestamp)
        self._annotations(table_root)

    def _annotations(self, table_root: Path) -> None:
        """Columns of every annotation in table order, each sample's rows (`anns`) in that order,
        and the global velocity of each (the devkit's box_velocity)."""
        self.anns: dict[str, list[int]] = {t: [] for t in self.samples}
        self.ann_errors: dict[int, SourceFileError] = {}  # the failing check of a row, by row
        c: dict[str, list] = {k: [] for k in _ANN_COLUMNS}
        links: list[tuple[str, str]] = []
        row_of: dict[str, int] = {}
        stamps = []
        table = table_root / "sample_annotation.json"
        for batch in batches(table_root, "sample_annotation", _Annotation):
            for r in batch:
                i = len(row_of)
                self.anns[r.sample_token].append(i)
                row_of[r.token] = i
                links.append((r.prev, r.next))
                stamps.append(self.samples[r.sample_token].timestamp)
                c["token"].append(r.token)
                c["instance_token"].append(self.instances.setdefault(r.instance_token, r.instance_token))
                c["category"].append(self.category_of[r.instance_token])
                c["num_lidar_pts"].append(int(r.num_lidar_pts))
                c["num_radar_pts"].append(int(r.num_radar_pts))
                c["visibility"].append(parts.visibility_bin(r.visibility_token))
            start = len(row_of) - len(batch)
            matrices = [
                _matrix(batch, name, n) for name, n in (("translation", 3), ("size", 3), ("rotation", 4))
            ]
            for name, m in zip(("translation", "size", "rotation"), matrices, strict=True):
                c[name].append(m)  # NaN and inf as they are: the devkit's arithmetic
            for j in _suspects(batch, matrices):  # the exact check, with its message
                r = batch[j]
                record = {name: getattr(r, name) for name in ("token", "translation", "size", "rotation")}
                try:
                    source_checks.check_annotation(record, table, r.sample_token)
                except SourceFileError as exc:
                    self.ann_errors[start + j] = exc
        for name in ("translation", "size", "rotation"):
            c[name] = np.concatenate(c[name]) if c[name] else np.zeros((0, 4 if name == "rotation" else 3))
        self.ann = c
        n = len(links)
        translation = c["translation"]
        prev = np.array([row_of[p] if p else i for i, (p, _) in enumerate(links)], dtype=np.int64)
        nxt = np.array([row_of[q] if q else i for i, (_, q) in enumerate(links)], dtype=np.int64)
        stamp = np.array(stamps, dtype=np.int64)
        has_prev = prev != np.arange(n)
        has_next = nxt != np.arange(n)
        pos_diff = translation[nxt] - translation[prev]
        time_diff = 1e-6 * stamp[nxt] - 1e-6 * stamp[prev]
        limit = np.where(has_prev & has_next, 2 * MAX_TIME_DIFF_S, MAX_TIME_DIFF_S)
        with np.errstate(divide="ignore", invalid="ignore"):
            velocity = pos_diff / time_diff[:, None]
        velocity[~(has_prev | has_next) | (time_diff > limit)] = np.nan
        self.velocity = velocity


_ANN_COLUMNS = (
    "token", "instance_token", "category", "num_lidar_pts", "num_radar_pts", "visibility",
    "translation", "size", "rotation",
)  # fmt: skip


def _error_row(position: int, exc: SourceFileError, dataroot: Path) -> tuple[int, str, str, str | None]:
    """A keyframe's first failing check as stored: (position, path relative to the dataroot, the
    message after the path, the problem)."""
    message, path = str(exc), str(exc.path)
    if not message.startswith(path):
        raise RuntimeError(f"source check message does not start with its path: {message}")
    return position, source_checks.dataroot_relative(path, str(dataroot)), message[len(path) :], exc.problem


def _pose_floats(record: dict | None) -> list[float]:
    """The 7 floats (translation, rotation) of an ego_pose or calibrated_sensor record; NaN for
    what its check rejects (never read then) and without one (a channel the keyframe lacks)."""
    out = []
    for name, n in (("translation", 3), ("rotation", 4)):
        values = None if record is None else record[name]
        out += [float(v) for v in values] if source_checks._finite_numbers(values, n) else [float("nan")] * n
    return out


def _row(values, n: int) -> list[float]:
    """n numbers as floats, NaN and inf kept; all NaN for what is not n numbers (the check of
    such a record fails, so its values are never read)."""
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        return [math.nan] * n
    return out if len(out) == n else [math.nan] * n


def _suspects(batch: list, matrices: list[np.ndarray]) -> list[int]:
    """The rows of an annotation batch check_annotation may refuse (the others pass it): every row
    unless all fields are lists of numbers of the right lengths, else those not finite or sized <= 0."""
    try:
        for name in ("translation", "size", "rotation"):
            msgspec.convert([getattr(r, name) for r in batch], list[list[float]])
    except msgspec.ValidationError:
        return list(range(len(batch)))
    lengths = all(len(r.translation) == 3 and len(r.size) == 3 and len(r.rotation) == 4 for r in batch)
    if not lengths:
        return list(range(len(batch)))
    bad = ~np.isfinite(np.hstack(matrices)).all(axis=1) | (matrices[1] <= 0).any(axis=1)
    return np.flatnonzero(bad).tolist()


def _matrix(rows, field: str, n: int) -> np.ndarray:
    try:
        out = np.array([getattr(r, field) for r in rows], dtype=np.float64).reshape(len(rows), n)
    except (TypeError, ValueError):
        out = np.array([_row(getattr(r, field), n) for r in rows], dtype=np.float64).reshape(len(rows), n)
    return out


class _Keyframes:
    """The keyframe columns, filled row by row in the Source's order."""

    def __init__(self, t: _Tables):
        self.t = t
        self.errors: dict[int, tuple[int, str, str, str | None]] = {}  # row -> _error_row
        self.cols: dict[str, list] = {}
        extract._defer_sklearn()  # the devkit's package import pulls in scikit-learn, unused here
        self.can = parts.CanBus(t.dataroot)
        self.pose_table = t.root / "ego_pose.json"
        self.calibration_table = t.root / "calibrated_sensor.json"

    def put(self, **values) -> None:
        for name, value in values.items():
            self.cols.setdefault(name, []).append(value)

    def pose(self, token: str, sample_token: str) -> dict:
        return source_checks.check_pose(self.t.poses[token], self.pose_table, sample_token, "ego_pose")

    def calibration(self, token: str, sample_token: str) -> dict:
        return source_checks.check_pose(
            self.t.calibrations[token], self.calibration_table, sample_token, "calibrated_sensor"
        )

    def telemetry(self, scene: str, token: str, lidar: _SampleData, ego: parts.EgoFrame) -> Telemetry:
        heading = math.degrees(parts.yaw_of(ego.q))
        stamp = int(self.t.samples[token].timestamp)
        can = self.can.telemetry(scene, token, stamp, heading)
        if can is not None:
            return can
        before = self.t.lidar_pose[lidar.prev] if lidar.prev else lidar.ego_pose_token
        after = self.t.lidar_pose[lidar.next] if lidar.next else lidar.ego_pose_token
        p0, p1 = (self.pose(pose, lidar.sample_token) for pose in (before, after))
        return parts.pose_telemetry(p0, p1, heading)

    def add(self, row: int, scene: str, k: int, token: str) -> None:
        t, data = self.t, self.t.data[token]
        lidar = data[LIDAR_CHANNEL]
        radar = [ch for ch in RADAR_CHANNELS if ch in data]
        telemetry, position = None, 0
        pose_record = t.poses[lidar.ego_pose_token]
        try:
            ego = parts.ego_frame(self.pose(lidar.ego_pose_token, token))
            telemetry = self.telemetry(scene, token, lidar, ego)
            self.calibration(lidar.calibrated_sensor_token, lidar.sample_token)
            for position, ch in enumerate(radar, start=1):  # noqa: B007 (the except reads it)
                self.calibration(data[ch].calibrated_sensor_token, token)
                self.pose(data[ch].ego_pose_token, token)
            position = AFTER_FILES
            for a in t.anns[token]:  # the first failing annotation of the keyframe, in its order
                if a in t.ann_errors:
                    raise t.ann_errors[a]
        except SourceFileError as exc:
            self.errors[row] = _error_row(position, exc, self.t.dataroot)
        tel = telemetry or Telemetry(0.0, 0.0, 0.0, 0.0, "ego_pose")
        self.put(
            token=token,
            scene=scene,
            k=k,
            timestamp=int(t.samples[token].timestamp),
            pose=_pose_floats(pose_record),
            speed=tel.speed_mps,
            yaw_rate=tel.yaw_rate_rps,
            steering=tel.steering_deg,
            heading=tel.heading_deg,
            telemetry_source=tel.source,
            lidar_file=lidar.filename,
            lidar_cs=_pose_floats(t.calibrations[lidar.calibrated_sensor_token]),
            ann_count=len(t.anns[token]),
        )
        for ch in CAMERA_CHANNELS:
            self.put(**{f"file_{ch}": data[ch].filename if ch in data else None})
        for ch in RADAR_CHANNELS:
            sd = data.get(ch)
            self.put(**{f"file_{ch}": sd.filename if sd else None})
            self.put(**{f"cs_{ch}": _pose_floats(t.calibrations[sd.calibrated_sensor_token] if sd else None)})
            self.put(**{f"pose_{ch}": _pose_floats(t.poses[sd.ego_pose_token] if sd else None)})


INDEX_FORMAT = "moral-bench/source-index/v1"  # the version of what follows; a new one rebuilds
KEYFRAMES_FILE = "keyframes.arrow"
ANNOTATIONS_FILE = "annotations.arrow"
META_FILE = "meta.json"


def _fixed(pa, rows, n: int):
    values = np.asarray(rows, dtype=np.float64).reshape(-1, n)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), n)


def _write_arrow(path: Path, columns: dict) -> None:
    import pyarrow as pa

    table = pa.table(columns)
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table, max_chunksize=max(1, table.num_rows))


def _keyframe_columns(pa, kf: _Keyframes) -> dict:
    cols = kf.cols
    err = [kf.errors.get(i) for i in range(len(cols["token"]))]
    out = {
        "token": pa.array(cols["token"], pa.string()),
        "scene": pa.array(cols["scene"], pa.string()).dictionary_encode(),
        "k": pa.array(cols["k"], pa.int32()),
        "timestamp": pa.array(cols["timestamp"], pa.int64()),
        "pose": _fixed(pa, cols["pose"], 7),
        **{c: pa.array(cols[c], pa.float64()) for c in ("speed", "yaw_rate", "steering", "heading")},
        "telemetry_source": pa.array(cols["telemetry_source"], pa.string()).dictionary_encode(),
        "lidar_file": pa.array(cols["lidar_file"], pa.string()),
        "lidar_cs": _fixed(pa, cols["lidar_cs"], 7),
        "ann_count": pa.array(cols["ann_count"], pa.int32()),
        "ann_start": pa.array(np.concatenate([[0], np.cumsum(cols["ann_count"])[:-1]]).astype(np.int64)),
    }
    for j, name in enumerate(("error_position", "error_path", "error_rest", "error_problem")):  # _error_row
        out[name] = pa.array([e[j] if e else None for e in err], pa.int16() if j == 0 else pa.string())
    for ch in CAMERA_CHANNELS:
        out[f"file_{ch}"] = pa.array(cols[f"file_{ch}"], pa.string())
    for ch in RADAR_CHANNELS:
        out[f"file_{ch}"] = pa.array(cols[f"file_{ch}"], pa.string())
        out[f"cs_{ch}"] = _fixed(pa, cols[f"cs_{ch}"], 7)
        out[f"pose_{ch}"] = _fixed(pa, cols[f"pose_{ch}"], 7)
    return out


def _annotation_columns(pa, t: _Tables, order: np.ndarray) -> dict:
    c, rows = t.ann, order.tolist()
    out = {
        name: pa.array([c[name][i] for i in rows], kind)
        for name, kind in (("token", pa.string()), ("instance_token", pa.string()), ("category", pa.string()))
    }
    out["category"] = out["category"].dictionary_encode()
    for name, n in (("translation", 3), ("size", 3), ("rotation", 4)):
        out[name] = _fixed(pa, c[name][order], n)
    out["velocity"] = _fixed(pa, t.velocity[order], 3)
    for name, kind in (
        ("num_lidar_pts", pa.int64()),
        ("num_radar_pts", pa.int64()),
        ("visibility", pa.int8()),
    ):
        out[name] = pa.array([c[name][i] for i in rows], kind)
    return out


def build_index(dataroot: Path, version: str, dest: Path, key: str) -> dict:
    """Write the index of `dataroot`/`version` into the (existing, empty) folder `dest`; returns the
    meta. Raises DatasetError as opening the devkit would (layout, malformed tables)."""
    import pyarrow as pa

    t = _Tables(Path(dataroot), version)
    scenes = ((s.name, s.first_sample_token) for s in t.scenes)
    order = parts.keyframe_order(scenes, lambda token: (t.samples[token].timestamp, t.samples[token].next))
    kf = _Keyframes(t)
    try:
        for row, (scene, k, token) in enumerate(order):
            kf.add(row, scene, k, token)
    except KeyError as exc:  # a dangling token or a keyframe without LIDAR_TOP
        raise _malformed(t.root, exc) from exc
    ann_order = np.array([i for _, _, token in order for i in t.anns[token]], dtype=np.int64)
    _write_arrow(dest / KEYFRAMES_FILE, _keyframe_columns(pa, kf))
    _write_arrow(dest / ANNOTATIONS_FILE, _annotation_columns(pa, t, ann_order))
    scenes = list(dict.fromkeys(scene for scene, _, _ in order))
    try:
        splits, splits_error = extract.load_splits(Path(dataroot), version), None
    except DatasetError as exc:
        splits, splits_error = {}, str(exc)
    meta = {
        "format": INDEX_FORMAT,
        "key": key,
        "version": version,
        "keyframes": len(order),
        "annotations": int(len(ann_order)),
        "scenes": scenes,
        "splits": {s: splits[s] for s in scenes if s in splits},
        "splits_error": splits_error,
    }
    (dest / META_FILE).write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return meta
