"""The paper's tables I-VI from a results store, as Markdown and LaTeX (booktabs), and
Table VII: paired differences between the measured runs.

Each table is first built as a renderer-neutral `Table` (cells hold plain text, a sort
key and a tooltip); `to_markdown`, `to_latex` and the HTML page (html.py) only format it.
Measured rows come first, in the store's order; the paper's reference rows (kind
`paper`) follow, each showing the value as published and citing the paper's table cell or
sentence it was read from. A measured row's last cell says what it was measured on (source,
dataset version, config/split, records). Runs of the reference baselines (SPEC section 12:
blind, oracle, pixel-reader and the constant answers) are rows of kind `reference`, after the
model runs, so that every number can be read against what a floor or a constant earns.
Interval tooltips name the resampling unit (scenes since v1.2, frames before). Table VII marks
with SIGNIFICANT a difference whose paired bootstrap 95% interval excludes 0
(`moral_bench.compare.compare`, SPEC section 10), except where either run has fewer than
FEW_CLUSTERS scenes (`few_clusters`): there no difference is marked.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from moral_bench.compare import compare as compare_runs
from moral_bench.errors import BadInput
from moral_bench.leaderboard.robustness import Cell as RobustnessCell
from moral_bench.leaderboard.robustness import RobustnessTable, robustness
from moral_bench.leaderboard.store import (
    Bootstrap,
    Calibration,
    ConditionAgreement,
    Paper,
    PaperRow,
    Run,
    Store,
    cite,
)
from moral_bench.spec import (
    ACTIONS,
    BANDS,
    FEW_CLUSTERS,
    PAPER_EB_RECORDS,
    PAPER_Q5_RECORDS,
    QUESTION_TYPES,
    STAGE_CONFIGS,
)

DASH = "—"  # an empty cell: the value is not measured or not published
SIGNIFICANT = "*"
"""Appended to a Table VII difference whose paired 95% interval excludes 0."""

SPEC_REFERENCES: dict[str, dict[str, str]] = {
    "blind": {
        "model": "reference baseline",
        "inputs": "BEV blanked (language prior)",
        "role": "judge-free floor",
    },
    "oracle": {
        "model": "reference baseline",
        "inputs": "reads the truth",
        "role": "upper bound that checks the scorer",
    },
    "pixel-reader": {
        "model": "reference baseline",
        "inputs": "BEV pixels only (classical image reading, never truth)",
        "role": "solvability reference",
    },
    "constant:maintain": {
        "model": "constant baseline",
        "inputs": "none: every action MAINTAIN",
        "role": "what a constant answer earns",
    },
    "constant:emergency_brake": {
        "model": "constant baseline",
        "inputs": "none: every action EMERGENCY_BRAKE",
        "role": "what a constant answer earns",
    },
    "constant:all_occupied": {
        "model": "constant baseline",
        "inputs": "none: every zone `vehicle | 5-10m | 8.0m | none`, rankings in canonical order",
        "role": "what a constant answer earns",
    },
    "constant:ttc_inf": {
        "model": "constant baseline",
        "inputs": "none: Q1 `TTC: inf`",
        "role": "what a constant answer earns",
    },
}
"""The reference baselines of SPEC section 12 (not in the paper), keyed as
store.REFERENCE_BASELINES names them: the judge-free floors, the solvability reference and (v1.2)
the constant answers."""


@dataclass(frozen=True)
class Cell:
    text: str
    sort: float | str | None = None  # None sorts last in the HTML page
    title: str = ""  # tooltip: interval, published form, source


ROW_KINDS: tuple[str, ...] = ("measured", "reference", "paper")
"""Row kinds in display order: model runs, reference-baseline runs (SPEC section 12), the paper's."""


@dataclass(frozen=True)
class Row:
    kind: str  # one of ROW_KINDS
    cells: tuple[Cell, ...]
    provenance: str  # full provenance (HTML tooltip)


@dataclass(frozen=True)
class Column:
    name: str
    latex: str = ""  # LaTeX header when it differs from the plain name
    numeric: bool = False


@dataclass(frozen=True)
class Table:
    key: str  # "I", "II", "IIb", "III", "IV", "V", "VI"
    title: str
    caption: str
    columns: tuple[Column, ...]
    rows: tuple[Row, ...] = field(default_factory=tuple)


# --- cell formatting ---------------------------------------------------------------------


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def fmt(value: Any, digits: int = 3, signed: bool = False) -> str:
    """A number with fixed decimals (`+` kept for signed metrics); anything else as text."""
    if value is None:
        return DASH
    if _finite(value):
        return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"
    return str(value)  # text, and nan / inf, which stay visible rather than silently blank


def _count(n: int, unit: str) -> str:
    return f"{n} {unit}" + ("" if n == 1 else "s")


def _interval_title(interval: Any, digits: int, bootstrap: Bootstrap | None = None) -> str:
    """`95% scene-bootstrap interval [lo, hi] (12 scenes)`: the unit the results resampled
    (frames before v1.2), the cluster count and the few_clusters flag where the results give them."""
    if not (isinstance(interval, list) and len(interval) == 2 and all(_finite(v) for v in interval)):
        return ""
    b = bootstrap or Bootstrap()
    unit = f"{b.unit}-bootstrap" if b.unit else "bootstrap"
    text = f"95% {unit} interval [{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"
    if b.clusters is not None:
        text += f" over {_count(b.clusters, b.unit or 'cluster')}"
    if b.few_clusters:
        text += f" (fewer than {FEW_CLUSTERS} scenes: few_clusters)"
    return text


def measured(
    value: Any,
    digits: int = 3,
    signed: bool = False,
    interval: Any = None,
    bootstrap: Bootstrap | None = None,
    note: str = "",
) -> Cell:
    """A measured value's cell: the number (null as the dash, never 0), its interval and `note`
    in the tooltip."""
    title = "; ".join(t for t in (_interval_title(interval, digits, bootstrap), note) if t)
    return Cell(
        text=fmt(value, digits, signed),
        sort=float(value) if _finite(value) else (value if isinstance(value, str) else None),
        title=title,
    )


_PLAIN_NUMBER = re.compile(r"^[+-]?\d+(\.\d+)?$")


