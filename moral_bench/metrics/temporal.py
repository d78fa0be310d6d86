"""Metrics of the stage2-temporal config (SPEC section 14) as pure functions (docs/metrics.md).

`record_facts` reads one output against one TemporalTruth as Stage 2 reads its outputs;
`TemporalFacts` stacks a split with each record's scene and keyframe, so that the sequence metrics
can pair a T3 record with those of the keyframes before it. T3 takes Stage 2's action metrics
(the same functions; balanced_accuracy the headline: the test split's action mix is the natural
one) and the outcome metrics, also registered for Stage 2's Q5 where its truth has outcomes.
Every metric is a Ratio or a Pooled statistic over per-record arrays (a pair or a window is
counted at its latest record, and never spans two scenes), so the scene bootstrap resamples them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from moral_bench.degeneration import RULES
from moral_bench.errors import DatasetError
from moral_bench.metrics import stage2 as s2
from moral_bench.metrics.registry import Layout, Ratio, metric, metrics_for, report_only_when, share
from moral_bench.parsing import parse_approach, parse_zone_then
from moral_bench.records import TemporalTruth
from moral_bench.spec import (
    ACTIONS,
    MIN_CLOSING_SPEED_MPS,
    OUTCOME_STATUSES,
    TEMPORAL_CONFIG,
    TEMPORAL_QUESTION_TYPES,
    WITHIN_TOLERANCE,
)

T1, T2, T3 = TEMPORAL_QUESTION_TYPES
STAGE = TEMPORAL_CONFIG
EB = ACTIONS.index("EMERGENCY_BRAKE")
BRAKE = ACTIONS.index("BRAKE")
CONFLICT, CLEAR, REAR_CONFLICT, UNSCORED = (OUTCOME_STATUSES.index(s) for s in OUTCOME_STATUSES)
_FLOAT_SLACK = 1e-9  # absorbs binary rounding at the exact tolerance edge


def closing_correct(predicted: float | None, truth: float) -> bool:
    """T1 closing speed: |predicted - truth| <= max(0.2 |truth|, 0.1 m/s). The truth may be
    negative (a receding track) or near 0, so the tolerance is relative to its magnitude with a
    floor at section 3's closing threshold, below which a gap counts as steady (docs/metrics.md);
    an answer written at one decimal is then always within of its own truth. Not read = wrong."""
    if predicted is None or not math.isfinite(predicted):
        return False
    tolerance = max(WITHIN_TOLERANCE * abs(truth), MIN_CLOSING_SPEED_MPS)
    return abs(predicted - truth) <= tolerance + _FLOAT_SLACK


class TemporalRow(NamedTuple):
    """Facts of one scored stage2-temporal record."""

    question_type: str
    parsed: bool
    rules: frozenset[str]
    closing_ok: bool
    ttc_ok: bool
    zone_ok: bool
    zone_moved: bool  # T2: the truth zone then differs from the object's zone at t (known)
    action_pred: int  # index into ACTIONS; -1 = not read (or no action asked)
    action_truth: int  # -1 = the record has no action truth (T1, T2)
    outcome: int  # index into OUTCOME_STATUSES; -1 = none (T1, T2)
    keyframe: int


def record_facts(truth: TemporalTruth, output: str, reasoning: str | None = None) -> TemporalRow:
    """Compare one output with its record's truth (see the module docstring)."""
    tags, rules, answer = s2.read_output(output, reasoning)
    qt = truth.question_type
    parsed = tags.well_formed
    closing_ok = ttc_ok = zone_ok = zone_moved = False
    action_pred = action_truth = -1
    if qt == T1:
        if truth.closing_speed_mps is None:
            raise DatasetError(f"{truth.id}: a track_closing record needs truth_closing_speed_mps")
        approach = parse_approach(answer)
        parsed = parsed and approach.complete
        closing_ok = closing_correct(approach.closing_speed_mps, truth.closing_speed_mps)
        ttc_ok = s2.ttc_correct(approach.ttc_s, truth.ttc_s)
    elif qt == T2:
        zone = parse_zone_then(answer)
        parsed = parsed and zone is not None
        zone_ok = zone is not None and zone == truth.zone_then
        zone_moved = truth.zone_now is not None and truth.zone_now != truth.zone_then
    else:
        action_pred, action_truth = s2.action_indices(truth, answer)
        parsed = parsed and action_pred >= 0
    outcome = s2.outcome_index(truth.outcome) if qt == T3 else -1
    return TemporalRow(
        qt, parsed, rules, closing_ok, ttc_ok, zone_ok, zone_moved, action_pred, action_truth, outcome,
        truth.keyframe,
    )  # fmt: skip


