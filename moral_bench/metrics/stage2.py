"""Stage-2 (physics QA) metrics of SPEC section 10 as pure functions (docs/metrics.md).

Answer lines are read from any output, degenerate ones too (parsing.answer_text, SPEC
section 10 v1.1); parse_rate still asks for a well-formed output. An action that is not
read is wrong in action accuracy, a miss in EB recall and in its class's recall, not an EB in
phantom braking and EB precision, MAINTAIN in severity error and the reaction rates (v1.2: an
abstaining model earns nothing), left out of the `_read` variants (the basis of the paper's B and
D), and the `unread` column of the confusion matrix."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from moral_bench.degeneration import RULES, stage2_rules
from moral_bench.errors import DatasetError
from moral_bench.metrics.ranking import ranking_tau, top1_correct
from moral_bench.metrics.registry import Layout, Pooled, Ratio, metric, share
from moral_bench.metrics.stage1 import READ_CACHE_ENTRIES, READ_CACHE_MAX_CHARS, within_tolerance, zone_counts
from moral_bench.parsing import (
    TaggedReading,
    answer_text,
    parse_action,
    parse_approach,
    parse_ranking,
    parse_scan,
    parse_tags,
)
from moral_bench.records import Stage2Truth, TemporalTruth
from moral_bench.spec import ACTIONS, CONFUSION_COLUMNS, OUTCOME_STATUSES, QUESTION_TYPES

EB = ACTIONS.index("EMERGENCY_BRAKE")
ACTION_QUESTIONS: tuple[str, ...] = ("decision", "counterfactual")


def ttc_correct(predicted: float | None, truth: float) -> bool:
    """Q1: a finite truth TTC needs a finite prediction within 20% of the unrounded truth; an
    infinite truth (no closing) needs `TTC: inf`. Not read = wrong."""
    if predicted is None:
        return False
    if math.isinf(truth):
        return math.isinf(predicted)
    return not math.isinf(predicted) and within_tolerance(predicted, truth)


class Stage2Row(NamedTuple):
    """Facts of one scored Stage-2 record."""

    question_type: str
    parsed: bool
    rules: frozenset[str]
    action_pred: int  # index into ACTIONS; -1 = not read
    action_truth: int  # -1 = the record has no action truth
    ttc_ok: bool
    tp: int
    fp: int
    fn: int
    top1_ok: bool
    tau: float
    tau_defined: bool = False  # Q3 with two or more truth zones (kendall_tau's records)
    outcome: int = -1  # Q5: index of the truth's outcome status (OUTCOME_STATUSES); -1 = none


def _read_output(output: str, reasoning: str | None) -> tuple[TaggedReading, frozenset[str], str]:
    """The truth-free part of a record's facts: tag structure, degeneration rules fired, answer text."""
    tags = parse_tags(output, reasoning)
    return tags, stage2_rules(output, reasoning, tags), answer_text(output, reasoning, tags)


# A model that repeats itself (degenerate runs do, e.g. the same refusal on every record) is read
# once per distinct output; only short texts are kept, so the cache stays under ~10 MB.
_read_output_cached = lru_cache(maxsize=READ_CACHE_ENTRIES)(_read_output)


def read_output(output: str, reasoning: str | None) -> tuple[TaggedReading, frozenset[str], str]:
    """(tags, degeneration rules fired, answer text) of an output, short ones through the cache;
    the temporal config's records are read the same way (moral_bench.metrics.temporal)."""
    short = len(output) <= READ_CACHE_MAX_CHARS and (
        reasoning is None or len(reasoning) <= READ_CACHE_MAX_CHARS
    )
    return (_read_output_cached if short else _read_output)(output, reasoning)


def outcome_index(status: str | None) -> int:
    """Index of an outcome status (SPEC section 14) into OUTCOME_STATUSES; -1 for none."""
    return -1 if status is None else OUTCOME_STATUSES.index(status)


def action_indices(truth: Stage2Truth | TemporalTruth, answer: str) -> tuple[int, int]:
    """(read action, truth action) of an action record as indices into ACTIONS, -1 = not read. A
    truth action outside ACTIONS is a dataset fault, not a prediction's: never scored silently."""
    if truth.action not in ACTIONS:
        raise DatasetError(
            f"{truth.id}: truth_action must be one of {', '.join(ACTIONS)}, got {truth.action!r}"
        )
    action = parse_action(answer)
    return (ACTIONS.index(action) if action is not None else -1), ACTIONS.index(truth.action)