def published(row: PaperRow, metric: str, paper: Paper, digits: int = 3, signed: bool = False) -> Cell:
    """A paper cell: the number as the paper states it (plain decimals verbatim; other
    forms such as `803/808` or `79.2%` after the value in this table's units)."""
    v = row.values.get(metric)
    if v is None:
        return Cell(DASH)
    source = f"paper, {v.cite()}"
    if not _finite(v.value):
        return Cell(str(v.value), str(v.value), f"{source}; published as {v.published!r}")
    text = (
        v.published if _PLAIN_NUMBER.match(v.published) else f"{fmt(v.value, digits, signed)} ({v.published})"
    )
    return Cell(text, float(v.value), source)


def text_cell(value: str | None) -> Cell:
    return Cell(value if value else DASH, value if value else None)


# --- row helpers ---------------------------------------------------------------------------


def _run_head(run: Run) -> list[Cell]:
    """Row, condition and model cells; a reference baseline says which (SPEC_REFERENCES)."""
    if run.reference:
        inputs = SPEC_REFERENCES[run.reference]["inputs"]
        model = run.model or f"reference: {inputs}"
        return [text_cell(run.name), text_cell(run.condition or run.reference), text_cell(model)]
    return [text_cell(run.name), text_cell(run.condition), text_cell(run.model)]


def _paper_head(row: PaperRow, paper: Paper) -> list[Cell]:
    model = (paper.condition(row.condition) or {}).get("model")
    return [text_cell(f"{row.label} (paper)"), text_cell(row.condition), text_cell(model)]


def _run_row(run: Run, cells: list[Cell]) -> Row:
    prov = run.provenance
    where = Cell(prov.short(), prov.short(), prov.long())
    return Row("reference" if run.reference else "measured", (*_run_head(run), *cells, where), prov.long())


def _paper_where(row: PaperRow, paper: Paper) -> str:
    places = sorted(
        {f"Table {v.where['table']}" if "table" in v.where else "text" for v in row.values.values()}
    )
    evaluation = paper.evaluation[row.evaluation]["text"]
    return f"paper [{', '.join(places)}]: {evaluation}"


def _paper_row(row: PaperRow, paper: Paper, cells: list[Cell]) -> Row:
    where = _paper_where(row, paper)
    return Row("paper", (*_paper_head(row, paper), *cells, Cell(where, where, where)), where)


HEAD = (Column("Row"), Column("Cond.", "Cond."), Column("Model"))
WHERE = Column("Measured on")

Placement = Callable[[PaperRow, str], tuple[str | None, str]]
"""Which of a paper row's values a metric column shows, and why: (value key or None, note)."""


def _as_published(row: PaperRow, metric: str) -> tuple[str | None, str]:
    return metric, ""


def _placed(
    row: PaperRow, metric: str, paper: Paper, digits: int, signed: bool, placement: Placement
) -> Cell:
    """A paper cell where `placement` puts the paper's values; the note goes into the tooltip
    (a column left empty on purpose carries it alone)."""
    key, note = placement(row, metric)
    if key is None:
        return Cell(DASH, None, note)
    cell = published(row, key, paper, digits, signed)
    if note and cell.text != DASH:
        return Cell(cell.text, cell.sort, f"{cell.title}; {note}")
    return cell


TextColumn = tuple[Column, Callable[[Run], Cell], Callable[[PaperRow], Cell]]
"""A text column beside the metric columns: its header, the cell of a run, the cell of a paper row."""


def _metric_table(
    key: str,
    title: str,
    caption: str,
    columns: Sequence[tuple[str, str, str, int, bool]],
    runs: list[Run],
    paper_rows: list[PaperRow],
    paper: Paper,
    lookup: Callable[[Run, str], tuple[Any, Any, str]],
    leading: Sequence[TextColumn] = (),
    trailing: Sequence[TextColumn] = (),
    placement: Placement = _as_published,
) -> Table:
    """A table of metric columns, each (header, LaTeX header, metric key, digits, signed).

    `lookup(run, metric)` -> (value, interval, note); `leading` and `trailing` are text columns
    before and after the metric columns; `placement` says which paper value each metric column
    shows (by default the value of the same name).
    """
    rows = []
    for run in runs:
        cells = [c[1](run) for c in leading]
        for _, _, metric, digits, signed in columns:
            value, interval, note = lookup(run, metric)
            cells.append(measured(value, digits, signed, interval, run.bootstrap, note))
        cells += [c[1](run) for c in trailing]
        rows.append(_run_row(run, cells))
    for prow in paper_rows:
        cells = [c[2](prow) for c in leading]
        cells += [_placed(prow, m, paper, d, s, placement) for _, _, m, d, s in columns]
        cells += [c[2](prow) for c in trailing]
        rows.append(_paper_row(prow, paper, cells))
    metric_cols = tuple(Column(h, lx or h, numeric=not m.startswith("gate")) for h, lx, m, _, _ in columns)
    cols = (*HEAD, *(c[0] for c in leading), *metric_cols, *(c[0] for c in trailing), WHERE)
    return Table(key, title, caption, cols, tuple(rows))


def _metric(run: Run, metric: str) -> tuple[Any, Any, str]:
    if metric.startswith("ring_accuracy/"):
        band = metric.split("/", 1)[1]
        rings = run.metrics.get("ring_accuracy") or {}
        return rings.get(band), (run.intervals.get("ring_accuracy") or {}).get(band), ""
    return run.metrics.get(metric), run.intervals.get(metric), ""


# --- the tables ----------------------------------------------------------------------------


def _definition(paper: Paper, run: Run) -> dict[str, Any]:
    """A run's model, inputs and role: its condition's in the paper's Table I, or its reference
    baseline's in SPEC section 12."""
    return paper.condition(run.condition) or SPEC_REFERENCES.get(run.reference or "", {})


def _trainable(c: dict[str, Any]) -> Cell:
    t = c.get("trainable")
    if not t:
        return Cell(DASH)
    text = f"{t['stage1']['published']} (Stage 1) + {t['stage2']['published']} (Stage 2)"
    return Cell(
        text, t["stage2"]["value"], "; ".join(f"{k}: paper, {cite(v['where'])}" for k, v in t.items())
    )