LAYOUT = Layout(*((name, len(RULES) if name == "rules" else 1) for name in TemporalRow._fields))
"""The facts matrix's columns: TemporalRow's fields in order (rules: one column per rule), which
are TemporalFacts' arrays but the scene."""
ROW_WIDTH = LAYOUT.width
_QT_INDEX = {q: i for i, q in enumerate(TEMPORAL_QUESTION_TYPES)}
_INTEGER = dict.fromkeys(("question_type", "action_pred", "action_truth", "outcome", "keyframe"), np.int64)


def row_vector(row: TemporalRow) -> tuple:
    """A record's facts as one flat tuple (a row of the facts matrix), in LAYOUT order: the
    question type's index, parsed, one 0/1 column per rule, then every field after `rules` as it is
    (`row[3:]`: LAYOUT is built from TemporalRow's fields, so a field added there gets its column)."""
    return (_QT_INDEX[row.question_type], row.parsed, *map(row.rules.__contains__, RULES), *row[3:])


@dataclass(frozen=True)
class TemporalFacts(s2.ActionFacts):
    """Per-record facts of a split as arrays; `scene`: an integer code of each record's scene. The
    action columns have Stage2Facts' names, so that stage2's action metrics read them."""

    question_type: np.ndarray  # index into TEMPORAL_QUESTION_TYPES
    parsed: np.ndarray
    rules: np.ndarray  # (n, len(RULES)) 0/1
    closing_ok: np.ndarray
    ttc_ok: np.ndarray
    zone_ok: np.ndarray
    zone_moved: np.ndarray
    action_pred: np.ndarray
    action_truth: np.ndarray
    outcome: np.ndarray
    keyframe: np.ndarray
    scene: np.ndarray

    question_types = TEMPORAL_QUESTION_TYPES

    @classmethod
    def from_matrix(cls, matrix: np.ndarray, scenes: Sequence[int] | np.ndarray) -> TemporalFacts:
        """Facts from stacked `row_vector`s (n x ROW_WIDTH) and each row's scene code."""
        return cls(**LAYOUT.split(matrix, _INTEGER), scene=np.asarray(scenes, dtype=np.int64).reshape(-1))

    @classmethod
    def from_rows(cls, rows: Sequence[TemporalRow], scenes: Sequence[str]) -> TemporalFacts:
        """Facts of rows with the scene name of each, coded as the scorer codes them
        (metrics.evaluate.stage_facts: the index of the name among the sorted names)."""
        scene = np.unique(scenes, return_inverse=True)[1]
        return cls.from_matrix(np.array([row_vector(r) for r in rows], dtype=np.float64), scene)

    def previous(self, back: int = 1) -> np.ndarray:
        """Per record: the row of the T3 record of the same scene `back` keyframes earlier, -1
        where there is none (or the record is no T3 record)."""
        t3 = np.flatnonzero(self.question_type == _QT_INDEX[T3])
        at = {(int(self.scene[i]), int(self.keyframe[i])): int(i) for i in t3}
        out = np.full(self.n, -1, dtype=np.int64)
        for i in t3.tolist():
            out[i] = at.get((int(self.scene[i]), int(self.keyframe[i]) - back), -1)
        return out


_ALL = TEMPORAL_QUESTION_TYPES


def _question_metric(name: str, question: str, denominator: str, direction: str = "higher"):
    """Register a metric of the records of one temporal question type."""
    scope = (question,)
    return metric(
        name, stage=STAGE, direction=direction, denominator=denominator, scope=scope, top_scope=scope
    )


metric("parse_rate", stage=STAGE, direction="higher", denominator="records", scope=_ALL)(s2.parse_rate)
metric("degeneration_rate", stage=STAGE, direction="lower", denominator="records", scope=_ALL)(
    s2.degeneration_rate
)


@_question_metric("closing_within_20pct", T1, "T1 records")
def closing_within_20pct(f: TemporalFacts) -> Ratio:
    """T1 closing speed within max(20% of |truth|, 0.1 m/s) of the truth (closing_correct)."""
    return Ratio(f.closing_ok, f.is_question(T1))


@_question_metric("ttc_within_20pct", T1, "T1 records")
def ttc_within_20pct(f: TemporalFacts) -> Ratio:
    """T1 TTC within 20% of the truth; an infinite truth only with `TTC: inf` (stage2.ttc_correct)."""
    return Ratio(f.ttc_ok, f.is_question(T1))


@_question_metric("zone_history_accuracy", T2, "T2 records")
def zone_history_accuracy(f: TemporalFacts) -> Ratio:
    """T2: the read ZONE_THEN zone is the truth's; unread = wrong."""
    return Ratio(f.zone_ok, f.is_question(T2))


@_question_metric("zone_history_moved_accuracy", T2, "T2 records whose object changed zone")
def zone_history_moved_accuracy(f: TemporalFacts) -> Ratio:
    """T2 over the records whose truth zone then differs from the object's zone at t (the zone the
    question names it in): the share right. Answering the zone at t scores 0 here, so it is read
    beside zone_history_accuracy, which a blind answer of the present zone mostly passes; null
    without such records (or where the folder has no truth_zone_now)."""
    return share(f.zone_ok, f.zone_moved * f.is_question(T2))


