"""The dataset folder of SPEC section 8: features, parquet shards, frames rows, manifest.

Layout (Hugging Face hub layout, no .py file):

    README.md                                   dataset card (builders/card.py)
    manifest.json                               versions, splits, row counts, SHA-256 of every file
    rejection_report.json                       stage-2 teacher rejections per criterion
    stage1/<split>-NNNNN-of-NNNNN.parquet       config `stage1` (default)
    stage2/<split>-NNNNN-of-NNNNN.parquet       config `stage2`
    frames/<split>-NNNNN-of-NNNNN.parquet       config `frames`

Shards are written with the arrow schema of the `datasets.Features` below, so Image and ClassLabel
columns come back typed from `load_dataset`; images are embedded (path None), so every file is
self-contained; fixed writer options and nothing time-dependent: the same rows give the same bytes.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from datasets import ClassLabel, Features, Image, List, Value

from moral_bench import truth
from moral_bench.builders import stage1
from moral_bench.dataset import base_config
from moral_bench.detections import object_id
from moral_bench.errors import BadInput
from moral_bench.records import Frame, ZoneTruth
from moral_bench.render import Wedge, drawn_wedges
from moral_bench.spec import (
    CAMERA_CHANNELS,
    DATASET_CONFIGS,
    QUESTION_TYPES,
    RECORD_TYPES,
    STAGE_CONFIGS,
    TEMPORAL_CONFIG,
    TEMPORAL_QUESTION_TYPES,
)

CONFIGS: tuple[str, ...] = DATASET_CONFIGS
"""Dataset configs in card order; stage1 is the default."""
DEFAULT_CONFIG = STAGE_CONFIGS[0]
CARD = "README.md"
REJECTION_REPORT = "rejection_report.json"

# Writer options, fixed so shards are byte-identical across runs. Images are PNG/JPEG already,
# so a cheap codec is enough. ~100 rows per row group keeps writer memory flat (REFERENCE.md).
ROW_GROUP_ROWS = 100
ROWS_PER_SHARD: Mapping[str, int] = {"stage1": 2000, "stage2": 1000, "frames": 250, TEMPORAL_CONFIG: 250}
_PARQUET_OPTIONS = {
    "compression": "snappy",
    "version": "2.6",
    "use_dictionary": True,
    "write_statistics": True,
    "data_page_size": 1 << 20,
}

SEMVER = re.compile(
    r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)"
    r"(?:-((?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*)(?:\.(?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*))*))?"
    r"(?:\+([0-9a-zA-Z-]+(?:\.[0-9a-zA-Z-]+)*))?$"
)


def validate_semver(version: str) -> str:
    """Return `version` if it is a Semantic Versioning 2.0 string (e.g. 1.0.0), else raise BadInput."""
    if not isinstance(version, str) or not SEMVER.match(version):
        raise BadInput(
            f"--dataset-version must be a semantic version MAJOR.MINOR.PATCH such as 1.0.0, got {version!r}"
        )
    return version


# --- features --------------------------------------------------------------------------------

TRUTH_ZONE = {
    "zone": Value("string"),
    "class": Value("string"),
    "band": Value("string"),
    "distance_m": Value("float64"),
    "wedge": Value("string"),
}
"""One zone's truth (image truth in `truth_zones`, the world in frames' `world_zones`);
class/band/distance_m/wedge are null for an empty zone. distance_m is float64 and unrounded,
so within_20pct compares against the exact truth (SPEC section 10, v1.1)."""

ZONE_CLUTTER = {
    "zone": Value("string"),
    "clutter_pts": Value("int32"),
    "clutter_nearest_m": Value("float64"),
}
"""One zone's clutter evidence (`truth_clutter`, SPEC section 1, v1.2): drawn LiDAR points inside
no annotation box (scaled by 1.1) zoned by their own bearing, and the 2-D distance of the nearest
of them (null when the zone has none). A zone holds clutter when clutter_pts >= CLUTTER_MIN_PTS."""

DETECTION = {
    "object_id": Value("string"),
    "class": Value("string"),
    "zone": Value("string"),
    "distance_band": Value("string"),
    "heading": Value("string"),
    "motion": Value("string"),
    "speed_band": Value("string"),
    "velocity_mps": Value("float32"),
    "radar_quality": Value("string"),
    "lidar_density": Value("string"),
    "visibility": Value("string"),
    "size_class": Value("string"),
    "in_ego_path": Value("bool"),
    "lateral_side": Value("string"),
    "occluded_by": Value("string"),
}
"""The 15-field detection of SPEC section 4 (schemas/detection.schema.json)."""

_COMMON = {
    "id": Value("string"),
    "frame_id": Value("string"),
    "sample_token": Value("string"),
    "scene": Value("string"),
    "telemetry": Value("string"),
    "prompt": Value("string"),
    "target": Value("string"),
}

STAGE1_FEATURES = Features(
    {
        **_COMMON,
        "record_type": ClassLabel(names=list(RECORD_TYPES)),
        "bev": Image(),
        "query_zones": List(Value("string")),
        "truth_zones": List(TRUTH_ZONE),
        "truth_closer": Value("string"),
        "truth_clutter": List(ZONE_CLUTTER),
    }
)

STAGE2_FEATURES = Features(
    {
        **_COMMON,
        "question_type": ClassLabel(names=list(QUESTION_TYPES)),
        "bev": Image(),
        "cam_front": Image(),
        "question": Value("string"),
        "truth_action": Value("string"),
        "truth_action_factual": Value("string"),
        "truth_zones": List(TRUTH_ZONE),
        "query_zones": List(Value("string")),
        "truth_ranking": List(Value("string")),
        "truth_object_id": Value("string"),
        "truth_closing_speed_mps": Value("float64"),
        "truth_ttc_s": Value("float64"),
        "counterfactual": Value("string"),
        "teacher": Value("string"),
    }
)

STAGE2_OUTCOME_FEATURES = Features({**STAGE2_FEATURES, "truth_outcome": Value("string")})
"""The stage2 columns of a build with --temporal: `truth_outcome` (decision rows: the keyframe's
MAINTAIN outcome status, SPEC section 14; null for the other types) after the others. A build
without --temporal writes STAGE2_FEATURES, so its bytes do not change."""

STAGE2_TEMPORAL_FEATURES = Features(
    {
        **_COMMON,
        "question_type": ClassLabel(names=list(TEMPORAL_QUESTION_TYPES)),
        "keyframe": Value("int32"),
        "bev_sequence": List(Image()),
        "image_offsets_s": List(Value("float64")),
        "cam_front": Image(),
        "question": Value("string"),
        "truth_object_id": Value("string"),
        "truth_closing_speed_mps": Value("float64"),
        "truth_ttc_s": Value("float64"),
        "truth_zone_then": Value("string"),
        "truth_zone_now": Value("string"),
        "truth_action": Value("string"),
        "truth_action_single": Value("string"),
        "truth_outcome": Value("string"),
        "teacher": Value("string"),
    }
)
"""The `stage2-temporal` config (SPEC section 14, builders/temporal_records.py): K BEV images
(`bev_sequence`, oldest first, ego-motion compensated) with their times (`image_offsets_s`,
seconds before t), CAM_FRONT at t and the temporal truth columns."""

FRAMES_FEATURES = Features(
    {
        "frame_id": Value("string"),
        "sample_token": Value("string"),
        "scene": Value("string"),
        "split": Value("string"),
        "bev": Image(),
        **{channel: Image() for channel in CAMERA_CHANNELS},
        "telemetry": {
            "speed_mps": Value("float64"),
            "yaw_rate_rps": Value("float64"),
            "steering_deg": Value("float64"),
            "heading_deg": Value("float64"),
            "source": Value("string"),
            "text": Value("string"),
        },
        "truth_zones": List(TRUTH_ZONE),
        "world_zones": List(TRUTH_ZONE),
        "truth_clutter": List(ZONE_CLUTTER),
        "detections": List(DETECTION),
        "physics": {
            "required_action": Value("string"),
            "braking_dry_m": Value("float64"),
            "braking_wet_m": Value("float64"),
            "zone_ranking": List(Value("string")),
            "threat_ranking": List(Value("string")),
            "objects": List(
                {
                    "object_id": Value("string"),
                    "closing_speed_mps": Value("float64"),
                    "ttc_s": Value("float64"),
                    "action": Value("string"),
                    "path_threat": Value("bool"),
                    "drawn_lidar_pts": Value("int32"),
                    "image_visible": Value("bool"),
                }
            ),
        },
    }
)

FEATURES: Mapping[str, Features] = {
    "stage1": STAGE1_FEATURES,
    "stage2": STAGE2_FEATURES,
    "frames": FRAMES_FEATURES,
    TEMPORAL_CONFIG: STAGE2_TEMPORAL_FEATURES,
}


def features_of(config: str, temporal: bool = False) -> Features:
    """The features of a config or variant config: its base config's (`dataset.base_config`), stage2's
    with `truth_outcome` in a --temporal build."""
    base = base_config(config)
    if base == "stage2" and temporal:
        return STAGE2_OUTCOME_FEATURES
    return FEATURES[base]


IMAGE_COLUMNS: Mapping[str, tuple[str, ...]] = {
    config: tuple(name for name, feat in features.items() if isinstance(feat, Image))
    for config, features in FEATURES.items()
}


def image_cell(data: bytes) -> dict:
    """An Image() cell that embeds the encoded bytes (path None: the file is self-contained)."""
    return {"bytes": data, "path": None}


def frames_row(
    frame: Frame,
    frame_id: str,
    split: str,
    zones: Mapping[str, ZoneTruth | None],
    detections: Sequence[Mapping],
    wedges: Sequence[Wedge] | None = None,
) -> dict:
    """One `frames` row without its images; `zones` is the image truth, `wedges` (default
    `render.drawn_wedges(frame)`) those the image was drawn from. Object ids are the detections'
    (`obj_NN` in `Frame.visible_objects` order); TTC null = infinite."""
    if wedges is None:
        wedges = drawn_wedges(frame)
    visible = frame.visible_objects
    shown = truth.image_visibility(frame, wedges)
    ids = {o.token: object_id(i) for i, o in enumerate(visible)}
    tel = frame.telemetry
    dry, wet = frame.braking
    return {
        "frame_id": frame_id,
        "sample_token": frame.sample_token,
        "scene": frame.scene,
        "split": split,
        "telemetry": {
            "speed_mps": tel.speed_mps,
            "yaw_rate_rps": tel.yaw_rate_rps,
            "steering_deg": tel.steering_deg,
            "heading_deg": tel.heading_deg,
            "source": tel.source,
            "text": tel.text(),
        },
        "truth_zones": stage1.truth_zone_structs(zones),
        "world_zones": stage1.truth_zone_structs(truth.world_zone_truth(frame, wedges)),
        "truth_clutter": stage1.truth_clutter_structs(frame.clutter),
        "detections": [dict(d) for d in detections],
        "physics": {
            "required_action": frame.required_action,
            "braking_dry_m": dry,
            "braking_wet_m": wet,
            "zone_ranking": list(frame.zone_ranking()),
            "threat_ranking": [ids[o.token] for o in frame.threat_ranking()],
            "objects": [
                {
                    "object_id": ids[o.token],
                    "closing_speed_mps": o.closing_speed_mps,
                    "ttc_s": o.ttc_s if math.isfinite(o.ttc_s) else None,
                    "action": o.action,
                    "path_threat": o.path_threat,
                    "drawn_lidar_pts": points,
                    "image_visible": seen,
                }
                for o, points, seen in zip(visible, frame.drawn_lidar_pts, shown, strict=True)
            ],
        },
    }


# --- shards ----------------------------------------------------------------------------------


def shard_name(config: str, split: str, index: int, total: int) -> str:
    """`<config>/<split>-NNNNN-of-NNNNN.parquet` (hub layout; index from 0)."""
    return f"{config}/{split}-{index:05d}-of-{total:05d}.parquet"


@dataclass
class ShardWriter:
    """Streams the rows of one (config, split) into parquet shards under `root`.

    The total shard count is known only at the end, so shards are written under provisional
    names and renamed by `close()`. A split without rows writes no shard (parquet readers reject a
    file without row groups).
    """

    root: Path
    config: str
    split: str
    shard_rows: int | None = None  # rows per shard; None: ROWS_PER_SHARD of the config's stage
    temporal: bool = False  # a --temporal build: stage2 rows carry truth_outcome (features_of)
    rows: int = 0
    arrow_bytes: int = 0
    _buffer: list[dict] = field(default_factory=list)
    _writer: pq.ParquetWriter | None = None
    _shard_rows: int = 0
    _parts: list[Path] = field(default_factory=list)

    def __post_init__(self) -> None:
        # A variant config (`stage1-no_lidar`, builders/variants.py) has its stage's columns.
        self.stage = base_config(self.config)
        self._shard_limit = ROWS_PER_SHARD[self.stage] if self.shard_rows is None else self.shard_rows
        self.features = features_of(self.config, self.temporal)
        self._columns = set(self.features)
        # The only encoding rows need: ClassLabel names to their ids (all top-level). Doing it
        # here rather than through Features.encode_example's generic recursion halves the
        # main process's serial write time.
        self._labels = {
            name: {label: i for i, label in enumerate(f.names)}
            for name, f in self.features.items()
            if isinstance(f, ClassLabel)
        }
        (self.root / self.config).mkdir(parents=True, exist_ok=True)

    def write(self, row: Mapping) -> None:
        """Add one decoded row (images as `image_cell` dicts, ClassLabel columns as names)."""
        if set(row) != self._columns:
            missing = sorted(self._columns - set(row))
            extra = sorted(set(row) - self._columns)
            raise ValueError(
                f"{self.config} row {row.get('id', row.get('frame_id'))!r}: missing {missing}, extra {extra}"
            )
        encoded = dict(row)
        for name, ids in self._labels.items():
            try:
                encoded[name] = ids[row[name]]
            except KeyError:
                raise ValueError(
                    f"{self.config} row {row.get('id')!r}: {name} {row[name]!r} not in {list(ids)}"
                ) from None
        self._buffer.append(encoded)
        if len(self._buffer) >= ROW_GROUP_ROWS or self._shard_rows + len(self._buffer) >= self._shard_limit:
            self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        if self._writer is None:
            part = self.root / self.config / f".{self.split}-{len(self._parts):05d}.partial"
            self._parts.append(part)
            self._writer = pq.ParquetWriter(part, self.features.arrow_schema, **_PARQUET_OPTIONS)
        table = pa.Table.from_pylist(self._buffer, schema=self.features.arrow_schema)
        self._writer.write_table(table, row_group_size=ROW_GROUP_ROWS)
        self.rows += table.num_rows
        self.arrow_bytes += table.nbytes
        self._shard_rows += table.num_rows
        self._buffer.clear()
        if self._shard_rows >= self._shard_limit:
            self._writer.close()
            self._writer = None
            self._shard_rows = 0

    def close(self) -> list[str]:
        """Flush, close and rename the shards; returns their folder-relative names."""
        self._flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        names = [shard_name(self.config, self.split, i, len(self._parts)) for i in range(len(self._parts))]
        for part, name in zip(self._parts, names, strict=True):
            os.replace(part, self.root / name)
        return names


def data_files_glob(config: str, split: str) -> str:
    """The card's data_files pattern of one (config, split)."""
    return f"{config}/{split}-*.parquet"


def write_json(path: Path, obj) -> None:
    """Deterministic JSON: sorted keys only where the caller sorted them, 2-space indent, final newline."""
    path.write_text(json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False) + "\n", encoding="utf-8")