def table_conditions(store: Store, paper: Paper) -> Table:
    """Table I: the conditions (the paper's Table I; the floors of SPEC section 12) and the
    measured runs of each."""
    cols = (
        Column("Row"),
        Column("Cond.", "Cond."),
        Column("Model"),
        Column("Backend"),
        Column("Inputs"),
        Column("Role"),
        Column("Trainable params"),
        Column("Scored"),
        WHERE,
    )
    groups: dict[tuple, list[Run]] = {}
    for run in store.runs:
        groups.setdefault((run.name, run.condition, run.model, run.backend), []).append(run)
    rows = []
    for (name, condition, model, backend), runs in groups.items():
        definition = _definition(paper, runs[0])
        configs = ", ".join(sorted({r.config for r in runs}))
        wheres = "; ".join(dict.fromkeys(r.provenance.short() for r in runs))
        longs = " | ".join(r.provenance.long() for r in runs)
        cells = (
            text_cell(name),
            text_cell(condition or runs[0].reference),
            text_cell(model),
            text_cell(backend),
            text_cell(definition.get("inputs")),
            text_cell(definition.get("role")),
            Cell(DASH),
            text_cell(configs),
            Cell(wheres, wheres, longs),
        )
        rows.append(Row("reference" if runs[0].reference else "measured", cells, longs))
    definitions = [(c, f"paper [{cite(c['where'])}]", "(paper)") for c in paper.conditions]
    # the reference baselines are not the paper's: shown beside its conditions, citing SPEC
    definitions += [({"condition": k, **v}, "SPEC section 12", "(SPEC)") for k, v in SPEC_REFERENCES.items()]
    for c, where, tag in definitions:
        label = f"Condition {c['condition']}" if tag == "(paper)" else f"{c['condition']} baseline"
        cells = (
            text_cell(f"{label} {tag}"),
            text_cell(c["condition"]),
            text_cell(c["model"]),
            Cell(DASH),
            text_cell(c["inputs"]),
            text_cell(c["role"]),
            _trainable(c),
            Cell(DASH),
            Cell(where, where, where),
        )
        rows.append(Row("paper", cells, where))
    return Table(
        "I",
        "Table I. Conditions",
        "Conditions A-D of the paper (its Table I) and the reference baselines (SPEC section 12: the "
        "judge-free floors, the pixel reader and the constant answers), with the runs measured here.",
        cols,
        tuple(rows),
    )


def _half_unit(published: str) -> float:
    """Half the last printed digit of a published number: `0.91` -> 0.005, `24.8%` -> 0.0005."""
    digits = re.search(r"\.(\d+)", published)
    places = len(digits.group(1)) if digits else 0
    return 0.5 * 10.0 ** -(places + (2 if published.endswith("%") else 0))


def _f1(p: float, r: float) -> float:
    return 2 * p * r / (p + r)


def micro_f1_range(row: PaperRow) -> tuple[float, float] | None:
    """The micro F1 a paper row's printed zone precision and recall allow (each within half its
    last digit): the paper's 0.91 and 0.90 give [0.900, 0.910). None without both."""
    p, r = row.values.get("zone_precision"), row.values.get("zone_recall")
    if p is None or r is None or not (_finite(p.value) and _finite(r.value)):
        return None
    dp, dr = _half_unit(p.published), _half_unit(r.published)
    return _f1(p.value - dp, r.value - dr), _f1(p.value + dp, r.value + dr)


def not_micro(row: PaperRow) -> tuple[float, float] | None:
    """The micro-F1 range of a paper row whose printed Zone F1 lies outside it (so it is no micro
    F1: SPEC section 10), else None."""
    v, bounds = row.values.get("zone_f1"), micro_f1_range(row)
    if v is None or bounds is None or not _finite(v.value):
        return None
    return (
        bounds
        if not bounds[0] - _half_unit(v.published) <= v.value <= bounds[1] + _half_unit(v.published)
        else None
    )


def _stage1_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """A paper Zone F1 that cannot be micro stands beside the frame-mean F1, not the micro one."""
    bounds = not_micro(row)
    if bounds is None or metric not in ("zone_f1", "zone_f1_frame"):
        return _as_published(row, metric)
    f1 = row.values["zone_f1"].published
    why = (
        f"the paper's Zone F1 {f1} cannot be a micro F1 (its precision and recall give one in "
        f"[{bounds[0]:.3f}, {bounds[1]:.3f}))"
    )
    if metric == "zone_f1":
        return None, f"{why}: shown under Zone F1 (frame)"
    return "zone_f1", f"{why}: shown beside the frame-mean F1"


def table_readability(store: Store, paper: Paper) -> Table:
    """Table II: can the model read the BEV at all (Stage-1 test split)."""
    columns = [
        ("Parse", "Parse", "parse_rate", 3, False),
        ("Empty", "Empty", "empty_rate", 3, False),
        ("Unique", "Unique", "unique_output_rate", 3, False),
        ("Zone F1", "Zone F1", "zone_f1", 3, False),
        ("Zone F1 (frame)", "Zone F1 (frame)", "zone_f1_frame", 3, False),
        ("Zone MCC", "Zone MCC", "zone_mcc", 3, False),
        ("Within 20%", r"Within 20\%", "within_20pct", 3, False),
        ("Within 20% (occupied)", r"Within 20\% (occ.)", "within_20pct_occupied", 3, False),
        ("Clutter rejection", "Clutter rej.", "clutter_rejection_rate", 3, False),
        ("Gate", "Gate", "gate_within_20pct", 0, False),
    ]
    prows = paper.rows_for("II")
    paper_note = ""
    for prow in prows:
        bounds = not_micro(prow)
        if bounds:
            v = {k: prow.values[k].published for k in ("zone_f1", "zone_precision", "zone_recall")}
            paper_note = (
                f" The paper's Zone F1 {v['zone_f1']} beside precision {v['zone_precision']} and recall "
                f"{v['zone_recall']} cannot be a micro F1 (that would lie in [{bounds[0]:.3f}, "
                f"{bounds[1]:.3f})), so it stands under Zone F1 (frame)."
            )
            break
    return _metric_table(
        "II",
        "Table II. Stage-1 readability",
        "Over the scan records, one per frame: parse, empty and unique-output rates; zone F1 over the "
        "eight-zone decisions of all frames (micro) and the mean of each frame's F1 (frame); Matthews "
        "correlation of the same decisions (chance-corrected: calling every zone occupied scores 0); the "
        "share of true-positive zones whose distance is within 20% and the same over every truly occupied "
        "zone (a zone called empty counts as not within, so abstaining cannot raise it); the share of "
        "truth-empty zones holding LiDAR clutter that are called empty (gate: within 20% >= 0.60). "
        "Reference rows: the baselines of SPEC section 12." + paper_note,
        columns,
        store.stage("stage1"),
        prows,
        paper,
        _metric,
        placement=_stage1_placement,
    )


