"""The source index: what a build reads of a nuScenes-format source, in two memory-mapped Arrow
files, so the build's processes never load the devkit's tables.

The devkit holds every table of a source as Python objects: several GB per process for
v1.0-trainval, in the driver, in each forked worker (whose copy-on-write pages do not stay
shared) and in each Ray actor. The index keeps, per keyframe, what its Frame is computed from
(builders/source_index_build.py), keyed by the SHA-256 of the source (`source_key`): a changed
source gets a new index. `IndexSource` maps the files (zero-copy: a process reads only the pages
of the rows it asks for); its Frames equal the devkit's field by field, the sensor files read
from the dataroot with the same checks. The index holds no path of this machine, so it can serve
any copy of the same source.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import secrets
import shutil
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from moral_bench.builders import extract, source_checks
from moral_bench.builders import frame_parts as parts
from moral_bench.builders.source_index_build import (
    AFTER_FILES,
    ANNOTATIONS_FILE,
    INDEX_FORMAT,
    KEYFRAMES_FILE,
    META_FILE,
    build_index,
)
from moral_bench.errors import DatasetError, SourceFileError
from moral_bench.records import Object, Telemetry
from moral_bench.spec import CAMERA_CHANNELS, RADAR_CHANNELS

INDEX_PREFIX = "source-index-"
_CAN_FILES = ("_pose.json", "_steeranglefeedback.json")  # what the telemetry reads of can_bus/
_OPEN: dict[tuple[str, str, str], IndexSource] = {}


def source_key(dataroot: str | os.PathLike, version: str) -> str:
    """SHA-256 (hex) over the index format, the version and every file the index is computed from
    (tables, splits.json, CAN bus pose and steering). DatasetError for a missing dataroot or table."""
    root = Path(dataroot)
    table_root = extract._check_layout(root, version)
    h = hashlib.sha256(f"{INDEX_FORMAT}\0{version}\0".encode())
    files = [table_root / f"{t}.json" for t in extract.NUSCENES_TABLES]
    if (table_root / extract.SPLITS_FILE).is_file():
        files.append(table_root / extract.SPLITS_FILE)
    can = root / "can_bus"
    if can.is_dir():
        files.extend(sorted(p for p in can.iterdir() if p.name.endswith(_CAN_FILES) and p.is_file()))
    for path in files:
        with open(path, "rb") as fh:
            digest = hashlib.file_digest(fh, "sha256").hexdigest()
        h.update(f"{path.relative_to(root).as_posix()}\0{digest}\0".encode())
    return h.hexdigest()


def _is_index(path: Path, key: str) -> bool:
    try:
        meta = json.loads((path / META_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return meta.get("format") == INDEX_FORMAT and meta.get("key") == key


def ensure_index(dataroot: str | os.PathLike, version: str, parent: str | os.PathLike) -> Path:
    """The index folder of the source in `parent` (`source-index-<key>`), reused when there, else
    written in a child process into a hidden temporary folder renamed into place when complete, so
    a killed build never leaves half an index and the parent never holds the tables."""
    key = source_key(dataroot, version)
    parent = Path(parent)
    path = parent / f"{INDEX_PREFIX}{key[:32]}"
    if _is_index(path, key):
        return path
    parent.mkdir(parents=True, exist_ok=True)
    tmp = parent / f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    tmp.mkdir()
    try:
        # spawned, not forked: a fork of a process with threads (a Ray driver's gRPC clients)
        # crashes in the child; a fresh interpreter costs a second of imports, once per build
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            pool.submit(build_index, Path(dataroot), version, tmp, key).result()
        if _is_index(path, key):  # another build wrote it meanwhile
            return path
        if path.exists():  # an index of an older format, or a damaged one
            shutil.rmtree(path)
        tmp.rename(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def open_index(dataroot: str | os.PathLike, version: str, index_dir: str | os.PathLike) -> IndexSource:
    """The IndexSource of a source and its index folder (cached per process)."""
    key = (str(Path(dataroot)), version, str(Path(index_dir)))
    if key not in _OPEN:
        _OPEN[key] = IndexSource(Path(dataroot), version, Path(index_dir))
    return _OPEN[key]


def _mapped(path: Path):
    """The Arrow table of an IPC file, its buffers in a memory map of the file (zero-copy)."""
    import pyarrow as pa

    try:
        with pa.ipc.open_file(pa.memory_map(str(path), "r")) as reader:
            table = reader.read_all()
    except (OSError, pa.ArrowInvalid) as exc:
        raise DatasetError(
            f"{path}: unreadable source index ({exc}); delete its folder to rebuild it"
        ) from exc
    return table.combine_chunks()


def _fixed(table, name: str, n: int) -> np.ndarray:
    """A fixed-size-list float64 column as an (rows, n) numpy view of the mapped file."""
    column = table.column(name)
    if column.num_chunks == 0:
        return np.zeros((0, n))
    return column.chunk(0).flatten().to_numpy(zero_copy_only=True).reshape(-1, n)


def _pose_record(values: np.ndarray) -> dict:
    return {"translation": values[:3].tolist(), "rotation": values[3:].tolist()}


def open_for_build(dataroot: Path, version: str, reader: str, parent: Callable[[], str | Path]):
    """(the build's Source, the index folder its workers open): reader "index" the index written
    (or reused) under `parent()`, memory-mapped; "devkit" the devkit Source and no folder."""
    if reader == "index":
        index_dir = str(ensure_index(dataroot, version, parent()))
        source = open_index(dataroot, version, index_dir)
    else:
        index_dir, source = None, extract.open_source(str(dataroot), version)
    if not source.sample_tokens():
        raise DatasetError(f"{dataroot}/{version}: the source has no keyframes")
    return source, index_dir


class IndexSource(parts.KeyframeSource):
    """A nuScenes-format dataroot read through its source index; yields Frames equal to the devkit
    `Source`'s. Pickles as (dataroot, version, index folder)."""

    def __init__(self, dataroot: Path, version: str, index_dir: Path):
        self.dataroot = Path(dataroot)
        self.version = version
        self.index_dir = Path(index_dir)
        self._root = str(self.dataroot)
        try:
            meta = json.loads((self.index_dir / META_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{self.index_dir}: not a source index ({exc})") from exc
        if meta.get("format") != INDEX_FORMAT:
            raise DatasetError(
                f"{self.index_dir}: source index format {meta.get('format')!r}, expected {INDEX_FORMAT}"
            )
        self._splits: dict[str, str] = meta["splits"]
        self._splits_error: str | None = meta["splits_error"]
        kf = self._kf = _mapped(self.index_dir / KEYFRAMES_FILE)
        self._ann = _mapped(self.index_dir / ANNOTATIONS_FILE)
        self._order: list[str] = kf.column("token").to_pylist()
        scenes = kf.column("scene").to_pylist()
        ks = kf.column("k").to_pylist()
        self._index = {t: (s, k) for t, s, k in zip(self._order, scenes, ks, strict=True)}
        self._row = {t: i for i, t in enumerate(self._order)}
        self._pose_rows = _fixed(kf, "pose", 7)
        self._lidar_cs = _fixed(kf, "lidar_cs", 7)
        self._radar_cs = {ch: _fixed(kf, f"cs_{ch}", 7) for ch in RADAR_CHANNELS}
        self._radar_pose = {ch: _fixed(kf, f"pose_{ch}", 7) for ch in RADAR_CHANNELS}
        self._num = {
            c: kf.column(c).to_numpy()
            for c in ("timestamp", "speed", "yaw_rate", "steering", "heading", "ann_start", "ann_count")
        }
        self._ann_num = {
            c: _fixed(self._ann, c, n)
            for c, n in (("translation", 3), ("size", 3), ("rotation", 4), ("velocity", 3))
        }

    def __reduce__(self):
        return (open_index, (str(self.dataroot), self.version, str(self.index_dir)))

    def _split_table(self) -> dict[str, str]:
        if self._splits_error is not None:
            raise DatasetError(self._splits_error)
        return self._splits

    # --- a keyframe's records (the hooks of KeyframeSource.frame) -----------------------------
    def _str(self, name: str, row: int) -> str | None:
        return self._kf.column(name).chunk(0)[row].as_py()

    def _keyframe(self, token: str) -> tuple[int, str, tuple[int, SourceFileError] | None]:
        """(row, token, the stored first failing check: its position and error, or None)."""
        row = self._row[token]
        position = self._str("error_position", row)
        if position is None:
            return row, token, None
        path = str(self.dataroot / self._str("error_path", row))
        error = SourceFileError(
            path + self._str("error_rest", row),
            path=path,
            sample_token=token,
            problem=self._str("error_problem", row),
        )
        return row, token, (position, error)

    @staticmethod
    def _check(kf, position: int) -> None:
        """Raise the keyframe's stored check where the devkit path raises it."""
        if kf[2] is not None and kf[2][0] == position:
            raise kf[2][1]

    def _timestamp(self, kf) -> int:
        return int(self._num["timestamp"][kf[0]])

    def _pose(self, kf) -> dict:
        self._check(kf, 0)
        return _pose_record(self._pose_rows[kf[0]])

    def _telemetry(self, kf, scene_name: str, ego: parts.EgoFrame) -> Telemetry:
        values = (float(self._num[c][kf[0]]) for c in ("speed", "yaw_rate", "steering", "heading"))
        return Telemetry(*values, self._str("telemetry_source", kf[0]))

    def _lidar(self, kf) -> tuple[np.ndarray, dict]:
        i, token, _ = kf
        rows = source_checks.read_lidar(os.path.join(self._root, self._str("lidar_file", i)), token)
        return rows, _pose_record(self._lidar_cs[i])

    def _radar(self, kf) -> Iterator[tuple[str, np.ndarray, dict, dict]]:
        i, token, _ = kf
        position = 0
        for ch in RADAR_CHANNELS:
            name = self._str(f"file_{ch}", i)
            if name is None:
                continue
            position += 1
            self._check(kf, position)
            p = extract.read_radar_points(os.path.join(self._root, name), token)
            yield ch, p, _pose_record(self._radar_cs[ch][i]), _pose_record(self._radar_pose[ch][i])

    def _cameras(self, kf) -> dict[str, str]:
        names = {ch: self._str(f"file_{ch}", kf[0]) for ch in CAMERA_CHANNELS}
        return {ch: os.path.join(self._root, name) for ch, name in names.items() if name is not None}

    def _objects(self, kf, ego: parts.EgoFrame, ego_speed: float) -> tuple[Object, ...]:
        self._check(kf, AFTER_FILES)
        i = kf[0]
        start, count = int(self._num["ann_start"][i]), int(self._num["ann_count"][i])
        if count == 0:
            return ()
        ann = self._ann.slice(start, count)
        columns = ("token", "instance_token", "category", "num_lidar_pts", "num_radar_pts", "visibility")
        values = {c: ann.column(c).to_pylist() for c in columns}
        a = {c: v[start : start + count] for c, v in self._ann_num.items()}
        out = []
        for j in range(count):
            fields = {c: values[c][j] for c in columns}
            fields["category_name"] = fields["category"]
            box = parts.Box(
                np.array(a["translation"][j]),
                np.array(a["size"][j]),
                parts.quat(a["rotation"][j].tolist()).rotation_matrix,
            )
            out.append(parts.annotation_object(fields, box, np.array(a["velocity"][j]), ego, ego_speed))
        return tuple(out)
