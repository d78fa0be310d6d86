"""The metric registry: every SPEC section 10 metric with its direction and denominator.

A metric is a pure function of a stage's per-record facts (moral_bench.metrics.stage1 /
stage2) returning a `Ratio` of per-record numerators and denominators (value = sum(num) /
sum(den); None when the denominator is 0, never a silent 0), a dict of Ratios, or a
count matrix. Ratios make every metric resampleable by the bootstrap and restrictable to
a question type by masking.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from moral_bench.spec import QUESTION_TYPES, RECORD_TYPES, STAGE_CONFIGS

DIRECTIONS: tuple[str, ...] = ("higher", "lower", "zero", "none")
"""higher / lower is better; zero: closer to 0 is better (signed errors); none: descriptive."""
KINDS: tuple[str, ...] = ("rate", "mean", "by_band", "matrix", "distinct", "gate")
"""rate/mean: a Ratio; by_band: {band: Ratio}; matrix: a count matrix (no interval);
distinct: a Distinct; gate: a Ratio reported as "pass"/"fail" against a threshold."""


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
    the whole scope).
    """

    name: str
    stage: str
    direction: str
    denominator: str
    kind: str
    fn: Callable
    scope: tuple[str, ...] | None = None
    top_scope: tuple[str, ...] | None = None
    per_question: bool = True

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
    if stage not in STAGE_CONFIGS:
        raise ValueError(f"metric {name!r}: stage must be stage1 or stage2, got {stage!r}")
    if direction not in DIRECTIONS:
        raise ValueError(f"metric {name!r}: direction must be one of {DIRECTIONS}, got {direction!r}")
    if kind not in KINDS:
        raise ValueError(f"metric {name!r}: kind must be one of {KINDS}, got {kind!r}")
    types = RECORD_TYPES if stage == "stage1" else QUESTION_TYPES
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


def get_metric(stage: str, name: str) -> Metric:
    """A registered metric; KeyError naming near matches when the name is unknown."""
    try:
        return REGISTRY[(stage, name)]
    except KeyError:
        names = [n for s, n in REGISTRY if s == stage]
        near = difflib.get_close_matches(name, names, n=3)
        hint = f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(names)}"
        raise KeyError(f"no {stage} metric named {name!r}{hint}") from None


def metrics_for(stage: str) -> list[Metric]:
    """The metrics of a stage in registration (= results) order."""
    return [m for (s, _), m in REGISTRY.items() if s == stage]