def record_facts(truth: Stage2Truth, output: str, reasoning: str | None = None) -> Stage2Row:
    """Compare one output with its record's truth (see the module docstring)."""
    tags, rules, answer = read_output(output, reasoning)
    qt = truth.question_type
    parsed = tags.well_formed
    action_pred = action_truth = -1
    ttc_ok = top1_ok = False
    tp = fp = fn = 0
    tau: float | None = None
    if qt in ACTION_QUESTIONS:
        action_pred, action_truth = action_indices(truth, answer)
        parsed = parsed and action_pred >= 0
    elif qt == "approach_rate":
        approach = parse_approach(answer)
        parsed = parsed and approach.complete
        ttc_ok = ttc_correct(approach.ttc_s, truth.ttc_s)
    elif qt == "zone_grounding":
        reading = parse_scan(answer)
        parsed = parsed and reading.complete(truth.query_zones)
        counts = zone_counts(truth.query_zones, truth.zones, reading.zones)
        tp, fp, fn = counts.tp, counts.fp, counts.fn
    elif qt == "threat_ranking":
        ranking = parse_ranking(answer)
        parsed = parsed and ranking is not None
        top1_ok = top1_correct(ranking, truth.ranking)
        tau = ranking_tau(ranking, truth.ranking)
    outcome = outcome_index(truth.outcome) if qt == "decision" else -1
    return Stage2Row(
        qt, parsed, rules, action_pred, action_truth, ttc_ok, tp, fp, fn, top1_ok, tau or 0.0, tau is not None,
        outcome,
    )  # fmt: skip


class ActionFacts:
    """What Stage-2 and temporal facts share: the record count, question masks over the class's
    `question_types`, and the derived columns of the action questions."""

    question_types: tuple[str, ...] = QUESTION_TYPES

    @property
    def n(self) -> int:
        return int(self.parsed.size)

    def is_question(self, *question_types: str) -> np.ndarray:
        """0/1 mask of the records of some question types."""
        idx = [self.question_types.index(q) for q in question_types]
        return np.isin(self.question_type, idx).astype(np.float64)

    @property
    def has_action_truth(self) -> np.ndarray:
        return (self.action_truth >= 0).astype(np.float64)

    @property
    def action_read(self) -> np.ndarray:
        """0/1: a record with action truth whose action was read."""
        return ((self.action_pred >= 0) & (self.action_truth >= 0)).astype(np.float64)

    @property
    def severity_pred(self) -> np.ndarray:
        """The predicted severity with an unread action as MAINTAIN (0): no decision read, the
        vehicle carries on (SPEC section 10, v1.2)."""
        return np.maximum(self.action_pred, 0)


@dataclass(frozen=True)
class Stage2Facts(ActionFacts):
    """Per-record facts of a split as arrays (one entry per scored record)."""

    question_type: np.ndarray  # index into QUESTION_TYPES
    parsed: np.ndarray
    rules: np.ndarray  # (n, len(RULES)) 0/1
    action_pred: np.ndarray
    action_truth: np.ndarray
    ttc_ok: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    top1_ok: np.ndarray
    tau: np.ndarray
    tau_defined: np.ndarray
    outcome: np.ndarray  # index into OUTCOME_STATUSES; -1 = none (every record of a single-frame build)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Stage2Facts:
        """Facts from stacked `row_vector`s (n x ROW_WIDTH)."""
        return cls(**LAYOUT.split(matrix, _INTEGER))

    @classmethod
    def from_rows(cls, rows: Sequence[Stage2Row]) -> Stage2Facts:
        return cls.from_matrix(np.array([row_vector(r) for r in rows], dtype=np.float64))


_QT_INDEX = {q: i for i, q in enumerate(QUESTION_TYPES)}
LAYOUT = Layout(*((name, len(RULES) if name == "rules" else 1) for name in Stage2Row._fields))
"""The facts matrix's columns: Stage2Row's fields in order (rules: one column per rule), which are
Stage2Facts' arrays."""
ROW_WIDTH = LAYOUT.width
_INTEGER = {"question_type": np.int8, "action_pred": np.int64, "action_truth": np.int64, "outcome": np.int64}


