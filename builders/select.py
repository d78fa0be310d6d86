"""Frame selection of SPEC section 5 (pure functions): quality score per keyframe, top K, and
scene-wise splits that read only scene names and their source split.
"""

from __future__ import annotations

import hashlib
import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from moral_bench import spec
from moral_bench.errors import BadInput
from moral_bench.records import Frame
from moral_bench.render import lidar_pixels
from moral_bench.spec import (
    BANDS,
    CLASSES,
    MIN_POINTS_PER_BAND,
    MOVING_SPEED_MPS,
    OBJECT_COUNT_RANGE,
    VALIDATION_FRACTION,
    VISIBILITY_LABELS,
    W_CLASSES,
    W_LIDAR_BANDS,
    W_MOVING,
    W_OBJECT_COUNT,
    W_VISIBILITY,
    W_WEDGE,
)

SPLITS = spec.SPLITS  # re-exported: the builder writes and lists splits in this order


def lidar_band_counts(lidar: np.ndarray) -> np.ndarray:
    """Points per distance band (BANDS order) among the points the renderer keeps (its own keep
    rule, so score and pixels agree); `lidar` is (N, >=3) ego-frame x, y, z in metres."""
    _, _, band = lidar_pixels(lidar)
    return np.bincount(band, minlength=len(BANDS)).astype(np.int64)


@dataclass(frozen=True, slots=True)
class QualityTerms:
    """The six inputs of the SPEC section 5 score, before weighting."""

    lidar_bands: int  # distinct bands with >= 20 kept points, 0..6
    classes: int  # distinct coarse classes among visible objects, 0..5
    visible_objects: int
    ego_speed_mps: float
    drawn_wedges: int
    mean_visibility_bin: float  # mean nuScenes visibility bin (1..4) over visible objects; 0 when none

    @property
    def score(self) -> float:
        lo, hi = OBJECT_COUNT_RANGE
        return (
            W_LIDAR_BANDS * self.lidar_bands / len(BANDS)
            + W_CLASSES * self.classes / len(CLASSES)
            + W_OBJECT_COUNT * float(lo <= self.visible_objects <= hi)
            + W_MOVING * float(self.ego_speed_mps > MOVING_SPEED_MPS)
            + W_WEDGE * float(self.drawn_wedges >= 1)
            + W_VISIBILITY * self.mean_visibility_bin / len(VISIBILITY_LABELS)
        )


def quality_terms(frame: Frame, drawn_wedges: int) -> QualityTerms:
    """Score inputs of one keyframe; `drawn_wedges` = len(moral_bench.render.drawn_wedges(frame))."""
    visible = frame.visible_objects
    bands = int(np.count_nonzero(lidar_band_counts(frame.lidar) >= MIN_POINTS_PER_BAND))
    mean_vis = sum(o.visibility for o in visible) / len(visible) if visible else 0.0
    return QualityTerms(
        lidar_bands=bands,
        classes=len({o.cls for o in visible}),
        visible_objects=len(visible),
        ego_speed_mps=frame.telemetry.speed_mps,
        drawn_wedges=drawn_wedges,
        mean_visibility_bin=mean_vis,
    )


def quality_score(frame: Frame, drawn_wedges: int) -> float:
    """SPEC section 5 quality score, in [0, 8]."""
    return quality_terms(frame, drawn_wedges).score


@dataclass(frozen=True, slots=True)
class Candidate:
    """One scored keyframe: `k` is its keyframe index in its scene (frame_id = f"{scene}_{k:03d}")."""

    sample_token: str
    scene: str
    k: int
    score: float

    @property
    def frame_id(self) -> str:
        return frame_id(self.scene, self.k)


def frame_id(scene: str, k: int) -> str:
    """`<scene>_<k:03d>`, k = keyframe index in the scene (docs/architecture.md)."""
    return f"{scene}_{k:03d}"


def select_top(candidates: Iterable[Candidate], k: int) -> list[Candidate]:
    """The K best candidates in rank order (score descending, ties by sample token), streamed:
    only the K best so far are held, so the candidates may come as the score pass runs."""
    if k < 1:
        raise BadInput(f"--frames must be a positive number of keyframes, got {k}")
    return heapq.nsmallest(k, candidates, key=lambda c: (-c.score, c.sample_token))


def validation_count(train_scenes: int, fraction: float = VALIDATION_FRACTION) -> int:
    """Scenes moved from train to validation: fraction x n rounded half up, at least one (none of none)."""
    if train_scenes == 0:
        return 0
    return max(1, math.floor(train_scenes * fraction + 0.5))


def _scene_key(scene: str) -> str:
    # A stable hash, not Python's salted hash(): the same scenes go to validation on every machine.
    return hashlib.sha256(scene.encode("utf-8")).hexdigest()


def assign_splits(source_splits: Mapping[str, str], fraction: float = VALIDATION_FRACTION) -> dict[str, str]:
    """{scene: split} (sorted by scene) from the source splits: val -> `test`; of the train
    scenes the `validation_count` with the smallest SHA-256 of their name -> `validation`, so the
    choice depends only on the train scene names, never on the frames kept or the seed."""
    bad = {s: v for s, v in source_splits.items() if v not in ("train", "val")}
    if bad:
        scene, value = sorted(bad.items())[0]
        raise BadInput(f"scene {scene}: source split must be 'train' or 'val', got {value!r}")
    train = sorted((s for s, v in source_splits.items() if v == "train"), key=lambda s: (_scene_key(s), s))
    validation = set(train[: validation_count(len(train), fraction)])
    out = {}
    for scene in sorted(source_splits):
        if source_splits[scene] == "val":
            out[scene] = "test"
        else:
            out[scene] = "validation" if scene in validation else "train"
    return out
