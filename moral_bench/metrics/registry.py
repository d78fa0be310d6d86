"""The metric registry: every SPEC section 10 metric with its direction and denominator.

A metric is a pure function of a stage's per-record facts (moral_bench.metrics.stage1 /
stage2) returning a `Ratio` of per-record numerators and denominators (value = sum(num) /
sum(den); None when the denominator is 0, never a silent 0), a dict of Ratios, or a
count matrix. Ratios make every metric resampleable by the bootstrap and restrictable to
a question type by masking."""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from moral_bench.spec import QUESTION_TYPES, RECORD_TYPES, TEMPORAL_CONFIG, TEMPORAL_QUESTION_TYPES

DIRECTIONS: tuple[str, ...] = ("higher", "lower", "zero", "none")
"""higher / lower is better; zero: closer to 0 is better (signed errors); none: descriptive."""
KINDS: tuple[str, ...] = (
    "rate",
    "mean",
    "by_band",
    "by_action",
    "pooled",
    "matrix",
    "distinct",
    "gate",
    "count",
)
"""rate/mean: a Ratio; by_band / by_action: {band or action: Ratio}; pooled: a Pooled statistic
of summed counts (Matthews correlation, balanced accuracy); matrix: a count matrix (no interval);
distinct: a Distinct; gate: a Ratio reported as "pass"/"fail" against a threshold; count: a
number of records (no interval), e.g. outcome_unscored."""
STAGE_TYPES: dict[str, tuple[str, ...]] = {
    "stage1": RECORD_TYPES,
    "stage2": QUESTION_TYPES,
    TEMPORAL_CONFIG: TEMPORAL_QUESTION_TYPES,
}
"""The record or question types of each scored stage (the temporal config, SPEC section 14, is a
stage of its own: its metrics and question types are not stage2's)."""
PART_KINDS: tuple[str, ...] = ("by_band", "by_action")
"""Kinds whose value is a dict of Ratios, one per part."""


@dataclass(frozen=True)
class Ratio:
    """A metric as per-record numerators and denominators (float64 arrays of one length)."""

    num: np.ndarray
    den: np.ndarray

    def value(self) -> float | None:
        den = float(self.den.sum())
        return float(self.num.sum()) / den if den > 0 else None

    def masked(self, mask: np.ndarray) -> Ratio:
        return Ratio(self.num * mask, self.den * mask)

    @property
    def denominator(self) -> int:
        return int(round(float(self.den.sum()))) if self.den.size else 0


def share(hit: np.ndarray, among: np.ndarray) -> Ratio:
    """The records of the mask `among` (boolean or 0/1) that are `hit` too, as a Ratio of 0/1 floats."""
    among = np.asarray(among, dtype=bool)
    return Ratio(np.logical_and(among, hit).astype(np.float64), among.astype(np.float64))


class Layout:
    """Named column blocks of a facts matrix, in order: `Layout(("tp", 1), ("band_tp", 6), ...)`.

    The scorer fills one flat row per record; `split` turns the matrix back into the facts'
    named arrays (width-1 blocks as vectors, wider ones as (n, width) matrices), so no column
    offset is written by hand anywhere."""

    def __init__(self, *blocks: tuple[str, int]):
        self.blocks = blocks
        self.width = sum(w for _, w in blocks)

    def split(self, matrix: np.ndarray, integer: dict[str, type] | None = None) -> dict[str, np.ndarray]:
        """The named blocks of a matrix of rows (any shape of n x width numbers), those named in
        `integer` cast to its dtype."""
        matrix = np.asarray(matrix, dtype=np.float64).reshape(-1, self.width)
        out, start = {}, 0
        for name, w in self.blocks:
            out[name] = matrix[:, start] if w == 1 else matrix[:, start : start + w]
            start += w
        for name, dtype in (integer or {}).items():
            out[name] = out[name].astype(dtype)
        return out


def matthews(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray, tn: np.ndarray) -> np.ndarray:
    """Matthews correlation of summed decision counts (arrays of sums, e.g. one per resample):
    (TP TN - FP FN) / sqrt((TP+FP)(TP+FN)(TN+FP)(TN+FN)), 0 where any factor is 0 (SPEC section
    10, v1.2: a reader calling every zone occupied scores 0); NaN where there is no decision."""
    tp, fp, fn, tn = (np.asarray(a, dtype=np.float64) for a in (tp, fp, fn, tn))
    product = (tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)
    with np.errstate(invalid="ignore", divide="ignore"):
        value = np.where(product > 0, (tp * tn - fp * fn) / np.sqrt(product), 0.0)
    return np.where(tp + fp + fn + tn > 0, value, np.nan)


def class_mean(*pairs: np.ndarray) -> np.ndarray:
    """Balanced accuracy of summed per-class counts (correct_1, total_1, correct_2, total_2, ...):
    the mean recall over the classes present (total > 0); NaN where none is."""
    correct = np.stack([np.asarray(a, dtype=np.float64) for a in pairs[0::2]])
    total = np.stack([np.asarray(a, dtype=np.float64) for a in pairs[1::2]])
    present = total > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = np.where(present, correct / np.where(present, total, 1.0), 0.0)
        return np.where(present.any(axis=0), recall.sum(axis=0) / present.sum(axis=0), np.nan)