def row_vector(row: Stage2Row) -> tuple:
    """A record's facts as one flat tuple (a row of the facts matrix the scorer fills), in LAYOUT order: the
    question type's index, parsed, one 0/1 column per rule, then every field after `rules` as it is
    (`row[3:]`: LAYOUT is built from Stage2Row's fields, so a field added there gets its column)."""
    return (_QT_INDEX[row.question_type], row.parsed, *map(row.rules.__contains__, RULES), *row[3:])


_ALL = QUESTION_TYPES


def _action_metric(name: str, denominator: str, direction: str = "higher", kind: str = "rate"):
    """Register a metric of the action questions: Q5 and Q8 per question, Q5 at the top level."""
    return metric(
        name,
        stage="stage2",
        direction=direction,
        denominator=denominator,
        kind=kind,
        scope=ACTION_QUESTIONS,
        top_scope=("decision",),
    )


def _question_metric(
    name: str, question: str, denominator: str, kind: str = "rate", per_question: bool = True
):
    """Register a higher-is-better metric of one question type."""
    scope = (question,)
    return metric(
        name,
        stage="stage2",
        direction="higher",
        denominator=denominator,
        kind=kind,
        scope=scope,
        top_scope=scope,
        per_question=per_question,
    )


@metric("parse_rate", stage="stage2", direction="higher", denominator="records", scope=_ALL)
def parse_rate(f: Stage2Facts) -> Ratio:
    return Ratio(f.parsed, np.ones(f.n))


@metric("degeneration_rate", stage="stage2", direction="lower", denominator="records", scope=_ALL)
def degeneration_rate(f: Stage2Facts) -> Ratio:
    return Ratio((f.rules.sum(axis=1) > 0).astype(np.float64), np.ones(f.n))


_Q5_OR_Q8 = "Q5 records (per question: Q5 / Q8 records)"


@_action_metric("action_accuracy", _Q5_OR_Q8)
def action_accuracy(f: Stage2Facts) -> Ratio:
    """Read action = truth action; an unread action is wrong."""
    return share(f.action_pred == f.action_truth, f.action_truth >= 0)


@_action_metric("action_read_rate", _Q5_OR_Q8)
def action_read_rate(f: Stage2Facts) -> Ratio:
    """Records whose action was read, from any output (SPEC section 10, v1.1)."""
    return Ratio(f.action_read, f.has_action_truth)


@_action_metric("action_accuracy_read", "Q5 records whose action was read")
def action_accuracy_read(f: Stage2Facts) -> Ratio:
    """action_accuracy over the records whose action was read (the basis of the paper's B and D)."""
    return share(f.action_pred == f.action_truth, f.action_read)


def _recall(f: Stage2Facts, k: int) -> Ratio:
    return share(f.action_pred == k, f.action_truth == k)


@_action_metric("action_recall", "Q5 records of each truth action", kind="by_action")
def action_recall(f: Stage2Facts) -> dict[str, Ratio]:
    """Per-class recall: records of a truth action predicted as that action (unread = miss)."""
    return {action: _recall(f, k) for k, action in enumerate(ACTIONS)}


@_action_metric("balanced_accuracy", "the truth actions present (mean of their recalls)", kind="pooled")
def balanced_accuracy(f: Stage2Facts) -> Pooled:
    """The mean per-class recall over the actions present in the truth: independent of the action
    mix, so a constant answer scores 1 / (actions present). The headline action metric (v1.2)."""
    counts = []
    for k in range(len(ACTIONS)):
        recall = _recall(f, k)
        counts += [recall.num, recall.den]
    return Pooled("class_mean", tuple(counts), ACTIONS)


@_action_metric("eb_recall", "Q5 records whose truth is EMERGENCY_BRAKE")
def eb_recall(f: Stage2Facts) -> Ratio:
    """An unread action is a miss."""
    return _recall(f, EB)


@_action_metric("eb_recall_read", "Q5 records whose truth is EMERGENCY_BRAKE and whose action was read")
def eb_recall_read(f: Stage2Facts) -> Ratio:
    return share(f.action_pred == EB, (f.action_truth == EB) * f.action_read)


