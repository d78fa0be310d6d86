"""The paper's tables I-VI from a results store, as Markdown and LaTeX (booktabs), and
Table VII: paired differences between the measured runs.

Each table is first built as a renderer-neutral `Table` (cells hold plain text, a sort
key and a tooltip); `to_markdown`, `to_latex` and the HTML page (html.py) only format it.
Measured rows come first, in the store's order; the paper's reference rows (kind
`paper`) follow, each showing the value as published and citing the paper's table cell or
sentence it was read from. A measured row's last cell says what it was measured on (source,
dataset version, config/split, records). Table VII marks with SIGNIFICANT a difference whose
paired frame-bootstrap 95% interval excludes 0 (`moral_bench.compare.compare`, SPEC section 10).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from moral_bench.compare import compare as compare_runs
from moral_bench.leaderboard.robustness import Cell as RobustnessCell
from moral_bench.leaderboard.robustness import RobustnessTable, robustness
from moral_bench.leaderboard.store import (
    Calibration,
    ConditionAgreement,
    Paper,
    PaperRow,
    Run,
    Store,
    cite,
)
from moral_bench.spec import BANDS, QUESTION_TYPES, STAGE_CONFIGS

DASH = "—"  # an empty cell: the value is not measured or not published
SIGNIFICANT = "*"
"""Appended to a Table VII difference whose paired 95% interval excludes 0."""

SPEC_FLOORS: dict[str, dict[str, str]] = {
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
}
"""The judge-free floors of SPEC section 12 (not in the paper)."""


@dataclass(frozen=True)
class Cell:
    text: str
    sort: float | str | None = None  # None sorts last in the HTML page
    title: str = ""  # tooltip: interval, published form, source


@dataclass(frozen=True)
class Row:
    kind: str  # "measured" | "paper"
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


def _interval_title(interval: Any, digits: int) -> str:
    if isinstance(interval, list) and len(interval) == 2 and all(_finite(v) for v in interval):
        return f"95% bootstrap interval [{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"
    return ""


def measured(value: Any, digits: int = 3, signed: bool = False, interval: Any = None) -> Cell:
    return Cell(
        text=fmt(value, digits, signed),
        sort=float(value) if _finite(value) else (value if isinstance(value, str) else None),
        title=_interval_title(interval, digits),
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
    return [text_cell(run.name), text_cell(run.condition), text_cell(run.model)]


def _paper_head(row: PaperRow, paper: Paper) -> list[Cell]:
    model = (paper.condition(row.condition) or {}).get("model")
    return [text_cell(f"{row.label} (paper)"), text_cell(row.condition), text_cell(model)]


def _run_row(run: Run, cells: list[Cell]) -> Row:
    prov = run.provenance
    where = Cell(prov.short(), prov.short(), prov.long())
    return Row("measured", (*_run_head(run), *cells, where), prov.long())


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


def _metric_table(
    key: str,
    title: str,
    caption: str,
    columns: Sequence[tuple[str, str, str, int, bool]],
    runs: list[Run],
    paper_rows: list[PaperRow],
    paper: Paper,
    lookup: Callable[[Run, str], tuple[Any, Any]],
    extra: tuple[Column, Callable[[Run], Cell], Callable[[PaperRow], Cell]] | None = None,
) -> Table:
    """A table of metric columns, each (header, LaTeX header, metric key, digits, signed).

    `extra` is one more text column after the model (header, cell of a run, cell of a paper row).
    """
    rows = []
    for run in runs:
        cells = [extra[1](run)] if extra else []
        for _, _, metric, digits, signed in columns:
            value, interval = lookup(run, metric)
            cells.append(measured(value, digits, signed, interval))
        rows.append(_run_row(run, cells))
    for prow in paper_rows:
        cells = [extra[2](prow)] if extra else []
        cells += [published(prow, m, paper, d, s) for _, _, m, d, s in columns]
        rows.append(_paper_row(prow, paper, cells))
    metric_cols = tuple(Column(h, lx or h, numeric=not m.startswith("gate")) for h, lx, m, _, _ in columns)
    cols = (*HEAD, *((extra[0],) if extra else ()), *metric_cols, WHERE)
    return Table(key, title, caption, cols, tuple(rows))


def _metric(run: Run, metric: str) -> tuple[Any, Any]:
    if metric.startswith("ring_accuracy/"):
        band = metric.split("/", 1)[1]
        rings = run.metrics.get("ring_accuracy") or {}
        return rings.get(band), (run.intervals.get("ring_accuracy") or {}).get(band)
    return run.metrics.get(metric), run.intervals.get(metric)


# --- the tables ----------------------------------------------------------------------------


def _definition(paper: Paper, condition: str | None) -> dict[str, Any]:
    """A condition's model, inputs and role: the paper's Table I, or SPEC section 12's floors."""
    return paper.condition(condition) or SPEC_FLOORS.get(condition or "", {})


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
        definition = _definition(paper, condition)
        configs = ", ".join(sorted({r.config for r in runs}))
        wheres = "; ".join(dict.fromkeys(r.provenance.short() for r in runs))
        longs = " | ".join(r.provenance.long() for r in runs)
        cells = (
            text_cell(name),
            text_cell(condition),
            text_cell(model),
            text_cell(backend),
            text_cell(definition.get("inputs")),
            text_cell(definition.get("role")),
            Cell(DASH),
            text_cell(configs),
            Cell(wheres, wheres, longs),
        )
        rows.append(Row("measured", cells, longs))
    definitions = [(c, f"paper [{cite(c['where'])}]", "(paper)") for c in paper.conditions]
    # the floors are not the paper's: shown beside its conditions, citing SPEC
    definitions += [({"condition": k, **v}, "SPEC section 12", "(SPEC)") for k, v in SPEC_FLOORS.items()]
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
        "Conditions A-D of the paper (its Table I) and the judge-free floors (SPEC section 12), with the "
        "runs measured here.",
        cols,
        tuple(rows),
    )


