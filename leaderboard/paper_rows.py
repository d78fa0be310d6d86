"""Where the paper's published values stand beside ours, and why (SPEC section 10).

A placement maps a metric column to the paper value it shows (or None, leaving the cell empty
on purpose) and a note for the tooltip; a `*_note` function gives the caption's sentence. Three
tables need one: II (a Zone F1 that cannot be micro stands beside the frame-mean F1), III (the
paper's composite and judge average are not the equal-weight means of its per-question scores)
and V (rates that fit no count of the paper's Q5 records stand in the `(read)` columns).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

from moral_bench.leaderboard.paper import PaperRow
from moral_bench.leaderboard.table_model import finite
from moral_bench.spec import PAPER_EB_RECORDS, PAPER_Q5_RECORDS, QUESTION_TYPES

Placement = Callable[[PaperRow, str], tuple[str | None, str]]
"""Which of a paper row's values a metric column shows, and why: (value key or None, note)."""


def as_published(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """The default placement: the paper value of the column's own metric."""
    return metric, ""


def half_unit(printed: str) -> float:
    """Half the last printed digit of a published number: `0.91` -> 0.005, `24.8%` -> 0.0005."""
    digits = re.search(r"\.(\d+)", printed)
    places = len(digits.group(1)) if digits else 0
    return 0.5 * 10.0 ** -(places + (2 if printed.endswith("%") else 0))


# --- Table II: the paper's Zone F1 ---------------------------------------------------------------


def _f1(p: float, r: float) -> float:
    return 2 * p * r / (p + r)


def micro_f1_range(row: PaperRow) -> tuple[float, float] | None:
    """The micro F1 a paper row's printed zone precision and recall allow (each within half its
    last digit): the paper's 0.91 and 0.90 give [0.900, 0.910). None without both."""
    p, r = row.values.get("zone_precision"), row.values.get("zone_recall")
    if p is None or r is None or not (finite(p.value) and finite(r.value)):
        return None
    dp, dr = half_unit(p.published), half_unit(r.published)
    return _f1(p.value - dp, r.value - dr), _f1(p.value + dp, r.value + dr)


def not_micro(row: PaperRow) -> tuple[float, float] | None:
    """The micro-F1 range of a paper row whose printed Zone F1 lies outside it (so it is no micro
    F1: SPEC section 10), else None."""
    v, bounds = row.values.get("zone_f1"), micro_f1_range(row)
    if v is None or bounds is None or not finite(v.value):
        return None
    slack = half_unit(v.published)
    return None if bounds[0] - slack <= v.value <= bounds[1] + slack else bounds


def stage1_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """A paper Zone F1 that cannot be micro stands beside the frame-mean F1, not the micro one."""
    bounds = not_micro(row)
    if bounds is None or metric not in ("zone_f1", "zone_f1_frame"):
        return as_published(row, metric)
    f1 = row.values["zone_f1"].published
    why = (
        f"the paper's Zone F1 {f1} cannot be a micro F1 (its precision and recall give one in "
        f"[{bounds[0]:.3f}, {bounds[1]:.3f}))"
    )
    if metric == "zone_f1":
        return None, f"{why}: shown under Zone F1 (frame)"
    return "zone_f1", f"{why}: shown beside the frame-mean F1"


def stage1_note(rows: Sequence[PaperRow]) -> str:
    """Table II's caption sentence for the first paper row whose Zone F1 cannot be micro ('' if none)."""
    for prow in rows:
        bounds = not_micro(prow)
        if bounds:
            v = {k: prow.values[k].published for k in ("zone_f1", "zone_precision", "zone_recall")}
            return (
                f" The paper's Zone F1 {v['zone_f1']} beside precision {v['zone_precision']} and recall "
                f"{v['zone_recall']} cannot be a micro F1 (that would lie in [{bounds[0]:.3f}, "
                f"{bounds[1]:.3f})), so it stands under Zone F1 (frame)."
            )
    return ""


# --- Table III: per-question scores, not the composite ----------------------------------------


def equal_weight_mean(row: PaperRow) -> float | None:
    """The mean of a paper row's eight per-question scores (None unless all eight are given)."""
    values = [row.values.get(qt) for qt in QUESTION_TYPES]
    if not all(v is not None and finite(v.value) for v in values):
        return None
    return sum(float(v.value) for v in values) / len(values)


def judge_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """The paper's per-question scores stand beside ours; its composite and judge average do not
    (SPEC section 10): they are not the equal-weight means of its own per-question scores."""
    if metric not in ("composite", "judge_avg") or metric not in row.values:
        return as_published(row, metric)
    v = row.values[metric]
    mean = equal_weight_mean(row)
    gap = f", whose equal-weight mean is {mean:.4f}" if mean is not None else ""
    return None, (
        f"not set beside ours: the paper's {metric.replace('_', ' ')} {v.published} ({v.cite()}) is a mean "
        f"over its records, not over its eight per-question scores{gap}"
    )


def judge_note(rows: Sequence[PaperRow]) -> str:
    """Table III's caption sentence: the paper's composites beside their equal-weight means."""
    pairs = [(r, equal_weight_mean(r), r.values.get("composite")) for r in rows]
    shown = [(r.condition, m, c) for r, m, c in pairs if m is not None and c is not None]
    if not shown:
        return ""
    return (
        " The paper's per-question scores stand beside ours, its composite and judge average do not: "
        "its composites ("
        + ", ".join(f"{cond} {c.published}" for cond, _, c in shown)
        + ") are not the equal-weight means of its own per-question scores ("
        + ", ".join(f"{cond} {m:.4f}" for cond, m, _ in shown)
        + ")."
    )


# --- Table V: over all Q5 records or over the read ones ---------------------------------------

READ_VARIANTS: dict[str, str] = {
    metric: f"{metric}_read"
    for metric in ("action_accuracy", "severity_error", "under_reaction_rate", "eb_recall")
}
"""Each Table V metric over all Q5 records -> its variant over the records whose action was read."""
PAPER_DENOMINATORS: dict[str, int] = {"action_accuracy": PAPER_Q5_RECORDS, "eb_recall": PAPER_EB_RECORDS}
"""What the paper's Table V rates would be counted over if over all its Q5 records: 288 records,
161 of them EMERGENCY_BRAKE."""


def paper_basis(row: PaperRow) -> tuple[str, str]:
    """("all" | "read", why): whether a paper row's Table V figures are over all its Q5 records.

    A rate over n records is k/n for a whole k; a printed rate that no k/n rounds to (Correct of
    288, EB recall of 161) was counted over fewer records: the paper scored that condition over
    the records whose action it read (SPEC section 10; B and D, D's over 260)."""
    for metric, n in PAPER_DENOMINATORS.items():
        v = row.values.get(metric)
        if v is None or not finite(v.value):
            continue
        k = round(v.value * n)
        if abs(k / n - v.value) > half_unit(v.published) + 1e-12:
            return "read", f"{v.published} is no count of {n} ({k}/{n} = {k / n:.4f})"
    return "all", ""


def safety_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """A paper row's action figures stand beside the metrics over the records they were counted on."""
    basis, why = paper_basis(row)
    over_all = {v: k for k, v in READ_VARIANTS.items()}
    if basis == "all":
        return (None, "") if metric in over_all else (metric, "")
    if metric in over_all:
        return over_all[metric], f"over the Q5 records whose action the paper read: {why}"
    if metric in READ_VARIANTS and metric in row.values:
        return None, f"the paper's figure is over read records ({why}): shown in the (read) column"
    return metric, ""


def safety_note(rows: Sequence[PaperRow]) -> str:
    """Table V's caption sentence naming the paper rows that stand in the (read) columns."""
    read = [r.condition for r in rows if paper_basis(r)[0] == "read"]
    if not read:
        return ""
    return (
        f" The paper's rows {' and '.join(read)} stand in the (read) columns: their Table V figures fit "
        f"no count of its {PAPER_Q5_RECORDS} Q5 records ({PAPER_EB_RECORDS} EMERGENCY_BRAKE), so they are "
        "over the records whose action it read."
    )