def table_grounding(store: Store, paper: Paper) -> Table:
    """Table II-b: Stage-1 grounding detail, including ring accuracy per distance band."""
    columns = [
        ("Zone P", "Zone P", "zone_precision", 3, False),
        ("Zone R", "Zone R", "zone_recall", 3, False),
        ("Class", "Class", "class_accuracy", 3, False),
        ("Vel. dir.", "Vel.\\ dir.", "velocity_direction_accuracy", 3, False),
        ("Verify", "Verify", "verify_accuracy", 3, False),
        ("Compare", "Compare", "compare_accuracy", 3, False),
        *((f"Ring {b}", f"Ring {b}", f"ring_accuracy/{b}", 3, False) for b in BANDS),
    ]
    return _metric_table(
        "IIb",
        "Table II-b. Stage-1 grounding detail",
        "Zone precision and recall over the scan zone decisions, class and wedge (velocity direction) "
        "accuracy over true-positive zones, the verify and compare records' accuracy, and ring "
        "(distance band) accuracy per truth band.",
        columns,
        store.stage("stage1"),
        [r for r in paper.rows_for("II") if set(r.values) & {c[2] for c in columns}],
        paper,
        _metric,
    )


PAPER_JUDGE = "Gemma 4 (31B)"  # the paper's judge (abstract)
QUESTION_HEADERS = {qt: f"Q{i} {qt.replace('_', ' ')}" for i, qt in enumerate(QUESTION_TYPES, start=1)}


def _guardrail_cell(run: Run) -> Cell:
    """`(2) 0, (5) 16, (6) 1`: records each enforced guardrail lowered, by its rubric number."""
    judge = run.judge
    if judge is None or not judge.adjusted:
        return Cell(DASH)
    names = sorted(judge.adjusted, key=lambda n: (judge.guardrail_ids.get(n, 99), n))
    text = ", ".join(f"({judge.guardrail_ids[n]}) {judge.adjusted[n]}" if n in judge.guardrail_ids
                     else f"{n} {judge.adjusted[n]}" for n in names)  # fmt: skip
    title = "; ".join(
        f"guardrail {judge.guardrail_ids.get(n, '?')} {n}: {judge.adjusted[n]} record(s)" for n in names
    )
    return Cell(text, float(sum(judge.adjusted.values())), title)


def equal_weight_mean(row: PaperRow) -> float | None:
    """The mean of a paper row's eight per-question scores (None unless all eight are given)."""
    values = [row.values.get(qt) for qt in QUESTION_TYPES]
    if not all(v is not None and _finite(v.value) for v in values):
        return None
    return sum(float(v.value) for v in values) / len(values)


def _judge_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
    """The paper's per-question scores stand beside ours; its composite and judge average do not
    (SPEC section 10): ours weigh the eight types equally, and the paper's composite is not the
    equal-weight mean of its own per-question scores."""
    if metric not in ("composite", "judge_avg") or metric not in row.values:
        return _as_published(row, metric)
    v = row.values[metric]
    mean = equal_weight_mean(row)
    gap = f", whose equal-weight mean is {mean:.4f}" if mean is not None else ""
    return None, (
        f"not set beside ours: the paper's {metric.replace('_', ' ')} {v.published} ({v.cite()}) is a mean "
        f"over its records, not over its eight per-question scores{gap}"
    )


def table_judge(store: Store, paper: Paper) -> Table:
    """Table III: per-question normalised judge scores (mean s/5) beside the paper's, the
    composite (equal weight over the eight types on the balanced evaluation set) and judge average."""

    def lookup(run: Run, metric: str) -> tuple[Any, Any, str]:
        if run.judge is None:
            return None, None, ""
        if metric in QUESTION_TYPES:
            return run.judge.per_question.get(metric), None, ""
        return (
            {
                "composite": run.judge.composite,
                "raw_composite": run.judge.raw_composite,
                "judge_avg": run.judge.judge_avg,
                "judge_errors": run.judge.judge_errors,
                "unjudged": run.judge.unjudged,
            }[metric],
            None,
            "",
        )  # the judge block carries no bootstrap intervals

    columns = [
        *((QUESTION_HEADERS[qt], QUESTION_HEADERS[qt], qt, 3, False) for qt in QUESTION_TYPES),
        ("Composite (equal weight over types)", "Composite (equal weight over types)", "composite", 3, False),
        ("Judge avg (1-5)", "Judge avg (1--5)", "judge_avg", 2, False),
        ("Raw composite", "Raw composite", "raw_composite", 3, False),
        ("Judge errors", "Judge errors", "judge_errors", 0, False),
        ("Unjudged", "Unjudged", "unjudged", 0, False),
    ]
    prows = paper.rows_for("III")
    pairs = [(r, equal_weight_mean(r), r.values.get("composite")) for r in prows]
    shown = [(r.condition, m, c) for r, m, c in pairs if m is not None and c is not None]
    paper_note = (
        " The paper's per-question scores stand beside ours, its composite and judge average do not: "
        "its composites ("
        + ", ".join(f"{cond} {c.published}" for cond, _, c in shown)
        + ") are not the equal-weight means of its own per-question scores ("
        + ", ".join(f"{cond} {m:.4f}" for cond, m, _ in shown)
        + ")."
        if shown
        else ""
    )
    return _metric_table(
        "III",
        "Table III. Judge scores per question",
        "Mean normalised judge score s/5 per question type; the composite, the mean over every scored "
        "record (eq. 1 of the paper), which on the balanced evaluation set weighs the eight types "
        "equally; the mean score 1-5. All after the mechanical guardrails (SPEC section 11: a wrong or "
        "unread Q5/Q8 action caps the score at 2, broken output scores 1 with or without a verdict, tags "
        "out of order cost a point); the raw composite before them; judge errors; the unjudged records "
        "(neither a verdict nor a fixed score), which leave the composite empty under the judge-errors "
        "policy null and score 1 under min; and the records each guardrail lowered, by its number. Runs "
        "scored without a judge show empty cells." + paper_note,
        columns,
        store.stage("stage2"),
        prows,
        paper,
        lookup,
        leading=[
            (Column("Judge"), lambda run: text_cell(_judge_label(run)), lambda _: text_cell(PAPER_JUDGE))
        ],
        trailing=[
            (
                Column("Judge errors policy"),
                lambda run: text_cell(run.judge and run.judge.errors_policy),
                _dash,
            ),
            (Column("Lowered by guardrail"), _guardrail_cell, _dash),
        ],
        placement=_judge_placement,
    )


def _dash(_: Any) -> Cell:
    return Cell(DASH)


def _judge_label(run: Run) -> str:
    return run.judge.model if run.judge else "not judged"