COMBINERS: dict[str, Callable[..., np.ndarray]] = {"mcc": matthews, "class_mean": class_mean}
"""Statistics of summed counts by name: a Pooled metric names its combiner, so that a results
file's per-cluster sums alone are enough to recompute it on any resample (moral_bench.compare)."""


@dataclass(frozen=True)
class Pooled:
    """A statistic of pooled per-record counts: value = COMBINERS[combiner](*sums of `counts`).

    Unlike a Ratio it is not a sum over records divided by another, but it is still a function of
    summed counts, so the bootstrap resamples it the same way: sum each count per cluster, draw
    clusters, combine the drawn sums."""

    combiner: str
    counts: tuple[np.ndarray, ...]
    labels: tuple[str, ...] = ()  # class_mean: the class of each (correct, total) pair

    def present(self) -> list[str]:
        """class_mean: the classes the value averages over (those with a total > 0)."""
        return [label for label, total in zip(self.labels, self.counts[1::2], strict=True) if total.sum() > 0]

    def value(self) -> float | None:
        v = float(COMBINERS[self.combiner](*(np.array([c.sum()]) for c in self.counts))[0])
        return None if np.isnan(v) else v

    def masked(self, mask: np.ndarray) -> Pooled:
        return Pooled(self.combiner, tuple(c * mask for c in self.counts), self.labels)


@dataclass(frozen=True)
class Distinct:
    """Distinct values among records: value = number of distinct groups / records."""

    groups: np.ndarray  # int group id per record

    def value(self) -> float | None:
        n = self.groups.size
        return float(np.unique(self.groups).size) / n if n else None


@dataclass(frozen=True)
class Metric:
    """One registered metric.

    `scope`: the record types (Stage 1: scan, verify, compare) or question types (Stage 2)
    the metric is defined on; its function gives every other record a zero denominator, and
    Stage 2's per_question block reports it for these types only (None = all types).
    `top_scope`: Stage-2 question types the top-level value is computed over when that is
    narrower than `scope` (action metrics: Q5 at top level, Q5 and Q8 per question; None =
    the whole scope)."""

    name: str
    stage: str
    direction: str
    denominator: str
    kind: str
    fn: Callable
    scope: tuple[str, ...] | None = None
    top_scope: tuple[str, ...] | None = None
    per_question: bool = True
    # None: always reported; else reported only for facts where it returns True (stage2's outcome
    # metrics exist only where the truth holds outcomes, so single-frame results stay as they were)
    when: Callable | None = None

    def __call__(self, facts):
        return self.fn(facts)


REGISTRY: dict[tuple[str, str], Metric] = {}


def metric(
    name: str,
    *,
    stage: str,
    direction: str,
    denominator: str,
    kind: str = "rate",
    scope: tuple[str, ...] | None = None,
    top_scope: tuple[str, ...] | None = None,
    per_question: bool = True,
):
    """Register a metric function under a SPEC name; refuses duplicates and bad arguments."""
    if stage not in STAGE_TYPES:
        raise ValueError(f"metric {name!r}: stage must be one of {', '.join(STAGE_TYPES)}, got {stage!r}")
    if direction not in DIRECTIONS:
        raise ValueError(f"metric {name!r}: direction must be one of {DIRECTIONS}, got {direction!r}")
    if kind not in KINDS:
        raise ValueError(f"metric {name!r}: kind must be one of {KINDS}, got {kind!r}")
    types = STAGE_TYPES[stage]
    for label, given in (("scope", scope), ("top_scope", top_scope)):
        unknown = sorted(set(given or ()) - set(types))
        if unknown:
            raise ValueError(
                f"metric {name!r}: {label} names unknown {stage} types {unknown}; known: {types}"
            )

    def register(fn: Callable) -> Callable:
        key = (stage, name)
        if key in REGISTRY:
            raise ValueError(f"metric {name!r} is already registered for {stage}")
        REGISTRY[key] = Metric(name, stage, direction, denominator, kind, fn, scope, top_scope, per_question)
        return fn

    return register


def report_only_when(stage: str, name: str, when: Callable) -> None:
    """Make a registered metric reported only for facts where `when(facts)` is True."""
    REGISTRY[(stage, name)] = dataclasses.replace(REGISTRY[(stage, name)], when=when)


def get_metric(stage: str, name: str) -> Metric:
    """A registered metric; KeyError naming near matches when the name is unknown."""
    try:
        return REGISTRY[(stage, name)]
    except KeyError:
        names = [n for s, n in REGISTRY if s == stage]
        near = difflib.get_close_matches(name, names, n=3)
        hint = f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(names)}"
        raise KeyError(f"no {stage} metric named {name!r}{hint}") from None


def metrics_for(stage: str, facts=None) -> list[Metric]:
    """The metrics of a stage in registration (= results) order; with `facts`, only those reported
    for them (a metric whose `when` says no is left out)."""
    return [
        m
        for (s, _), m in REGISTRY.items()
        if s == stage and (facts is None or m.when is None or m.when(facts))
    ]