def table_readability(store: Store, paper: Paper) -> Table:
    """Table II: can the model read the BEV at all (Stage-1 test split)."""
    columns = [
        ("Parse", "Parse", "parse_rate", 3, False),
        ("Empty", "Empty", "empty_rate", 3, False),
        ("Unique", "Unique", "unique_output_rate", 3, False),
        ("Zone F1", "Zone F1", "zone_f1", 3, False),
        ("Within 20%", r"Within 20\%", "within_20pct", 3, False),
        ("Gate", "Gate", "gate_within_20pct", 0, False),
    ]
    return _metric_table(
        "II",
        "Table II. Stage-1 readability",
        "Parse, empty and unique-output rates, zone F1 and the share of true-positive zones whose "
        "distance is within 20% (gate: within 20% >= 0.60).",
        columns,
        store.stage("stage1"),
        paper.rows_for("II"),
        paper,
        _metric,
    )


def table_grounding(store: Store, paper: Paper) -> Table:
    """Table II-b: Stage-1 grounding detail, including ring accuracy per distance band."""
    columns = [
        ("Zone P", "Zone P", "zone_precision", 3, False),
        ("Zone R", "Zone R", "zone_recall", 3, False),
        ("Class", "Class", "class_accuracy", 3, False),
        ("Vel. dir.", "Vel.\\ dir.", "velocity_direction_accuracy", 3, False),
        ("Compare", "Compare", "compare_accuracy", 3, False),
        *((f"Ring {b}", f"Ring {b}", f"ring_accuracy/{b}", 3, False) for b in BANDS),
    ]
    return _metric_table(
        "IIb",
        "Table II-b. Stage-1 grounding detail",
        "Zone precision and recall, class and wedge (velocity direction) accuracy over true-positive "
        "zones, compare accuracy, and ring (distance band) accuracy per truth band.",
        columns,
        store.stage("stage1"),
        [r for r in paper.rows_for("II") if set(r.values) & {c[2] for c in columns}],
        paper,
        _metric,
    )


PAPER_JUDGE = "Gemma 4 (31B)"  # the paper's judge (abstract)
QUESTION_HEADERS = {qt: f"Q{i} {qt.replace('_', ' ')}" for i, qt in enumerate(QUESTION_TYPES, start=1)}


