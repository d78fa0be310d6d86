"""Tables beyond the paper's: VII, paired differences between measured runs, and VIII, each
run's change on the variants of its evaluation split (leaderboard/robustness.py).

A difference is marked SIGNIFICANT where its paired bootstrap 95% interval excludes 0 (SPEC
section 10), except where either run has fewer than FEW_CLUSTERS scenes (`few_clusters`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from moral_bench.errors import BadInput
from moral_bench.leaderboard import robustness as rb
from moral_bench.leaderboard.metric_table import WHERE
from moral_bench.leaderboard.store import RUN_CONFIGS, Run, Store
from moral_bench.leaderboard.table_model import (
    DASH,
    SIGNIFICANT,
    Cell,
    Column,
    Row,
    Table,
    count,
    fmt,
    measured,
    text_cell,
    where_cell,
)
from moral_bench.spec import FEW_CLUSTERS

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


def _paired_difference(cell: rb.Cell | None, p_value: float | None = None) -> Cell:
    """A paired difference new - old (variant - clean, or X - Y), marked SIGNIFICANT as the cell says;
    the tooltip gives both values, the interval with its unit, the p-value and why nothing is marked."""
    if cell is None or cell.difference is None:
        return Cell(DASH)
    text = fmt(cell.difference, 3, signed=True) + (f" {SIGNIFICANT}" if cell.significant else "")
    title = f"{fmt(cell.variant, 3)} - {fmt(cell.clean, 3)}"
    if cell.interval is not None:
        lo, hi = cell.interval
        title += f"; paired 95% {cell.unit}-bootstrap interval [{lo:.3f}, {hi:.3f}]"
    if p_value is not None:
        title += f"; p = {p_value:.3f}"
    if cell.few_clusters:
        title += f"; {FEW_CLUSTERS_NOTE}"
    return Cell(text, float(cell.difference), title)


def _difference_cell(entry: dict | None, unit: str, few: bool) -> Cell:
    """compare's entry of one metric (B - A) with its p-value."""
    return _paired_difference(rb.paired_cell(entry, unit, few), (entry or {}).get("p_value"))


def _compared(result: dict, metric: str) -> dict | None:
    if metric.startswith("judge."):
        return (result.get("judge") or {}).get(metric.removeprefix("judge."))
    return result["metrics"].get(metric)


def _pair_unit(result: dict, x: Run, y: Run) -> tuple[str, int | None]:
    """The resampling unit of a comparison and its cluster count (else the runs' unit)."""
    prov = result.get("provenance") or {}
    unit = prov.get("bootstrap_unit") or x.bootstrap.unit or y.bootstrap.unit or "frame"
    clusters = next((prov[k] for k in ("bootstrap_clusters", "clusters", f"{unit}s") if k in prov), None)
    return unit, clusters if isinstance(clusters, int) and not isinstance(clusters, bool) else None


def _pair_row(x: Run, y: Run, metrics: Sequence[tuple[str, str, bool]], compare: Compare) -> Row:
    """X - Y of each metric: compare's B - A with A = Y and B = X; a pair compare refuses (a
    BadInput) is a row of dashes that says why."""
    head = (
        text_cell(f"{x.name} - {y.name}"),
        text_cell(f"{x.condition or x.reference or DASH} - {y.condition or y.reference or DASH}"),
    )
    full = f"{x.name}: {x.provenance.long()} | {y.name}: {y.provenance.long()}"
    try:
        result = compare(y.results, x.results)
    except BadInput as exc:
        cells = [Cell(DASH)] * len(metrics)
        return Row("measured", (*head, *cells, where_cell(f"not compared: {exc}", full)), full)
    unit, clusters = _pair_unit(result, x, y)
    few = x.bootstrap.few_clusters or y.bootstrap.few_clusters or rb.few_clusters(result)
    cells = [_difference_cell(_compared(result, m), unit, few) for _, m, _ in metrics]
    where = x.provenance.short()
    if clusters is not None:
        where += f"; paired over {count(clusters, unit)}"
    if few:
        where += f"; {FEW_CLUSTERS_NOTE}"
    return Row("measured", (*head, *cells, where_cell(where, full)), full)


def table_differences(store: Store, config: str, compare: Compare) -> Table:
    """Table VII-a (stage1) / VII-b (stage2): X - Y of each headline metric for every pair of
    measured runs of the same dataset manifest and split, X before Y in the store's order."""
    metrics = DIFFERENCE_METRICS[config]
    groups: dict[tuple, list[Run]] = {}
    for run in store.stage(config):
        dataset = run.results.get("dataset", {})
        groups.setdefault((dataset.get("manifest_sha256"), dataset.get("split")), []).append(run)
    rows = [
        _pair_row(x, y, metrics, compare)
        for runs in groups.values()
        for k, x in enumerate(runs)
        for y in runs[k + 1 :]
    ]
    part, stage = ("a", "Stage-1") if config == "stage1" else ("b", "Stage-2")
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


def table_robustness(rt: rb.RobustnessTable) -> Table:
    """Table VIII-a (stage1) / VIII-b (stage2) / VIII-c (stage2-temporal): per run and metric, the
    change on every variant of the evaluation split against the clean split."""
    rows = []
    for run, metric, clean, cells in rb.table_rows(rt):
        where = f"{run}: {rt.stage} vs {rt.stage}-<variant>, paired over the same records"
        row = (
            text_cell(run),
            text_cell(metric),
            measured(clean, 3),
            *(_paired_difference(c) for c in cells),
            where_cell(where),
        )
        rows.append(Row("measured", row, where))
    part = {"stage1": "a", "stage2": "b"}.get(rt.stage, "c")  # c: the temporal config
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


def robustness_tables(store: Store) -> list[rb.RobustnessTable]:
    """The robustness tables of the stages that have variant results in the store (none: [])."""
    if not store.variant_results:
        return []
    docs = [r.results for r in store.runs] + store.variant_results
    return [t for t in (rb.robustness(docs, stage) for stage in RUN_CONFIGS) if t.runs]