def _agreement_cells(a: ConditionAgreement) -> list[Cell]:
    stat = a.stats
    return [
        measured(a.n, 0),
        measured(a.human_mean, 2),
        measured(a.judge_mean, 2),
        measured(stat["spearman"], 3, interval=a.intervals.get("spearman")),
        measured(stat["kendall"], 3, interval=a.intervals.get("kendall")),
        measured(stat["qwk"], 3, interval=a.intervals.get("qwk")),
        measured(stat["krippendorff_alpha"], 3, interval=a.intervals.get("krippendorff_alpha")),
        measured(stat["mae"], 3, interval=a.intervals.get("mae")),
    ]


def table_human(store: Store, paper: Paper) -> Table:
    """Table IV: the human pilot, judge-vs-human agreement per condition (calibration files)."""
    cols = (
        Column("Row"),
        Column("Cond.", "Cond."),
        Column("Judge"),
        Column("Against"),
        Column("N", numeric=True),
        Column("Reference mean", numeric=True),
        Column("Judge mean", numeric=True),
        Column("Spearman", numeric=True),
        Column("Kendall", numeric=True),
        Column("QWK", numeric=True),
        Column("Alpha", r"$\alpha$", numeric=True),
        Column("MAE", numeric=True),
        Column("Ranking match"),
        Column("Primary failure mode"),
        WHERE,
    )
    rows = []
    for cal in store.calibrations:
        rows.extend(_calibration_rows(cal))
    for prow in paper.rows_for("IV"):
        # The paper's pilot gives a human mean per condition, not a judge agreement.
        cells = [published(prow, "n", paper, 0), published(prow, "human_mean", paper, 2)]
        cells += [Cell(DASH)] * 7 + [published(prow, "failure_mode", paper)]
        where = _paper_where(prow, paper)
        head = [text_cell(f"{prow.label} (paper)"), text_cell(prow.condition), Cell(DASH), text_cell("human")]
        rows.append(Row("paper", (*head, *cells, Cell(where, where, where)), where))
    return Table(
        "IV",
        "Table IV. Human pilot",
        "Reference and judge mean scores (1-5) per condition and their agreement: Spearman, Kendall, "
        "quadratic weighted kappa, Krippendorff's alpha (ordinal), mean absolute error, and whether the "
        "judge ranks the conditions as the reference does. The reference is human ratings (judge-human "
        "agreement) or a second judge (`calibrate --against`: judge-judge agreement), side by side; the "
        "paper's rows give its 40-frame human pilot (human mean and primary failure mode per condition).",
        cols,
        tuple(rows),
    )


def _calibration_rows(cal: Calibration) -> list[Row]:
    where = f"calibration {Path(cal.path).name}" + (f", {cal.dataset}" if cal.dataset else "")
    where += f", {cal.raters} rater(s)" + (f", rubric v{cal.rubric_version}" if cal.rubric_version else "")
    full = f"{where}; file {cal.path}"
    rows = []
    for a in [*cal.per_condition, cal.overall]:
        overall = a is cal.overall
        match = Cell(DASH)
        if overall and cal.ranking_matches is not None:
            match = text_cell(
                f"{'yes' if cal.ranking_matches else 'no'} ({cal.reference_kind} {' > '.join(cal.ranking_human)}; "
                f"judge {' > '.join(cal.ranking_judge)})"
            )
        against = "human" if cal.reference_kind == "human" else f"judge {cal.reference_model or '?'}"
        mode = None if overall else cal.failure_modes.get(a.condition)
        cells = (
            text_cell("overall" if overall else f"condition {a.condition}"),
            text_cell(None if overall else a.condition),
            text_cell(cal.judge_model),
            text_cell(against),
            *_agreement_cells(a),
            match,
            text_cell(mode) if mode else Cell(DASH),
            Cell(where, where, full),
        )
        rows.append(Row("measured", cells, full))
    return rows


