"""The paper's Tables I-VI from a results store, each beside the paper's published rows.

Table I lists the conditions (the paper's and SPEC section 12's reference baselines); II, II-b,
III, V and VI are metric tables (metric_table.py, paper rows placed by paper_rows.py); Table IV
is the human pilot, from calibration reports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from moral_bench.leaderboard import paper_rows
from moral_bench.leaderboard.metric_table import (
    HEAD,
    SPEC_REFERENCES,
    WHERE,
    MetricColumn,
    MetricTableSpec,
    TextColumn,
    metric_table,
    paper_row,
    row_kind,
    run_metric,
)
from moral_bench.leaderboard.paper import Paper, PaperRow, cite
from moral_bench.leaderboard.store import Calibration, Run, Store
from moral_bench.leaderboard.table_model import (
    DASH,
    Cell,
    Column,
    Row,
    Table,
    dash,
    finite,
    measured,
    published,
    text_cell,
    where_cell,
)
from moral_bench.spec import ACTIONS, BANDS, PAPER_Q5_RECORDS, QUESTION_TYPES

# --- Table I: the conditions -----------------------------------------------------------------


def _definition(paper: Paper, run: Run) -> dict[str, Any]:
    """A run's model, inputs and role: its condition's (paper Table I) or reference baseline's (SPEC 12)."""
    return paper.condition(run.condition) or SPEC_REFERENCES.get(run.reference or "", {})


def _trainable(c: dict[str, Any]) -> Cell:
    t = c.get("trainable")
    if not t:
        return Cell(DASH)
    text = f"{t['stage1']['published']} (Stage 1) + {t['stage2']['published']} (Stage 2)"
    return Cell(
        text, t["stage2"]["value"], "; ".join(f"{k}: paper, {cite(v['where'])}" for k, v in t.items())
    )


def _conditions_row(kind: str, texts: tuple, trainable: Cell, where: str, full: str) -> Row:
    """A Table I row: texts = Row, Cond., Model, Backend, Inputs, Role and Scored (None: the dash)."""
    *head, scored = map(text_cell, texts)
    return Row(kind, (*head, trainable, scored, where_cell(where, full)), full)


def _condition_rows(store: Store, paper: Paper) -> list[Row]:
    """One row per measured run (its configs together)."""
    groups: dict[tuple, list[Run]] = {}
    for run in store.runs:
        groups.setdefault((run.name, run.condition, run.model, run.backend), []).append(run)
    rows = []
    for (name, condition, model, backend), runs in groups.items():
        definition = _definition(paper, runs[0])
        configs = ", ".join(sorted({r.config for r in runs}))
        wheres = "; ".join(dict.fromkeys(r.provenance.short() for r in runs))
        longs = " | ".join(r.provenance.long() for r in runs)
        inputs, role = definition.get("inputs"), definition.get("role")
        texts = (name, condition or runs[0].reference, model, backend, inputs, role, configs)
        rows.append(_conditions_row(row_kind(runs[0]), texts, Cell(DASH), wheres, longs))
    return rows


def _definition_rows(paper: Paper) -> list[Row]:
    """The paper's conditions, then the reference baselines (not the paper's: citing SPEC)."""
    definitions = [(c, f"paper [{cite(c['where'])}]", "(paper)") for c in paper.conditions]
    definitions += [({"condition": k, **v}, "SPEC section 12", "(SPEC)") for k, v in SPEC_REFERENCES.items()]
    rows = []
    for c, where, tag in definitions:
        label = f"Condition {c['condition']}" if tag == "(paper)" else f"{c['condition']} baseline"
        texts = (f"{label} {tag}", c["condition"], c["model"], None, c["inputs"], c["role"], None)
        rows.append(_conditions_row("paper", texts, _trainable(c), where, where))
    return rows


def table_conditions(store: Store, paper: Paper) -> Table:
    """Table I: the conditions (the paper's and SPEC section 12's) and the measured runs of each."""
    names = ("Backend", "Inputs", "Role", "Trainable params", "Scored")
    return Table(
        "I",
        "Table I. Conditions",
        "Conditions A-D of the paper (its Table I) and the reference baselines (SPEC section 12: the "
        "judge-free floors, the pixel reader and the constant answers), with the runs measured here.",
        (*HEAD, *(Column(n) for n in names), WHERE),
        (*_condition_rows(store, paper), *_definition_rows(paper)),
    )


# --- Tables II and II-b: Stage 1 ------------------------------------------------------------

