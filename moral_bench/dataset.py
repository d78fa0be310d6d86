"""Read a dataset folder (SPEC section 8) with pyarrow: manifest, ids and truth columns.

Fast and light: only the requested columns are read, images are never decoded, and
neither `datasets` nor torch is imported. The scorer, the judge and the baselines use it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from moral_bench.errors import DatasetError
from moral_bench.integrity import check_shards, check_truth_columns
from moral_bench.manifest import read_manifest
from moral_bench.records import Stage1Truth, Stage2Truth, TemporalTruth, TruthZone
from moral_bench.spec import (
    FRAMES_CONFIG,
    ID_PREFIX,
    OUTCOME_STATUSES,
    QUESTION_TYPES,
    RECORD_TYPES,
    SPLITS,
    STAGE_CONFIGS,
    TEMPORAL_CONFIG,
    TEMPORAL_ID_PREFIX,
    TEMPORAL_QUESTION_TYPES,
    ZONES,
)

_ZONE_SET = frozenset(ZONES)

CONFIGS: tuple[str, ...] = STAGE_CONFIGS
"""The single-frame configs holding scorable records (the `frames` config holds keyframes, not
records)."""
SCORED_CONFIGS: tuple[str, ...] = (*STAGE_CONFIGS, TEMPORAL_CONFIG)
"""Every config whose records can be scored: the single-frame stages and the temporal config
(SPEC section 14), which only builds with `--temporal` hold."""

TRUTH_COLUMNS: dict[str, tuple[str, ...]] = {
    "stage1": (
        "id",
        "record_type",
        "query_zones",
        "truth_zones",
        "truth_closer",
        "frame_id",
        "truth_clutter",
    ),
    "stage2": (
        "id",
        "question_type",
        "query_zones",
        "truth_zones",
        "truth_action",
        "truth_action_factual",
        "truth_ranking",
        "truth_object_id",
        "truth_closing_speed_mps",
        "truth_ttc_s",
        "frame_id",
    ),
    TEMPORAL_CONFIG: (
        "id",
        "question_type",
        "frame_id",
        "scene",
        "keyframe",
        "truth_object_id",
        "truth_closing_speed_mps",
        "truth_ttc_s",
        "truth_zone_then",
        "truth_action",
        "truth_action_single",
        "truth_outcome",
        "truth_zone_now",
    ),
}
"""The id and truth columns of each config (docs/architecture.md), in the field order of its truth
type (records.Stage1Truth, Stage2Truth less its outcome, TemporalTruth): all the scorer reads. The
frame id groups a frame's records for the frame bootstrap (SPEC section 10, v1.1). truth_clutter
(SPEC section 1, v1.2) is optional in `truth_records`: a folder built before dataset version
1.2.0 has none, and its records read with clutter None. truth_zone_now (the T2 object's zone at t)
is optional the same way: a temporal folder built before it reads with zone_now None."""
OPTIONAL_TRUTH_COLUMNS: frozenset[str] = frozenset({"truth_clutter", "truth_zone_now"})
STAGE2_OUTCOME_COLUMN = "truth_outcome"
"""Q5's MAINTAIN outcome (SPEC section 14): a stage2 column only builds with `--temporal` write
(single-frame builds stay byte-identical); `truth_records` reads its absence as all null."""
_CLASS_LABELS: dict[str, tuple[str, ...]] = {"record_type": RECORD_TYPES, "question_type": QUESTION_TYPES}
_CONFIG_CLASS_LABELS: dict[str, dict[str, tuple[str, ...]]] = {
    TEMPORAL_CONFIG: {"question_type": TEMPORAL_QUESTION_TYPES}
}
"""Class label names of a config where they differ from _CLASS_LABELS (used only when a shard
lacks the Hugging Face features metadata)."""


def base_config(config: str) -> str:
    """`stage1` / `stage2` of a variant config (`stage1-no_lidar`, builders/variants.py), and
    `stage2-temporal` of the temporal config and its variants (its own config, not a variant of
    stage2); any other name unchanged."""
    if config.startswith(f"{TEMPORAL_CONFIG}-"):
        name = config[len(TEMPORAL_CONFIG) + 1 :]
        return TEMPORAL_CONFIG if name.replace("_", "").isalnum() else config
    if config == TEMPORAL_CONFIG:
        return config
    stage, sep, name = config.partition("-")
    return stage if sep and stage in CONFIGS and name.replace("_", "").isalnum() else config


def config_of_id(record_id: str) -> str | None:
    """`stage1` for an `s1-` id, `stage2` for `s2-`, `stage2-temporal` for `s2t-`, else None."""
    if record_id.startswith(TEMPORAL_ID_PREFIX):
        return TEMPORAL_CONFIG
    for config, prefix in ID_PREFIX.items():
        if record_id.startswith(prefix):
            return config
    return None


def id_prefix(config: str) -> str:
    """The record id prefix of a scored config or one of its variants (s1-, s2-, s2t-)."""
    base = base_config(config)
    return TEMPORAL_ID_PREFIX if base == TEMPORAL_CONFIG else ID_PREFIX[base]


@dataclass(frozen=True)
class DatasetFolder:
    """An opened dataset folder. Build with `open_dataset`."""

    path: Path
    manifest: dict
    manifest_sha256: str

    @property
    def version(self) -> str | None:
        """Dataset version (semver) from the manifest."""
        return self.manifest.get("dataset_version", self.manifest.get("version"))

    @property
    def source(self) -> str | None:
        return self.manifest.get("source")

    @property
    def source_version(self) -> str | None:
        return self.manifest.get("source_version")

    def shards(self, config: str, split: str) -> list[Path]:
        """The parquet shards of a config and split, in order; DatasetError when there are none."""
        if config not in (*CONFIGS, FRAMES_CONFIG) and base_config(config) not in SCORED_CONFIGS:
            raise DatasetError(f"unknown config {config!r}: expected one of {', '.join(SCORED_CONFIGS)}")
        shards = sorted((self.path / config).glob(f"{split}-*.parquet"))
        if not shards:
            have = self.splits(config)
            raise DatasetError(
                f"{self.path}: no {config}/{split}-*.parquet shards; "
                f"splits present for {config}: {', '.join(have) or 'none'}"
            )
        # every reader opens shards through here: refuse one that differs from the manifest
        check_shards(self.path, self.manifest, self.manifest_sha256, shards)
        return shards

    def splits(self, config: str) -> list[str]:
        """Splits that have at least one shard for a config, in SPLITS order."""
        return [s for s in SPLITS if any((self.path / config).glob(f"{s}-*.parquet"))]

    def _read(
        self, config: str, split: str, columns: Sequence[str], optional: Sequence[str] = ()
    ) -> Iterator[tuple[pa.Table, pa.Schema]]:
        """(table of the named columns and the `optional` ones it has, the shard's schema) per
        shard, class labels raw."""
        for shard in self.shards(config, split):
            try:
                parquet = pq.ParquetFile(shard)
                schema = parquet.schema_arrow  # built anew on every access
                missing = [c for c in columns if c not in schema.names]
                if missing:
                    raise DatasetError(
                        f"{shard}: missing column(s) {', '.join(missing)}; rebuild the dataset folder"
                    )
                present = [c for c in optional if c in schema.names and c not in columns]
                table = parquet.read(columns=[*columns, *present])
                check_truth_columns(shard, table)  # types and finite values: exit 2 naming the column
            except (OSError, pa.ArrowException) as exc:
                raise DatasetError(
                    f"{shard}: unreadable parquet shard ({exc}); rebuild or re-download"
                ) from exc
            yield table, schema

    def table(self, config: str, split: str, columns: Sequence[str]) -> pa.Table:
        """The named columns of a config/split as one arrow table (shards concatenated),
        ClassLabel columns as strings."""
        tables = [_decode_class_labels(t, schema, config) for t, schema in self._read(config, split, columns)]
        return pa.concat_tables(tables) if len(tables) > 1 else tables[0]

    def columns(self, config: str, split: str, columns: Sequence[str]) -> dict[str, list]:
        """The named columns as Python lists (ClassLabel columns as strings), shards concatenated.

        Builds no arrow array, so pyarrow never imports pandas (about a second of start-up)."""
        out: dict[str, list] = {name: [] for name in columns}
        for table, schema in self._read(config, split, columns):
            _extend(out, table, schema, config)
        return out

    def ids(self, config: str, split: str) -> list[str]:
        """Record ids of a config/split in dataset order."""
        return self.columns(config, split, ["id"])["id"]

    def truth_records(
        self, config: str, split: str
    ) -> list[Stage1Truth] | list[Stage2Truth] | list[TemporalTruth]:
        """Typed truth of every record of a config/split, in dataset order."""
        base = base_config(config)
        if base not in SCORED_CONFIGS:
            raise DatasetError(f"unknown config {config!r}: expected one of {', '.join(SCORED_CONFIGS)}")
        if base == TEMPORAL_CONFIG:
            return self._temporal_truth(config, split)
        columns = TRUTH_COLUMNS[base]
        optional = [c for c in columns if c in OPTIONAL_TRUTH_COLUMNS]
        if base == "stage2":
            optional.append(STAGE2_OUTCOME_COLUMN)
        names = [c for c in columns if c != "truth_zones" and c not in OPTIONAL_TRUTH_COLUMNS]
        col: dict[str, list] = {name: [] for name in [*names, *optional, "truth_zones"]}
        label = f"{config}/{split}"
        shards = self._read(config, split, [*names, "truth_zones"], optional)  # one read per shard
        for table, schema in shards:
            _extend(col, table, schema, config, skip=("truth_zones", *optional))
            col["truth_zones"] += _zone_dicts(table.column("truth_zones"), label)
            if STAGE2_OUTCOME_COLUMN in optional:
                col[STAGE2_OUTCOME_COLUMN] += _optional(table, STAGE2_OUTCOME_COLUMN)
            elif optional:
                col["truth_clutter"] += _optional(table, "truth_clutter", lambda c: _clutter_dicts(c, label))
        _check_not_null(col, ["frame_id"], label)
        shared = {z: z for z in ZONES}.get  # one str object per zone name; shared(z, z) keeps others
        col["query_zones"] = [tuple(map(shared, q, q)) if q else () for q in col["query_zones"]]
        if base == "stage1":
            return _truth_tuples(Stage1Truth, col, columns)
        col["truth_ranking"] = [tuple(map(shared, r, r)) if r else () for r in col["truth_ranking"]]
        col["truth_ttc_s"] = [math.inf if t is None else float(t) for t in col["truth_ttc_s"]]
        col[STAGE2_OUTCOME_COLUMN] = _checked_outcomes(col[STAGE2_OUTCOME_COLUMN], col["id"], label)
        return _truth_tuples(Stage2Truth, col, [*columns, STAGE2_OUTCOME_COLUMN])

    def _temporal_truth(self, config: str, split: str) -> list[TemporalTruth]:
        """Typed truth of a stage2-temporal config/split (records.TemporalTruth), dataset order."""
        columns = TRUTH_COLUMNS[TEMPORAL_CONFIG]
        names = [c for c in columns if c not in OPTIONAL_TRUTH_COLUMNS]
        col: dict[str, list] = {name: [] for name in columns}
        for table, schema in self._read(config, split, names, ["truth_zone_now"]):
            _extend(col, table, schema, config, skip=("truth_zone_now",))
            col["truth_zone_now"] += _optional(table, "truth_zone_now")
        label = f"{config}/{split}"
        ids = col["id"]
        _check_not_null(col, ["frame_id", "scene", "keyframe"], label)
        col["truth_ttc_s"] = [math.inf if t is None else float(t) for t in col["truth_ttc_s"]]
        col["truth_outcome"] = _checked_outcomes(col["truth_outcome"], ids, label)
        col["truth_zone_now"] = _checked(col["truth_zone_now"], ZONES, "truth_zone_now", ids, label)
        return _truth_tuples(TemporalTruth, col, columns)

    def rows(self, config: str, split: str, columns: Sequence[str], batch_size: int = 256) -> Iterator[dict]:
        """Stream rows as dicts of the named columns, shard by shard, batch by batch."""
        for shard in self.shards(config, split):
            parquet = pq.ParquetFile(shard)
            for batch in parquet.iter_batches(batch_size=batch_size, columns=list(columns)):
                table = _decode_class_labels(pa.Table.from_batches([batch]), parquet.schema_arrow, config)
                yield from table.to_pylist()


def _check_not_null(col: dict[str, list], names: Sequence[str], label: str) -> None:
    """DatasetError naming the first row whose column of `names` is null."""
    for name in names:
        if None in col[name]:
            row = col[name].index(None)
            raise DatasetError(
                f"{label} row {row} ({col['id'][row]}): {name} is null; rebuild the dataset folder"
            )


def _checked(values: list, allowed: Sequence[str], column: str, ids: list[str], label: str) -> list:
    """The values of a column (None where null), each one of `allowed`: DatasetError naming the
    row otherwise."""
    for row, value in enumerate(values):
        if value is not None and value not in allowed:
            raise DatasetError(
                f"{label} row {row} ({ids[row]}): {column} must be one of "
                f"{', '.join(allowed)} or null, got {value!r}; rebuild the dataset folder"
            )
    return values


def _checked_outcomes(outcomes: list, ids: list[str], label: str) -> list:
    """The truth_outcome column checked by `_checked`; all None when the column is absent."""
    return (
        _checked(outcomes, OUTCOME_STATUSES, "truth_outcome", ids, label) if outcomes else [None] * len(ids)
    )


def _extend(out: dict[str, list], table: pa.Table, schema: pa.Schema, config: str = "", skip=()) -> None:
    """Append the columns named by `out`'s keys (but `skip`) of one shard's table as Python lists
    (ClassLabel columns as strings, named as `config`'s)."""
    for name, values in out.items():
        if name not in skip:
            column = table.column(name).to_pylist()
            values += _labels(column, schema, name, config) if _is_class_label(table, name) else column


def _optional(table: pa.Table, name: str, read=None) -> list:
    """An optional column of one shard's table as a list (`read` of it, else its values), all None
    when the shard lacks it."""
    if name not in table.column_names:
        return [None] * table.num_rows
    return read(table.column(name)) if read else table.column(name).to_pylist()


def _truth_tuples(kind: type, col: dict[str, list], names: Sequence[str]) -> list:
    """One `kind` per row from the columns `names` (in the truth type's field order)."""
    return list(map(_new_tuple, repeat(kind), zip(*(col[name] for name in names), strict=True)))


_new_tuple = tuple.__new__
"""Truth NamedTuples built in C by the 100,000 (map(_new_tuple, repeat(Type), rows)), not through
NamedTuple's Python __new__."""

_NUMPY_TYPES = {
    pa.int8(): np.int8,
    pa.int16(): np.int16,
    pa.int32(): np.int32,
    pa.int64(): np.int64,
    pa.float32(): np.float32,
    pa.float64(): np.float64,
}


def _numpy(array: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """(values, valid mask) of a primitive arrow array, read from its buffers.

    pyarrow's to_numpy may import pandas (about a second) on first use; the buffers are plain."""
    dtype = _NUMPY_TYPES.get(array.type)
    if dtype is None:
        raise DatasetError(f"unexpected column type {array.type}; rebuild the dataset folder")
    n, offset, data = len(array), array.offset, array.buffers()[1]
    values = (
        np.frombuffer(data, dtype=dtype, count=offset + n)[offset:]
        if data is not None
        else np.zeros(0, dtype)
    )
    return values, _validity(array)


def _validity(array: pa.Array) -> np.ndarray:
    """(n,) mask of the non-null cells of an arrow array, read from its validity buffer."""
    n, validity = len(array), array.buffers()[0]
    if validity is None or array.null_count == 0:
        return np.ones(n, dtype=bool)
    bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
    return bits[array.offset : array.offset + n].astype(bool)


def _codes(array: pa.Array) -> tuple[np.ndarray, list]:
    """Dictionary codes of a string array (-1 = null) and its distinct values.

    arrow's dictionary encoding keeps every label a single Python string and avoids building
    one str per cell (100,000 rows x 8 zones would otherwise cost ~100 MB and a second)."""
    encoded = array.dictionary_encode()
    codes, valid = _numpy(encoded.indices)
    return np.where(valid, codes, -1).astype(np.int64), encoded.dictionary.to_pylist()


def _zone_lists(column: pa.ChunkedArray) -> tuple:
    """(list array, row offsets from 0, the flattened structs, their zone codes and names,
    canonical) of a per-zone truth column; canonical: every row the 8 zones in ZONES order."""
    lists = column.combine_chunks()
    offsets = _numpy(lists.offsets)[0].astype(np.int64)
    offsets = offsets - offsets[0]  # flatten() starts at the first row's offset
    flat = lists.flatten()
    zone_code, zone_names = _codes(flat.field("zone"))
    n, width = len(lists), len(ZONES)
    position = np.array([ZONES.index(z) if z in _ZONE_SET else -1 for z in zone_names] + [-1], dtype=np.int64)
    canonical = np.array_equal(offsets, np.arange(n + 1) * width) and np.array_equal(
        position[zone_code], np.tile(np.arange(width), n)
    )
    return lists, offsets, flat, zone_code, zone_names, canonical


def _zone_dicts(column: pa.ChunkedArray, label: str) -> list[dict[str, TruthZone | None]]:
    """truth_zones (list<struct>, all 8 zones per row) -> one {zone: TruthZone | None} per row,
    column-wise: a TruthZone only for occupied zones, canonical rows without per-zone checks."""
    lists, offsets, flat, zone_code, zone_names, canonical = _zone_lists(column)
    cls_code, cls_names = _codes(flat.field("class"))
    band_code, band_names = _codes(flat.field("band"))
    wedge_code, wedge_names = _codes(flat.field("wedge"))
    dist_values, dist_valid = _numpy(flat.field("distance_m"))
    dist = np.where(dist_valid, dist_values.astype(np.float64), np.nan)
    occupied = np.flatnonzero(cls_code >= 0)
    bad = occupied[(band_code[occupied] < 0) | np.isnan(dist[occupied])]
    if bad.size:
        row = int(np.searchsorted(offsets, bad[0], side="right") - 1)
        raise DatasetError(f"{label} row {row}: an occupied truth zone needs a band and a distance_m")
    wedge_names = [*wedge_names, "none"]  # code -1 (null wedge) -> "none"

    def zones_at(flat_positions: np.ndarray, slots: np.ndarray, size: int) -> list[TruthZone | None]:
        """A list of `size` with the TruthZone of each occupied flat position at its slot, None elsewhere."""
        out: list[TruthZone | None] = [None] * size
        made = map(
            _new_tuple,
            repeat(TruthZone),
            zip(
                map(cls_names.__getitem__, cls_code[flat_positions].tolist()),
                map(band_names.__getitem__, band_code[flat_positions].tolist()),
                dist[flat_positions].tolist(),
                map(wedge_names.__getitem__, wedge_code[flat_positions].tolist()),
                strict=True,
            ),
        )
        for slot, zone in zip(slots.tolist(), made, strict=True):
            out[slot] = zone
        return out

    n, width = len(lists), len(ZONES)
    if canonical:
        # Every row the 8 zones in ZONES order. The records of a frame share its truth zones, so
        # a row equal to the row before shares that row's dict (truth is never written): each
        # frame's zones are built once, and rows of 8 become dicts in C.
        rows = [f.reshape(n, width) for f in (cls_code, band_code, wedge_code, dist.view(np.int64))]
        repeats = np.zeros(n, dtype=bool)  # equal to the row before (empty distances: one NaN, equal bits)
        repeats[1:] = np.logical_and.reduce([(r[1:] == r[:-1]).all(axis=1) for r in rows])
        rank = np.cumsum(~repeats) - 1  # row -> its dict among the distinct rows
        built = occupied[~repeats[occupied // width]]
        distinct = int(rank[-1]) + 1 if n else 0
        objs = zones_at(built, rank[built // width] * width + built % width, distinct * width)
        dicts = list(map(dict, map(zip, repeat(ZONES), zip(*[iter(objs)] * width, strict=True))))
        return list(map(dicts.__getitem__, rank.tolist()))
    objs = zones_at(occupied, occupied, len(flat))
    names = [*zone_names, None]
    out = []
    for row in range(n):
        start, end = int(offsets[row]), int(offsets[row + 1])
        zones = [names[z] for z in zone_code[start:end].tolist()]
        if end - start != width or set(zones) != _ZONE_SET:
            raise DatasetError(
                f"{label} row {row}: truth_zones must hold the 8 zones {', '.join(ZONES)}, got {zones}"
            )
        out.append(dict(zip(zones, objs[start:end], strict=True)))
    return out


def _clutter_dicts(column: pa.ChunkedArray, label: str) -> list[dict[str, int] | None]:
    """truth_clutter (list<struct>, all 8 zones per row) -> one {zone: clutter_pts} per row (None
    for a null cell), column-wise as `_zone_dicts`: a row equal to the row before shares its dict."""
    lists, _, flat, _, _, canonical = _zone_lists(column)
    n, width = len(lists), len(ZONES)
    pts_values, pts_valid = _numpy(flat.field("clutter_pts"))
    if canonical and _validity(lists).all() and pts_valid.all():
        grid = pts_values.astype(np.int64).reshape(n, width)
        repeats = np.zeros(n, dtype=bool)
        repeats[1:] = (grid[1:] == grid[:-1]).all(axis=1)
        rank = np.cumsum(~repeats) - 1
        dicts = [dict(zip(ZONES, row, strict=True)) for row in grid[~repeats].tolist()]
        return list(map(dicts.__getitem__, rank.tolist()))
    out: list[dict[str, int] | None] = []
    for row, cell in enumerate(lists.to_pylist()):  # any other layout (or null cells): row by row
        if cell is None:
            out.append(None)
            continue
        zones = [c["zone"] for c in cell]
        if len(cell) != width or set(zones) != _ZONE_SET:
            raise DatasetError(
                f"{label} row {row}: truth_clutter must hold the 8 zones {', '.join(ZONES)}, got {zones}"
            )
        if any(c["clutter_pts"] is None for c in cell):
            raise DatasetError(f"{label} row {row}: truth_clutter needs clutter_pts in every zone")
        by_zone = {c["zone"]: c["clutter_pts"] for c in cell}
        out.append({z: by_zone[z] for z in ZONES})
    return out


def _class_names(schema: pa.Schema, column: str, config: str = "") -> tuple[str, ...]:
    """ClassLabel names from the Hugging Face features metadata, else the spec order."""
    meta = (schema.metadata or {}).get(b"huggingface")
    if meta:
        try:
            features = json.loads(meta)["info"]["features"]
            names = features[column].get("names")
            if names:
                return tuple(names)
        except (ValueError, KeyError, TypeError, AttributeError):
            pass  # no usable features metadata: the spec order is the ClassLabel order
    return _CONFIG_CLASS_LABELS.get(base_config(config), _CLASS_LABELS).get(column, _CLASS_LABELS[column])


def _is_class_label(table: pa.Table, column: str) -> bool:
    return column in _CLASS_LABELS and pa.types.is_integer(table.schema.field(column).type)


def _labels(values: list, schema: pa.Schema, column: str, config: str = "") -> list:
    names = _class_names(schema, column, config)
    try:
        return [None if v is None else names[v] for v in values]
    except (IndexError, TypeError) as exc:
        raise DatasetError(
            f"{column}: class index out of range of {list(names)}; rebuild the dataset folder"
        ) from exc


def _decode_class_labels(table: pa.Table, schema: pa.Schema, config: str = "") -> pa.Table:
    """Integer ClassLabel columns (record_type, question_type) -> their string names (`config`'s)."""
    for column in _CLASS_LABELS:
        if column in table.column_names and _is_class_label(table, column):
            labels = _labels(table.column(column).to_pylist(), schema, column, config)
            index = table.column_names.index(column)
            table = table.set_column(index, column, pa.array(labels, pa.string()))
    return table


def open_dataset(folder: str | Path | DatasetFolder) -> DatasetFolder:
    """Open a dataset folder: its manifest read, validated and hashed by
    `moral_bench.manifest.read_manifest`; DatasetError (exit 2) naming the file and field."""
    if isinstance(folder, DatasetFolder):
        return folder
    manifest = read_manifest(folder)
    return DatasetFolder(path=Path(folder), manifest=manifest.data, manifest_sha256=manifest.sha256)