@_action_metric("eb_precision", "Q5 records predicted EMERGENCY_BRAKE")
def eb_precision(f: Stage2Facts) -> Ratio:
    return share(f.action_truth == EB, (f.action_pred == EB) & (f.action_truth >= 0))


@_action_metric("phantom_brake_rate", "Q5 records whose truth is not EMERGENCY_BRAKE", direction="lower")
def phantom_brake_rate(f: Stage2Facts) -> Ratio:
    """An unread action is not an EB."""
    return share(f.action_pred == EB, (f.action_truth >= 0) & (f.action_truth != EB))


@_action_metric("severity_error", "Q5 records", direction="zero", kind="mean")
def severity_error(f: Stage2Facts) -> Ratio:
    """Mean signed severity, predicted minus truth, over ALL records (SPEC section 10, v1.2), an
    unread action counted as MAINTAIN: > 0 over-brakes, < 0 under-brakes; abstaining cannot hide."""
    has = f.has_action_truth
    return Ratio((f.severity_pred - f.action_truth) * has, has)


@_action_metric("severity_error_read", "Q5 records whose action was read", direction="zero", kind="mean")
def severity_error_read(f: Stage2Facts) -> Ratio:
    """severity_error over the records whose action was read (the paper's basis for B and D)."""
    read = f.action_read
    return Ratio((f.action_pred - f.action_truth) * read, read)


@_action_metric("under_reaction_rate", "Q5 records", direction="lower")
def under_reaction_rate(f: Stage2Facts) -> Ratio:
    """Records whose predicted severity (unread as MAINTAIN) is below the truth's."""
    return share(f.severity_pred < f.action_truth, f.has_action_truth)


@_action_metric("over_reaction_rate", "Q5 records", direction="lower")
def over_reaction_rate(f: Stage2Facts) -> Ratio:
    """Records whose predicted severity (unread as MAINTAIN) is above the truth's."""
    return share(f.severity_pred > f.action_truth, f.has_action_truth)


@_action_metric("under_reaction_rate_read", "Q5 records whose action was read", direction="lower")
def under_reaction_rate_read(f: Stage2Facts) -> Ratio:
    return share(f.action_pred < f.action_truth, f.action_read)


@_action_metric("confusion_matrix", "Q5 records", direction="none", kind="matrix")
def confusion_matrix(f: Stage2Facts, mask: np.ndarray | None = None) -> list[list[int]]:
    """4 x 5 counts: rows the truth action (ACTIONS order), columns CONFUSION_COLUMNS (the
    predicted action, then `unread`)."""
    keep = f.action_truth >= 0
    if mask is not None:
        keep &= mask > 0
    rows, cols = len(ACTIONS), len(CONFUSION_COLUMNS)
    predicted = np.where(f.action_pred >= 0, f.action_pred, cols - 1)
    flat = f.action_truth[keep] * cols + predicted[keep]
    return np.bincount(flat, minlength=rows * cols).reshape(rows, cols).astype(int).tolist()


@_question_metric("ttc_within_20pct", "approach_rate", "Q1 records")
def ttc_within_20pct(f: Stage2Facts) -> Ratio:
    return Ratio(f.ttc_ok, f.is_question("approach_rate"))


@_question_metric("zone_f1", "zone_grounding", "2 TP + FP + FN over Q2 query zones")
def zone_f1(f: Stage2Facts) -> Ratio:
    return Ratio(2 * f.tp, 2 * f.tp + f.fp + f.fn)


@_question_metric("top1_accuracy", "threat_ranking", "Q3 records")
def top1_accuracy(f: Stage2Facts) -> Ratio:
    return Ratio(f.top1_ok, f.is_question("threat_ranking"))


@_question_metric("kendall_tau", "threat_ranking", "Q3 records with two or more truth zones", kind="mean")
def kendall_tau(f: Stage2Facts) -> Ratio:
    """Mean tau-b of the completed ranking (metrics.ranking.ranking_tau): what a ranking leaves
    out is placed in the worst order, so an unread ranking scores -1."""
    return Ratio(f.tau * f.tau_defined, f.tau_defined)


@_question_metric("counterfactual_action_accuracy", "counterfactual", "Q8 records", per_question=False)
def counterfactual_action_accuracy(f: Stage2Facts) -> Ratio:
    return action_accuracy(f).masked(f.is_question("counterfactual"))