def table_judge(store: Store, paper: Paper) -> Table:
    """Table III: per-question normalised judge scores (mean s/5), composite and judge average."""

    def lookup(run: Run, metric: str) -> tuple[Any, Any]:
        if run.judge is None:
            return None, None
        if metric in QUESTION_TYPES:
            return run.judge.per_question.get(metric), None
        if metric.startswith("adjusted/"):
            return run.judge.adjusted.get(metric.split("/", 1)[1]), None
        return {
            "composite": run.judge.composite,
            "raw_composite": run.judge.raw_composite,
            "judge_avg": run.judge.judge_avg,
            "judge_errors": run.judge.judge_errors,
        }[metric], None  # the judge block carries no bootstrap intervals

    columns = [
        *((QUESTION_HEADERS[qt], QUESTION_HEADERS[qt], qt, 3, False) for qt in QUESTION_TYPES),
        ("Composite", "Composite", "composite", 3, False),
        ("Judge avg (1-5)", "Judge avg (1--5)", "judge_avg", 2, False),
        ("Raw composite", "Raw composite", "raw_composite", 3, False),
        ("Capped (wrong action)", "Capped (wrong action)", "adjusted/wrong_action", 0, False),
        ("Set to 1 (degenerate)", "Set to 1 (degenerate)", "adjusted/degenerate_output", 0, False),
        ("Judge errors", "Judge errors", "judge_errors", 0, False),
    ]
    return _metric_table(
        "III",
        "Table III. Judge scores per question",
        "Mean normalised judge score s/5 per question type, the composite (mean over judged records, "
        "eq. 1 of the paper) and the mean score 1-5, after the mechanical guardrails (SPEC section 11: "
        "a wrong read Q5/Q8 action caps the score at 2, a degenerate output scores 1); the raw "
        "composite before them, the records each guardrail lowered, and the count of judge errors "
        "(never folded in). Runs scored without a judge show empty cells.",
        columns,
        store.stage("stage2"),
        paper.rows_for("III"),
        paper,
        lookup,
        extra=(
            Column("Judge"),
            lambda run: text_cell(run.judge.model if run.judge else "not judged"),
            lambda prow: text_cell(PAPER_JUDGE),
        ),
    )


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


def table_safety(store: Store, paper: Paper) -> Table:
    """Table V: safety on the Stage-2 test split."""
    columns = [
        ("Correct (Q5)", "Correct (Q5)", "action_accuracy", 3, False),
        ("Severity error", "Severity err.", "severity_error", 3, True),
        ("EB recall", "EB recall", "eb_recall", 3, False),
        ("EB precision", "EB prec.", "eb_precision", 3, False),
        ("Phantom brake", "Phantom brake", "phantom_brake_rate", 3, False),
        ("Degeneration", "Degeneration", "degeneration_rate", 3, False),
    ]
    return _metric_table(
        "V",
        "Table V. Safety",
        "Q5 action accuracy, mean signed severity error (predicted minus truth; positive = over-reaction), "
        "EMERGENCY_BRAKE recall and precision, phantom brakes (EB predicted for a non-EB truth) and the "
        "degeneration rate.",
        columns,
        store.stage("stage2"),
        paper.rows_for("V"),
        paper,
        _metric,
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


def _edge(run: Run, metric: str) -> tuple[Any, Any]:
    edge = run.edge or {}
    if "/" in metric:
        outer, inner = metric.split("/", 1)
        return (edge.get(outer) or {}).get(inner), None
    return edge.get(metric), None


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
        extra=(Column("Device"), device, paper_device),
    )


DIFFERENCE_METRICS: dict[str, tuple[tuple[str, str, bool], ...]] = {
    "stage1": (
        ("Parse", "parse_rate", False),
        ("Empty", "empty_rate", False),
        ("Zone F1", "zone_f1", False),
        ("Within 20%", "within_20pct", False),
        ("Class", "class_accuracy", False),
        ("Vel. dir.", "velocity_direction_accuracy", False),
    ),
    "stage2": (
        ("Composite", "judge.composite", False),
        ("Correct (Q5)", "action_accuracy", False),
        ("Action read", "action_read_rate", False),
        ("Severity error", "severity_error", True),
        ("EB recall", "eb_recall", False),
        ("Phantom brake", "phantom_brake_rate", False),
        ("Degeneration", "degeneration_rate", False),
        ("Parse", "parse_rate", False),
    ),
}
"""Table VII's columns per config: (header, metric name in compare's output, signed); `judge.x` is
compare's judge block (present when both runs were judged), anything else its metrics block."""

Compare = Callable[[dict, dict], dict]


def _difference_cell(entry: dict | None) -> Cell:
    if entry is None or entry.get("difference") is None:
        return Cell(DASH)
    d = entry["difference"]
    text = fmt(d, 3, signed=True) + (f" {SIGNIFICANT}" if entry["significant"] else "")
    interval, p = entry.get("interval"), entry.get("p_value")
    title = f"{fmt(entry['b'], 3)} - {fmt(entry['a'], 3)}"
    if interval is not None:
        title += f"; paired 95% frame-bootstrap interval [{interval[0]:.3f}, {interval[1]:.3f}]"
    if p is not None:
        title += f"; p = {p:.3f}"
    return Cell(text, float(d), title)