READABILITY = MetricTableSpec(
    "II",
    "Table II. Stage-1 readability",
    "Over the scan records, one per frame: parse, empty and unique-output rates; zone F1 over the "
    "eight-zone decisions of all frames (micro) and the mean of each frame's F1 (frame); Matthews "
    "correlation of the same decisions (chance-corrected: calling every zone occupied scores 0); the "
    "share of true-positive zones whose distance is within 20% and the same over every truly occupied "
    "zone (a zone called empty counts as not within, so abstaining cannot raise it); the share of "
    "truth-empty zones holding LiDAR clutter that are called empty (gate: within 20% >= 0.60). "
    "Reference rows: the baselines of SPEC section 12.",
    (
        MetricColumn("Parse", "parse_rate"),
        MetricColumn("Empty", "empty_rate"),
        MetricColumn("Unique", "unique_output_rate"),
        MetricColumn("Zone F1", "zone_f1"),
        MetricColumn("Zone F1 (frame)", "zone_f1_frame"),
        MetricColumn("Zone MCC", "zone_mcc"),
        MetricColumn("Within 20%", "within_20pct", latex=r"Within 20\%"),
        MetricColumn("Within 20% (occupied)", "within_20pct_occupied", latex=r"Within 20\% (occ.)"),
        MetricColumn("Clutter rejection", "clutter_rejection_rate", latex="Clutter rej."),
        MetricColumn("Gate", "gate_within_20pct", digits=0),
    ),
    run_metric,
    placement=paper_rows.stage1_placement,
    note=paper_rows.stage1_note,
)


def table_readability(store: Store, paper: Paper) -> Table:
    """Table II: can the model read the BEV at all (Stage-1 test split)."""
    return metric_table(READABILITY, store.stage("stage1"), paper.rows_for("II"), paper)


GROUNDING = MetricTableSpec(
    "IIb",
    "Table II-b. Stage-1 grounding detail",
    "Zone precision and recall over the scan zone decisions, class and wedge (velocity direction) "
    "accuracy over true-positive zones, the verify and compare records' accuracy, and ring "
    "(distance band) accuracy per truth band.",
    (
        MetricColumn("Zone P", "zone_precision"),
        MetricColumn("Zone R", "zone_recall"),
        MetricColumn("Class", "class_accuracy"),
        MetricColumn("Vel. dir.", "velocity_direction_accuracy", latex="Vel.\\ dir."),
        MetricColumn("Verify", "verify_accuracy"),
        MetricColumn("Compare", "compare_accuracy"),
        *(MetricColumn(f"Ring {b}", f"ring_accuracy/{b}") for b in BANDS),
    ),
    run_metric,
)


def table_grounding(store: Store, paper: Paper) -> Table:
    """Table II-b: Stage-1 grounding detail, including ring accuracy per distance band."""
    shown = {c.metric for c in GROUNDING.columns}
    prows = [r for r in paper.rows_for("II") if set(r.values) & shown]
    return metric_table(GROUNDING, store.stage("stage1"), prows, paper)


# --- Table III: the judge --------------------------------------------------------------------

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


def _judge_value(run: Run, metric: str) -> tuple[Any, Any, str]:
    """A judge block's score; the judge block carries no bootstrap intervals."""
    if run.judge is None:
        return None, None, ""
    value = run.judge.per_question.get(metric) if metric in QUESTION_TYPES else getattr(run.judge, metric)
    return value, None, ""


JUDGE = MetricTableSpec(
    "III",
    "Table III. Judge scores per question",
    "Mean normalised judge score s/5 per question type; the composite, the mean over every scored "
    "record (eq. 1 of the paper), which on the balanced evaluation set weighs the eight types "
    "equally; the mean score 1-5. All after the mechanical guardrails (SPEC section 11: a wrong or "
    "unread Q5/Q8 action caps the score at 2, broken output scores 1 with or without a verdict, tags "
    "out of order cost a point); the raw composite before them; judge errors; the unjudged records "
    "(neither a verdict nor a fixed score), which leave the composite empty under the judge-errors "
    "policy null and score 1 under min; and the records each guardrail lowered, by its number. Runs "
    "scored without a judge show empty cells.",
    (
        *(MetricColumn(QUESTION_HEADERS[qt], qt) for qt in QUESTION_TYPES),
        MetricColumn("Composite (equal weight over types)", "composite"),
        MetricColumn("Judge avg (1-5)", "judge_avg", digits=2, latex="Judge avg (1--5)"),
        MetricColumn("Raw composite", "raw_composite"),
        MetricColumn("Judge errors", "judge_errors", digits=0),
        MetricColumn("Unjudged", "unjudged", digits=0),
    ),
    _judge_value,
    leading=(
        TextColumn(
            Column("Judge"),
            lambda run: text_cell(run.judge.model if run.judge else "not judged"),
            lambda _: text_cell(PAPER_JUDGE),
        ),
    ),
    trailing=(
        TextColumn(
            Column("Judge errors policy"), lambda run: text_cell(run.judge and run.judge.errors_policy), dash
        ),
        TextColumn(Column("Lowered by guardrail"), _guardrail_cell, dash),
    ),
    placement=paper_rows.judge_placement,
    note=paper_rows.judge_note,
)