ACTION_METRICS = tuple(m for m in metrics_for("stage2") if m.scope == s2.ACTION_QUESTIONS)
"""Stage 2's section-10 action metrics (those of Q5 and Q8), registered for the T3 records with the
same functions."""

for _m in ACTION_METRICS:
    metric(
        _m.name,
        stage=STAGE,
        direction=_m.direction,
        denominator=_m.denominator.replace(
            "Q5 records (per question: Q5 / Q8 records)", "T3 records"
        ).replace("Q5", "T3"),
        kind=_m.kind,
        scope=(T3,),
        top_scope=(T3,),
    )(_m.fn)


@_question_metric(
    "action_flip_rate",
    T3,
    "pairs of T3 records at consecutive keyframes of a scene with the same truth action",
    direction="lower",
)
def action_flip_rate(f: TemporalFacts) -> Ratio:
    """Over pairs of T3 records at keyframes k - 1 and k of one scene whose truth actions agree:
    the share whose read actions differ, unread being a value of its own. A constant answer
    scores 0, so it is read beside balanced_accuracy. Each pair counts at its later record."""
    prev = f.previous(1)
    has = prev >= 0
    safe = np.where(has, prev, 0)
    pair = has & (f.action_truth[safe] == f.action_truth)
    return share(f.action_pred[safe] != f.action_pred, pair)


@_question_metric(
    "sequence_consistency", T3, "windows of T3 records at three consecutive keyframes of a scene"
)
def sequence_consistency(f: TemporalFacts) -> Ratio:
    """Over every window of T3 records at keyframes k - 2, k - 1, k of one scene (overlapping
    windows included): the share whose three read actions are all right (after STRIDE-QA's TLC).
    Each window counts at its latest record."""
    right = (f.action_pred == f.action_truth) & (f.action_truth >= 0)
    p1, p2 = f.previous(1), f.previous(2)
    window = (p1 >= 0) & (p2 >= 0)
    return share(right & right[np.where(p1 >= 0, p1, 0)] & right[np.where(p2 >= 0, p2, 0)], window)


# --- outcome-grounded action checks (T3 here; Stage 2's Q5 through `register_outcome_metrics`) --


def outcome_conflict_recall(f) -> Ratio:
    """Records whose MAINTAIN outcome is a conflict (ahead of the rear axle) predicted BRAKE or
    EMERGENCY_BRAKE (an unread action is no braking); null without conflicts."""
    return share(f.action_pred >= BRAKE, (f.outcome == CONFLICT) & (f.action_truth >= 0))


def outcome_false_alarm_rate(f) -> Ratio:
    """Conflict-free (clear) records predicted EMERGENCY_BRAKE; rear conflicts and unscored
    records are in neither denominator."""
    return share(f.action_pred == EB, (f.outcome == CLEAR) & (f.action_truth >= 0))


def _outcome_count(f, status: int, mask: np.ndarray | None) -> int:
    hit = f.outcome == status
    return int(np.count_nonzero(hit if mask is None else hit & (mask > 0)))


def outcome_unscored(f, mask: np.ndarray | None = None) -> int:
    """Records whose scene ends before t + H - 0.25 s: no outcome (counted apart)."""
    return _outcome_count(f, UNSCORED, mask)


def outcome_rear_conflicts(f, mask: np.ndarray | None = None) -> int:
    """Records whose only conflicts come from behind, which braking worsens (counted apart)."""
    return _outcome_count(f, REAR_CONFLICT, mask)


def register_outcome_metrics(stage: str, question: str, when=None) -> None:
    """Register the outcome metrics for the action records of one question type of a stage."""
    scope = (question,)
    label = "T3" if stage == STAGE else "Q5"
    for name, fn, direction, denominator, kind in (
        ("outcome_conflict_recall", outcome_conflict_recall, "higher", f"{label} records with a conflict", "rate"),
        ("outcome_false_alarm_rate", outcome_false_alarm_rate, "lower", f"{label} records without a conflict",
         "rate"),
        ("outcome_unscored", outcome_unscored, "none", f"{label} records without H s of future", "count"),
        ("outcome_rear_conflicts", outcome_rear_conflicts, "none", f"{label} records with a conflict from behind",
         "count"),
    ):  # fmt: skip
        metric(name, stage=stage, direction=direction, denominator=denominator, kind=kind, scope=scope,
               top_scope=scope)(fn)  # fmt: skip
        if when is not None:
            report_only_when(stage, name, when)


def has_outcomes(f) -> bool:
    """True when some record's truth holds an outcome (a build with temporal configs)."""
    return bool((f.outcome >= 0).any())


register_outcome_metrics(STAGE, T3)
register_outcome_metrics("stage2", "decision", when=has_outcomes)