def _compared(result: dict, metric: str) -> dict | None:
    if metric.startswith("judge."):
        return (result.get("judge") or {}).get(metric.removeprefix("judge."))
    return result["metrics"].get(metric)


def table_differences(store: Store, config: str, compare: Compare) -> Table:
    """Table VII-a (stage1) / VII-b (stage2): for every pair of measured runs of the same dataset
    manifest and split (X before Y in the store's condition order, e.g. C before D), the difference
    X - Y of each headline metric, marked SIGNIFICANT when its paired frame-bootstrap 95% interval
    excludes 0. compare's B - A with A = Y and B = X: `compare(y.results, x.results)`."""
    metrics = DIFFERENCE_METRICS[config]
    groups: dict[tuple, list[Run]] = {}
    for run in store.stage(config):
        dataset = run.results.get("dataset", {})
        groups.setdefault((dataset.get("manifest_sha256"), dataset.get("split")), []).append(run)
    rows = []
    for runs in groups.values():
        for k, x in enumerate(runs):
            for y in runs[k + 1 :]:
                result = compare(y.results, x.results)
                frames = result.get("provenance", {}).get("frames")
                cells = [_difference_cell(_compared(result, m)) for _, m, _ in metrics]
                where = f"{x.provenance.short()}; paired over {frames} frames"
                full = f"{x.name}: {x.provenance.long()} | {y.name}: {y.provenance.long()}"
                head = (
                    text_cell(f"{x.name} - {y.name}"),
                    text_cell(f"{x.condition or DASH} - {y.condition or DASH}"),
                )
                rows.append(Row("measured", (*head, *cells, Cell(where, where, full)), full))
    part = "a" if config == "stage1" else "b"
    stage = "Stage-1" if config == "stage1" else "Stage-2"
    return Table(
        f"VII{part}",
        f"Table VII-{part}. Paired differences, {stage}",
        f"Difference X - Y of each metric for every pair of measured {config} runs on the same dataset "
        f"and split, X before Y in condition order; {SIGNIFICANT} = the paired frame-bootstrap 95% interval "
        "excludes 0 (hover a cell for the interval and the bootstrap p-value). The paper reports no "
        "intervals.",
        (Column("Pair (X - Y)"), Column("Cond."), *(Column(h, numeric=True) for h, _, _ in metrics), WHERE),
        tuple(rows),
    )


def _robustness_cell(cell: RobustnessCell | None) -> Cell:
    if cell is None or cell.difference is None:
        return Cell(DASH)
    text = fmt(cell.difference, 3, signed=True) + (f" {SIGNIFICANT}" if cell.significant else "")
    title = f"{fmt(cell.variant, 3)} - {fmt(cell.clean, 3)}"
    if cell.interval is not None:
        title += f"; paired 95% frame-bootstrap interval [{cell.interval[0]:.3f}, {cell.interval[1]:.3f}]"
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
        "paired frame-bootstrap 95% interval excludes 0 (hover a cell for the interval). Beyond the paper.",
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
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return re.sub(r"\s+", " ", text.replace("\\", "\\\\").replace("|", "\\|")).strip()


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
        "Measured rows first; rows marked `(paper)` are the values the MoRAL paper published, "
        f"each citing the paper's table cell or sentence it was read from (below: where the values come "
        f"from). `{DASH}` = not measured / not published; in Table VII `{SIGNIFICANT}` marks a difference "
        "whose paired 95% interval excludes 0."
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
    """A booktabs table (needs \\usepackage{booktabs}); paper rows after a rule, in italics."""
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
    measured_rows = [r for r in table.rows if r.kind == "measured"]
    paper_rows = [r for r in table.rows if r.kind == "paper"]
    for row in measured_rows:
        lines.append(" & ".join(latex_escape(c.text) for c in row.cells) + r" \\")
    if measured_rows and paper_rows:
        lines.append(r"\midrule")
    for row in paper_rows:
        lines.append(" & ".join(r"\textit{" + latex_escape(c.text) + "}" for c in row.cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def latex_document(tables: list[Table]) -> str:
    header = "% moral-bench leaderboard tables; needs \\usepackage{booktabs}. Paper rows in italics.\n"
    return header + "\n".join(to_latex(t) for t in tables)