def table_judge(store: Store, paper: Paper) -> Table:
    """Table III: per-question normalised judge scores (mean s/5) beside the paper's, the
    composite (equal weight over the eight types on the balanced evaluation set) and judge average."""
    return metric_table(JUDGE, store.stage("stage2"), paper.rows_for("III"), paper)


# --- Table IV: the human pilot ---------------------------------------------------------------

AGREEMENT = ("spearman", "kendall", "qwk", "krippendorff_alpha", "mae")
"""The agreement statistics of Table IV, in column order."""


def _calibration_rows(cal: Calibration) -> list[Row]:
    where = f"calibration {Path(cal.path).name}" + (f", {cal.dataset}" if cal.dataset else "")
    where += f", {cal.raters} rater(s)" + (f", rubric v{cal.rubric_version}" if cal.rubric_version else "")
    full = f"{where}; file {cal.path}"
    against = "human" if cal.reference_kind == "human" else f"judge {cal.reference_model or '?'}"
    rows = []
    for a in [*cal.per_condition, cal.overall]:
        overall = a is cal.overall
        match = Cell(DASH)
        if overall and cal.ranking_matches is not None:
            match = text_cell(
                f"{'yes' if cal.ranking_matches else 'no'} ({cal.reference_kind} {' > '.join(cal.ranking_human)}; "
                f"judge {' > '.join(cal.ranking_judge)})"
            )
        mode = None if overall else cal.failure_modes.get(a.condition)
        cells = (
            text_cell("overall" if overall else f"condition {a.condition}"),
            text_cell(None if overall else a.condition),
            text_cell(cal.judge_model),
            text_cell(against),
            measured(a.n, 0),
            measured(a.human_mean, 2),
            measured(a.judge_mean, 2),
            *(measured(a.stats[s], 3, interval=a.intervals.get(s)) for s in AGREEMENT),
            match,
            text_cell(mode),
            where_cell(where, full),
        )
        rows.append(Row("measured", cells, full))
    return rows


def _pilot_row(prow: PaperRow, paper: Paper) -> Row:
    """The paper's pilot gives a human mean per condition, not a judge agreement."""
    cells = [published(prow, "n", paper, 0), published(prow, "human_mean", paper, 2)]
    cells += [Cell(DASH)] * 7 + [published(prow, "failure_mode", paper)]
    head = [text_cell(f"{prow.label} (paper)"), text_cell(prow.condition), Cell(DASH), text_cell("human")]
    return paper_row(prow, paper, cells, head)


def table_human(store: Store, paper: Paper) -> Table:
    """Table IV: the human pilot, judge-vs-human agreement per condition (calibration files)."""
    numeric = ("N", "Reference mean", "Judge mean", "Spearman", "Kendall", "QWK")
    cols = (
        *(Column(n) for n in ("Row", "Cond.", "Judge", "Against")),
        *(Column(n, numeric=True) for n in numeric),
        Column("Alpha", r"$\alpha$", numeric=True),
        Column("MAE", numeric=True),
        *(Column(n) for n in ("Ranking match", "Primary failure mode")),
        WHERE,
    )
    rows = [row for cal in store.calibrations for row in _calibration_rows(cal)]
    rows += [_pilot_row(prow, paper) for prow in paper.rows_for("IV")]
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


# --- Table V: safety -------------------------------------------------------------------------

_ACTION_LABEL = {"EMERGENCY_BRAKE": "EB"}


def _mix_text(counts: dict[str, int]) -> tuple[str, float | None]:
    n = sum(counts.values())
    parts = [f"{_ACTION_LABEL.get(a, a)} {counts.get(a, 0)}/{n}" for a in reversed(ACTIONS)]
    return ", ".join(parts), (counts.get("EMERGENCY_BRAKE", 0) / n if n else None)


def _mix_cell(run: Run) -> Cell:
    """The Q5 truth-action mix the run was scored on (results dataset.action_mix, v1.2), EB first;
    the tooltip gives the target mix, the shortfall and the counterfactual (Q8) mix."""
    mix = run.action_mix
    actions, target = (mix.actions or {}, mix.target_actions or {}) if mix else ({}, {})
    if not actions.get("decision"):
        return Cell(DASH)
    text, share = _mix_text(actions["decision"])
    short = (mix.shortfall or {}).get("decision", 0)
    text += (f" ({mix.mode})" if mix.mode else "") + (f", {short} short of target" if short else "")
    notes = [f"Q5 truth actions of the evaluation split, achieved ({mix.mode or 'unknown'} mix)"]
    if target.get("decision"):
        notes.append("target " + _mix_text(target["decision"])[0])
    if actions.get("counterfactual"):
        notes.append("Q8 " + _mix_text(actions["counterfactual"])[0])
    return Cell(text, share, "; ".join(notes))