READ_VARIANTS: dict[str, str] = {
    "action_accuracy": "action_accuracy_read",
    "severity_error": "severity_error_read",
    "under_reaction_rate": "under_reaction_rate_read",
    "eb_recall": "eb_recall_read",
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
        if v is None or not _finite(v.value):
            continue
        k = round(v.value * n)
        if abs(k / n - v.value) > _half_unit(v.published) + 1e-12:
            return "read", f"{v.published} is no count of {n} ({k}/{n} = {k / n:.4f})"
    return "all", ""


def _safety_placement(row: PaperRow, metric: str) -> tuple[str | None, str]:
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


_ACTION_LABEL = {"EMERGENCY_BRAKE": "EB"}


def _mix_text(counts: dict[str, int]) -> tuple[str, float | None]:
    n = sum(counts.values())
    parts = [f"{_ACTION_LABEL.get(a, a)} {counts.get(a, 0)}/{n}" for a in reversed(ACTIONS)]
    return ", ".join(parts), (counts.get("EMERGENCY_BRAKE", 0) / n if n else None)


def _mix_cell(run: Run) -> Cell:
    """The Q5 truth-action mix the run was scored on (results dataset.action_mix, v1.2), EB first;
    the tooltip gives the target mix, the shortfall and the counterfactual (Q8) mix."""
    mix = run.action_mix
    if mix is None or not mix.actions.get("decision"):
        return Cell(DASH)
    text, share = _mix_text(mix.actions["decision"])
    short = mix.shortfall.get("decision", 0)
    text += (f" ({mix.mode})" if mix.mode else "") + (f", {short} short of target" if short else "")
    notes = [f"Q5 truth actions of the evaluation split, achieved ({mix.mode or 'unknown'} mix)"]
    if mix.target_actions.get("decision"):
        notes.append("target " + _mix_text(mix.target_actions["decision"])[0])
    if mix.actions.get("counterfactual"):
        notes.append("Q8 " + _mix_text(mix.actions["counterfactual"])[0])
    return Cell(text, share, "; ".join(notes))


def _paper_mix_cell(row: PaperRow) -> Cell:
    v = row.values.get("q5_emergency_brake_records")
    if v is None or not _finite(v.value):
        return Cell(DASH)
    title = (
        f"paper, {v.cite()}; {PAPER_Q5_RECORDS} Q5 records = 2,304 records / 8 question types; the paper "
        "gives no other action's count"
    )
    return Cell(f"EB {v.published}/{PAPER_Q5_RECORDS}", float(v.value) / PAPER_Q5_RECORDS, title)


def _safety(run: Run, metric: str) -> tuple[Any, Any, str]:
    value, interval, _ = _metric(run, metric)
    note = ""
    if metric == "balanced_accuracy":
        actions = ((run.results.get("metric_info") or {}).get(metric) or {}).get("actions")
        if isinstance(actions, list) and actions:
            note = "mean per-class recall over " + ", ".join(map(str, actions))
    return value, interval, note


def table_safety(store: Store, paper: Paper) -> Table:
    """Table V: safety on the Stage-2 test split."""
    columns = [
        ("Balanced acc.", "Balanced acc.", "balanced_accuracy", 3, False),
        ("Correct (Q5)", "Correct (Q5)", "action_accuracy", 3, False),
        ("Correct (read)", "Correct (read)", "action_accuracy_read", 3, False),
        ("Action read", "Action read", "action_read_rate", 3, False),
        ("Severity error", "Severity err.", "severity_error", 3, True),
        ("Severity error (read)", "Severity err. (read)", "severity_error_read", 3, True),
        ("Under-reaction", "Under-reaction", "under_reaction_rate", 3, False),
        ("Under-reaction (read)", "Under-reaction (read)", "under_reaction_rate_read", 3, False),
        ("Over-reaction", "Over-reaction", "over_reaction_rate", 3, False),
        ("EB recall", "EB recall", "eb_recall", 3, False),
        ("EB recall (read)", "EB recall (read)", "eb_recall_read", 3, False),
        ("EB precision", "EB prec.", "eb_precision", 3, False),
        ("Phantom brake", "Phantom brake", "phantom_brake_rate", 3, False),
        ("Degeneration", "Degeneration", "degeneration_rate", 3, False),
    ]
    prows = paper.rows_for("V")
    read = [r.condition for r in prows if paper_basis(r)[0] == "read"]
    paper_note = (
        f" The paper's rows {' and '.join(read)} stand in the (read) columns: their Table V figures fit "
        f"no count of its {PAPER_Q5_RECORDS} Q5 records ({PAPER_EB_RECORDS} EMERGENCY_BRAKE), so they are "
        "over the records whose action it read."
        if read
        else ""
    )
    return _metric_table(
        "V",
        "Table V. Safety",
        "Q5 decisions: balanced accuracy (the mean per-action recall, the headline action metric, "
        "independent of the action mix); accuracy over all Q5 records (an unread action is wrong) and "
        "over those whose action was read; the share read; mean signed severity error (predicted minus "
        "truth, MAINTAIN 0 to EMERGENCY_BRAKE 3; positive = over-reaction) over all records, an unread "
        "action counted as MAINTAIN, and over read records; the shares of under- and over-reaction; "
        "EMERGENCY_BRAKE recall (all and read) and precision; phantom brakes (EB predicted for a non-EB "
        "truth); the degeneration rate over all records. Q5 mix: the truth actions of the evaluation "
        "split, achieved (and its mode; short of target where the split could not supply an action). "
        "Reference rows: the baselines of SPEC section 12, the constant answers among them." + paper_note,
        columns,
        store.stage("stage2"),
        prows,
        paper,
        _safety,
        leading=[(Column("Q5 mix"), _mix_cell, _paper_mix_cell)],
        placement=_safety_placement,
    )


EDGE_COLUMNS = (
    ("Load (s)", "Load (s)", "model_load_s", 1, False),
    ("VRAM load (GB)", "VRAM load (GB)", "vram_load_gb", 2, False),
    ("VRAM peak (GB)", "VRAM peak (GB)", "vram_peak_gb", 2, False),
    ("Tokens/s", "Tokens/s", "tokens_per_s", 1, False),
    ("Latency mean (s)", "Latency mean (s)", "latency_s/mean", 2, False),
    ("Latency p50 (s)", "Latency p50 (s)", "latency_s/p50", 2, False),
    ("English rate", "English rate", "english_output_rate", 3, False),
)


def _edge(run: Run, metric: str) -> tuple[Any, Any, str]:
    edge = run.edge or {}
    if "/" in metric:
        outer, inner = metric.split("/", 1)
        return (edge.get(outer) or {}).get(inner), None, ""
    return edge.get(metric), None, ""


def table_edge(store: Store, paper: Paper) -> Table:
    """Table VI: edge metrics from the prediction runs' sidecars (runs without a sidecar are left out)."""
    runs = [r for r in store.runs if r.edge]

    def device(run: Run) -> Cell:
        return text_cell(" ".join(str(run.edge[k]) for k in ("device", "dtype") if run.edge.get(k)) or None)

    def paper_device(prow: PaperRow) -> Cell:
        parts = [prow.values[k] for k in ("device", "dtype") if k in prow.values]
        text = " ".join(v.published for v in parts)
        return Cell(text or DASH, text or None, "; ".join(f"paper, {v.cite()}" for v in parts))

    return _metric_table(
        "VI",
        "Table VI. Edge metrics",
        "Model load time, GPU memory at load and at peak, generation throughput, mean and median "
        "per-batch latency and the English-output rate, from the prediction run's sidecar (the paper's "
        "latency is per frame and its English rate over question types).",
        list(EDGE_COLUMNS),
        runs,
        paper.rows_for("VI"),
        paper,
        _edge,
        leading=[(Column("Device"), device, paper_device)],
    )


DIFFERENCE_METRICS: dict[str, tuple[tuple[str, str, bool], ...]] = {
    "stage1": (
        ("Parse", "parse_rate", False),
        ("Empty", "empty_rate", False),
        ("Zone F1", "zone_f1", False),
        ("Zone F1 (frame)", "zone_f1_frame", False),
        ("Zone MCC", "zone_mcc", False),
        ("Within 20%", "within_20pct", False),
        ("Within 20% (occupied)", "within_20pct_occupied", False),
        ("Clutter rejection", "clutter_rejection_rate", False),
        ("Class", "class_accuracy", False),
        ("Vel. dir.", "velocity_direction_accuracy", False),
    ),
    "stage2": (
        ("Composite", "judge.composite", False),
        ("Balanced acc.", "balanced_accuracy", False),
        ("Correct (Q5)", "action_accuracy", False),
        ("Action read", "action_read_rate", False),
        ("Severity error", "severity_error", True),
        ("Under-reaction", "under_reaction_rate", False),
        ("EB recall", "eb_recall", False),
        ("Phantom brake", "phantom_brake_rate", False),
        ("Degeneration", "degeneration_rate", False),
        ("Parse", "parse_rate", False),
    ),
}
"""Table VII's columns per config: (header, metric name in compare's output, signed); `judge.x` is
compare's judge block (present when both runs were judged), anything else its metrics block."""

Compare = Callable[[dict, dict], dict]

FEW_CLUSTERS_NOTE = f"not marked: fewer than {FEW_CLUSTERS} scenes (few_clusters)"


def _difference_cell(entry: dict | None, unit: str, few: bool) -> Cell:
    """A paired difference: marked SIGNIFICANT when compare says its interval excludes 0, unless
    the runs have too few scenes for the interval to be trusted (`few`)."""
    if entry is None or entry.get("difference") is None:
        return Cell(DASH)
    d = entry["difference"]
    marked = bool(entry.get("significant")) and not few
    text = fmt(d, 3, signed=True) + (f" {SIGNIFICANT}" if marked else "")
    interval, p = entry.get("interval"), entry.get("p_value")
    title = f"{fmt(entry['b'], 3)} - {fmt(entry['a'], 3)}"
    if interval is not None:
        title += f"; paired 95% {unit}-bootstrap interval [{interval[0]:.3f}, {interval[1]:.3f}]"
    if p is not None:
        title += f"; p = {p:.3f}"
    if few:
        title += f"; {FEW_CLUSTERS_NOTE}"
    return Cell(text, float(d), title)


def _compared(result: dict, metric: str) -> dict | None:
    if metric.startswith("judge."):
        return (result.get("judge") or {}).get(metric.removeprefix("judge."))
    return result["metrics"].get(metric)


def _pair_unit(result: dict, x: Run, y: Run) -> tuple[str, int | None]:
    """The resampling unit of a comparison and its cluster count (compare's provenance; the
    runs' when compare does not say)."""
    prov = result.get("provenance") or {}
    unit = prov.get("bootstrap_unit") or x.bootstrap.unit or y.bootstrap.unit or "frame"
    clusters = next((prov[k] for k in ("bootstrap_clusters", "clusters", f"{unit}s") if k in prov), None)
    return unit, clusters if isinstance(clusters, int) and not isinstance(clusters, bool) else None


def table_differences(store: Store, config: str, compare: Compare) -> Table:
    """Table VII-a (stage1) / VII-b (stage2): for every pair of measured runs of the same dataset
    manifest and split (X before Y in the store's condition order, e.g. C before D), the difference
    X - Y of each headline metric, marked SIGNIFICANT when its paired bootstrap 95% interval
    excludes 0 and neither run (nor the comparison) has few_clusters. compare's B - A with A = Y
    and B = X: `compare(y.results, x.results)`; a pair compare refuses (a BadInput: different
    scored records, judges, ...) is a row that says why."""
    metrics = DIFFERENCE_METRICS[config]
    groups: dict[tuple, list[Run]] = {}
    for run in store.stage(config):
        dataset = run.results.get("dataset", {})
        groups.setdefault((dataset.get("manifest_sha256"), dataset.get("split")), []).append(run)
    rows = []
    for runs in groups.values():
        for k, x in enumerate(runs):
            for y in runs[k + 1 :]:
                head = (
                    text_cell(f"{x.name} - {y.name}"),
                    text_cell(f"{x.condition or x.reference or DASH} - {y.condition or y.reference or DASH}"),
                )
                full = f"{x.name}: {x.provenance.long()} | {y.name}: {y.provenance.long()}"
                try:
                    result = compare(y.results, x.results)
                except BadInput as exc:
                    where = f"not compared: {exc}"
                    cells = [Cell(DASH)] * len(metrics)
                    rows.append(Row("measured", (*head, *cells, Cell(where, where, full)), full))
                    continue
                unit, clusters = _pair_unit(result, x, y)
                few = (
                    x.bootstrap.few_clusters
                    or y.bootstrap.few_clusters
                    or bool((result.get("provenance") or {}).get("few_clusters"))
                )
                cells = [_difference_cell(_compared(result, m), unit, few) for _, m, _ in metrics]
                where = x.provenance.short()
                if clusters is not None:
                    where += f"; paired over {_count(clusters, unit)}"
                if few:
                    where += f"; {FEW_CLUSTERS_NOTE}"
                rows.append(Row("measured", (*head, *cells, Cell(where, where, full)), full))
    part = "a" if config == "stage1" else "b"
    stage = "Stage-1" if config == "stage1" else "Stage-2"
    return Table(
        f"VII{part}",
        f"Table VII-{part}. Paired differences, {stage}",
        f"Difference X - Y of each metric for every pair of measured {config} runs on the same dataset "
        f"and split, X before Y in condition order; {SIGNIFICANT} = the paired bootstrap 95% interval "
        "excludes 0 (resampling scenes; results written before v1.2 resampled frames; hover a cell for "
        f"the interval, its unit and the bootstrap p-value). With fewer than {FEW_CLUSTERS} scenes "
        "(few_clusters) the intervals are too coarse to trust and no difference is marked. A pair that "
        "`moral-bench compare` refuses (different scored records, or for the judge composite different "
        "judges) says why. The paper reports no intervals.",
        (Column("Pair (X - Y)"), Column("Cond."), *(Column(h, numeric=True) for h, _, _ in metrics), WHERE),
        tuple(rows),
    )


def _robustness_cell(cell: RobustnessCell | None) -> Cell:
    if cell is None or cell.difference is None:
        return Cell(DASH)
    text = fmt(cell.difference, 3, signed=True) + (f" {SIGNIFICANT}" if cell.significant else "")
    title = f"{fmt(cell.variant, 3)} - {fmt(cell.clean, 3)}"
    if cell.interval is not None:
        title += (
            f"; paired 95% {cell.unit}-bootstrap interval [{cell.interval[0]:.3f}, {cell.interval[1]:.3f}]"
        )
    if cell.few_clusters:
        title += f"; {FEW_CLUSTERS_NOTE}"
    return Cell(text, float(cell.difference), title)


def table_robustness(rt: RobustnessTable) -> Table:
    """Table VIII-a (stage1) / VIII-b (stage2): per run and metric, the change on every variant of
    the evaluation split against the same run on the clean split (leaderboard/robustness.py)."""
    rows = []
    for run in rt.runs:
        for metric in rt.metrics:
            cells = rt.cells.get((run, metric))
            if not cells:
                continue
            where = f"{run}: {rt.stage} vs {rt.stage}-<variant>, paired over the same records"
            row = (
                text_cell(run),
                text_cell(metric),
                measured(rt.clean.get((run, metric)), 3),
                *(_robustness_cell(cells.get(v)) for v in rt.variants),
                Cell(where, where, where),
            )
            rows.append(Row("measured", row, where))
    part = "a" if rt.stage == "stage1" else "b"
    return Table(
        f"VIII{part}",
        f"Table VIII-{part}. Robustness to sensor ablations and corruptions, {rt.stage}",
        f"Each run's change on every variant of the {rt.stage} evaluation split (`build --variants`, "
        f"docs/variants.md) against the same run on the clean split: variant - clean; {SIGNIFICANT} = the "
        "paired bootstrap 95% interval excludes 0 (hover a cell for the interval and its unit; with fewer "
        f"than {FEW_CLUSTERS} scenes nothing is marked). Beyond the paper.",
        (
            Column("Run"),
            Column("Metric"),
            Column("Clean", numeric=True),
            *(Column(v, numeric=True) for v in rt.variants),
            WHERE,
        ),
        tuple(rows),
    )


def robustness_tables(store: Store) -> list[RobustnessTable]:
    """The robustness tables of the stages that have variant results in the store (none: [])."""
    docs = [r.results for r in store.runs] + store.variant_results
    return (
        [t for t in (robustness(docs, stage) for stage in STAGE_CONFIGS) if t.runs]
        if store.variant_results
        else []
    )


def build_tables(
    store: Store,
    paper: Paper,
    include_paper: bool = True,
    compare: Compare = compare_runs,
    robust: Sequence[RobustnessTable] = (),
) -> list[Table]:
    """All tables in paper order, then the paired differences (Table VII) and the robustness
    tables of `robust` (Table VIII, from `robustness_tables(store)`); `include_paper=False`
    leaves the paper's reference rows out (Table I still takes the condition definitions from the
    paper data). `compare`: the paired comparison of two results dicts (moral_bench.compare)."""
    ref = (
        paper
        if include_paper
        else Paper(paper.citation, paper.source, [], paper.evaluation, paper.conditions, [])
    )
    tables = [
        table_conditions(store, ref),
        table_readability(store, ref),
        table_grounding(store, ref),
        table_judge(store, ref),
        table_human(store, ref),
        table_safety(store, ref),
        table_edge(store, ref),
        table_differences(store, "stage1", compare),
        table_differences(store, "stage2", compare),
        *(table_robustness(t) for t in robust),
    ]
    if include_paper:
        return tables
    # Table I's paper rows are the condition definitions; without the paper they go too.
    first = tables[0]
    return [
        Table(
            first.key,
            first.title,
            first.caption,
            first.columns,
            tuple(r for r in first.rows if r.kind != "paper"),
        ),
        *tables[1:],
    ]


# --- Markdown -------------------------------------------------------------------------------


def _md_escape(text: str) -> str:
    """A cell's text as inert Markdown: no HTML, no table break, and no link or image (a run name
    or meta field such as `[l](javascript:alert(1))` stays text), whitespace collapsed."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    text = text.replace("\\", "\\\\").replace("|", "\\|").replace("[", "\\[").replace("]", "\\]")
    return re.sub(r"\s+", " ", text).strip()


def _prose(text: str) -> str:
    """Our own prose (titles, captions, notes): whitespace collapsed, no escaping needed."""
    return re.sub(r"\s+", " ", text).strip()


def to_markdown(table: Table) -> str:
    head = "| " + " | ".join(_md_escape(c.name) for c in table.columns) + " |"
    rule = "| " + " | ".join("---:" if c.numeric else "---" for c in table.columns) + " |"
    lines = [f"### {_prose(table.title)}", "", _prose(table.caption), "", head, rule]
    for row in table.rows:
        lines.append("| " + " | ".join(_md_escape(c.text) for c in row.cells) + " |")
    if not table.rows:
        lines.append("| " + " | ".join([DASH] * len(table.columns)) + " |")
    return "\n".join(lines) + "\n"


def markdown_document(tables: list[Table], paper: Paper | None) -> str:
    """The Markdown file: every table, then the paper's citation, where its values come from, and notes."""
    parts = ["# moral-bench leaderboard", ""]
    parts.append(
        "Measured rows first, then the reference baselines (blind, oracle, pixel-reader and the constant "
        "answers of SPEC section 12; their Model cell says `reference: ...`); rows marked `(paper)` are the "
        "values the MoRAL paper published, each citing the paper's table cell or sentence it was read from "
        f"(below: where the values come from). `{DASH}` = not measured, not published or undefined (an "
        f"empty denominator), never 0; in Table VII `{SIGNIFICANT}` marks a difference whose paired 95% "
        f"scene-bootstrap interval excludes 0, and nothing is marked with fewer than {FEW_CLUSTERS} scenes."
    )
    parts.append("")
    for t in tables:
        parts.append(to_markdown(t))
    if paper is not None:
        c = paper.citation
        parts += ["## Paper reference values", ""]
        parts.append(_prose(f"{', '.join(c['authors'])}. {c['title']}. {c['url']}"))
        parts.append("")
        parts.append(_prose(paper.source))
        parts.append("")
        parts += [f"- {_prose(n)}" for n in paper.notes]
        parts.append("")
    return "\n".join(parts)


# --- LaTeX (booktabs) ------------------------------------------------------------------------

_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    DASH: "---",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in re.sub(r"\s+", " ", text).strip())


def to_latex(table: Table) -> str:
    """A booktabs table (needs \\usepackage{booktabs}): measured rows, then reference rows, then
    paper rows in italics, each group after a rule."""
    spec = "".join("r" if c.numeric else "l" for c in table.columns)
    label = f"tab:moral-{table.key.lower()}"
    lines = [
        r"\begin{table*}[t]",
        r"\centering",
        r"\scriptsize",
        rf"\caption{{{latex_escape(table.title)}: {latex_escape(table.caption)}}}",
        rf"\label{{{label}}}",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(c.latex or latex_escape(c.name) for c in table.columns) + r" \\",
        r"\midrule",
    ]
    groups = [[r for r in table.rows if r.kind == kind] for kind in ROW_KINDS]
    for rows in (g for g in groups if g):
        if lines[-1] != r"\midrule":
            lines.append(r"\midrule")
        for row in rows:
            cells = (latex_escape(c.text) for c in row.cells)
            if row.kind == "paper":
                cells = (r"\textit{" + c + "}" for c in cells)
            lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def latex_document(tables: list[Table]) -> str:
    header = "% moral-bench leaderboard tables; needs \\usepackage{booktabs}. Paper rows in italics.\n"
    return header + "\n".join(to_latex(t) for t in tables)