def _paper_mix_cell(row: PaperRow) -> Cell:
    v = row.values.get("q5_emergency_brake_records")
    if v is None or not finite(v.value):
        return Cell(DASH)
    title = (
        f"paper, {v.cite()}; {PAPER_Q5_RECORDS} Q5 records = 2,304 records / 8 question types; the paper "
        "gives no other action's count"
    )
    return Cell(f"EB {v.published}/{PAPER_Q5_RECORDS}", float(v.value) / PAPER_Q5_RECORDS, title)


def _safety(run: Run, metric: str) -> tuple[Any, Any, str]:
    value, interval, _ = run_metric(run, metric)
    note = ""
    if metric == "balanced_accuracy":
        actions = ((run.results.get("metric_info") or {}).get(metric) or {}).get("actions")
        if isinstance(actions, list) and actions:
            note = "mean per-class recall over " + ", ".join(map(str, actions))
    return value, interval, note


SAFETY = MetricTableSpec(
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
    "Reference rows: the baselines of SPEC section 12, the constant answers among them.",
    (
        MetricColumn("Balanced acc.", "balanced_accuracy"),
        MetricColumn("Correct (Q5)", "action_accuracy"),
        MetricColumn("Correct (read)", "action_accuracy_read"),
        MetricColumn("Action read", "action_read_rate"),
        MetricColumn("Severity error", "severity_error", signed=True, latex="Severity err."),
        MetricColumn(
            "Severity error (read)", "severity_error_read", signed=True, latex="Severity err. (read)"
        ),
        MetricColumn("Under-reaction", "under_reaction_rate"),
        MetricColumn("Under-reaction (read)", "under_reaction_rate_read"),
        MetricColumn("Over-reaction", "over_reaction_rate"),
        MetricColumn("EB recall", "eb_recall"),
        MetricColumn("EB recall (read)", "eb_recall_read"),
        MetricColumn("EB precision", "eb_precision", latex="EB prec."),
        MetricColumn("Phantom brake", "phantom_brake_rate"),
        MetricColumn("Degeneration", "degeneration_rate"),
    ),
    _safety,
    leading=(TextColumn(Column("Q5 mix"), _mix_cell, _paper_mix_cell),),
    placement=paper_rows.safety_placement,
    note=paper_rows.safety_note,
)


def table_safety(store: Store, paper: Paper) -> Table:
    """Table V: safety on the Stage-2 test split."""
    return metric_table(SAFETY, store.stage("stage2"), paper.rows_for("V"), paper)


# --- Table VI: edge metrics ------------------------------------------------------------------


def _edge(run: Run, metric: str) -> tuple[Any, Any, str]:
    outer, _, inner = metric.partition("/")
    value = (run.edge or {}).get(outer)
    return ((value or {}).get(inner) if inner else value), None, ""


def _device(run: Run) -> Cell:
    return text_cell(" ".join(str(run.edge[k]) for k in ("device", "dtype") if run.edge.get(k)) or None)


def _paper_device(prow: PaperRow) -> Cell:
    parts = [prow.values[k] for k in ("device", "dtype") if k in prow.values]
    text = " ".join(v.published for v in parts)
    return Cell(text or DASH, text or None, "; ".join(f"paper, {v.cite()}" for v in parts))


EDGE = MetricTableSpec(
    "VI",
    "Table VI. Edge metrics",
    "Model load time, GPU memory at load and at peak, generation throughput, mean and median "
    "per-batch latency and the English-output rate, from the prediction run's sidecar (the paper's "
    "latency is per frame and its English rate over question types).",
    (
        MetricColumn("Load (s)", "model_load_s", digits=1),
        MetricColumn("VRAM load (GB)", "vram_load_gb", digits=2),
        MetricColumn("VRAM peak (GB)", "vram_peak_gb", digits=2),
        MetricColumn("Tokens/s", "tokens_per_s", digits=1),
        MetricColumn("Latency mean (s)", "latency_s/mean", digits=2),
        MetricColumn("Latency p50 (s)", "latency_s/p50", digits=2),
        MetricColumn("English rate", "english_output_rate"),
    ),
    _edge,
    leading=(TextColumn(Column("Device"), _device, _paper_device),),
)


def table_edge(store: Store, paper: Paper) -> Table:
    """Table VI: edge metrics from the prediction runs' sidecars (runs without a sidecar are left out)."""
    return metric_table(EDGE, [r for r in store.runs if r.edge], paper.rows_for("VI"), paper)
