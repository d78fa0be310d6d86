"""The robustness table: how each run's scores move on every variant of the data.

Rows are runs (grouped by `run.condition`, else `run.name`), columns the variants built with
`build --variants`, and each cell the change variant - clean of the same run, with the paired
bootstrap 95% interval of `moral_bench.compare.compare` (a variant record keeps its clean
record's id and truth, so the two runs pair record by record) and a mark where it excludes 0,
except with fewer than FEW_CLUSTERS scenes. A run without its clean results has no row.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from moral_bench.compare import compare
from moral_bench.dataset import base_config
from moral_bench.errors import BadInput
from moral_bench.leaderboard.paper import CONDITION_ORDER
from moral_bench.spec import TEMPORAL_CONFIG

METRICS: dict[str, tuple[str, ...]] = {
    "stage1": ("zone_f1",),
    "stage2": ("action_accuracy", "eb_recall", "judge_composite"),
    TEMPORAL_CONFIG: ("closing_within_20pct", "zone_history_accuracy", "balanced_accuracy"),
}
"""The metrics each stage's robustness cells report (the judge composite only when judged); the
temporal config (SPEC section 14) its T1, T2 and T3 headlines."""
MARK = "*"  # the paired 95% interval excludes 0


@dataclass(frozen=True)
class Cell:
    """variant - clean of one metric: the difference, its paired interval, its mark and the two values."""

    clean: float | None
    variant: float | None
    difference: float | None
    interval: tuple[float, float] | None
    significant: bool
    unit: str = "frame"  # what the paired bootstrap resampled (scenes since v1.2)
    few_clusters: bool = False  # fewer than FEW_CLUSTERS scenes: never marked significant


@dataclass
class RobustnessTable:
    """cells[(run, metric)][variant] = Cell, for one stage; `variants` and `runs` in display order."""

    stage: str
    runs: list[str] = field(default_factory=list)
    variants: list[str] = field(default_factory=list)
    metrics: list[str] = field(default_factory=list)
    cells: dict[tuple[str, str], dict[str, Cell]] = field(default_factory=dict)
    clean: dict[tuple[str, str], float | None] = field(default_factory=dict)


def few_clusters(*documents: Mapping) -> bool:
    """Whether any of these results (or comparisons) was resampled over too few scenes."""
    return any(bool((d.get("provenance") or {}).get("few_clusters")) for d in documents)


def paired_cell(entry: Mapping | None, unit: str, few: bool) -> Cell | None:
    """compare's entry of one metric (b - a) as a Cell, unmarked with `few` scenes; None without one."""
    if entry is None:
        return None
    interval = entry.get("interval")
    return Cell(
        clean=entry.get("a"),
        variant=entry.get("b"),
        difference=entry.get("difference"),
        interval=tuple(interval) if interval else None,
        significant=bool(entry.get("significant")) and not few,
        unit=unit,
        few_clusters=few,
    )


def _entry(result: Mapping, metric: str, few: bool) -> Cell | None:
    if metric == "judge_composite":
        judge = result.get("judge")
        entry = judge.get("composite") if judge else None
    else:
        entry = result["metrics"].get(metric)
    return paired_cell(entry, (result.get("provenance") or {}).get("bootstrap_unit") or "frame", few)


def variant_cells(clean: Mapping, variant: Mapping, metrics: Iterable[str]) -> dict[str, Cell | None]:
    """Per metric, the paired change variant - clean of one run (`compare(clean, variant)`); BadInput
    unless `variant` is a variant config of `clean`'s, of the same dataset manifest and split."""
    c_cfg, v_cfg = clean["dataset"]["config"], variant["dataset"]["config"]
    if base_config(v_cfg) != c_cfg or v_cfg == c_cfg:
        raise BadInput(
            f"robustness: {v_cfg!r} is not a variant config of {c_cfg!r} (expected {c_cfg}-<variant>)"
        )
    # The variant's records are the clean records with other inputs: compare them as one config.
    paired = dict(variant, dataset=dict(variant["dataset"], config=c_cfg))
    result = compare(clean, paired)
    few = few_clusters(clean, variant, result)
    return {m: _entry(result, m, few) for m in metrics}


def run_key(result: Mapping) -> str:
    """The row a results file belongs to: its condition (pixel-reader, oracle, A..), else its name."""
    run = result.get("run") or {}
    return str(run.get("condition") or run.get("name"))


def robustness(results: Iterable[Mapping], stage: str) -> RobustnessTable:
    """The robustness table of one stage from any set of results files (read_results dicts)."""
    if stage not in METRICS:
        raise BadInput(f"robustness: stage must be one of {', '.join(METRICS)}, got {stage!r}")
    grouped: dict[str, dict[str, Mapping]] = {}
    for r in results:
        config = r["dataset"]["config"]
        if base_config(config) != stage:
            continue
        key = run_key(r)
        if config in grouped.setdefault(key, {}):
            raise BadInput(f"robustness: two results of run {key!r} for config {config!r}")
        grouped[key][config] = r
    table = RobustnessTable(stage)
    variant_names: set[str] = set()
    for key in sorted(grouped, key=_run_order):
        configs = grouped[key]
        if stage not in configs or len(configs) == 1:
            continue
        table.runs.append(key)
        clean = configs[stage]
        for config in sorted(c for c in configs if c != stage):
            name = config[len(stage) + 1 :]  # stage2-temporal-no_lidar -> no_lidar
            variant_names.add(name)
            for metric, cell in variant_cells(clean, configs[config], METRICS[stage]).items():
                if cell is not None:
                    table.cells.setdefault((key, metric), {})[name] = cell
                    table.clean[(key, metric)] = cell.clean
    table.variants = _variant_order(variant_names)
    table.metrics = [m for m in METRICS[stage] if any((r, m) in table.cells for r in table.runs)]
    return table


def _run_order(key: str) -> tuple[int, str]:
    return (CONDITION_ORDER.index(key) if key in CONDITION_ORDER else len(CONDITION_ORDER), key)


def _variant_order(names: Iterable[str]) -> list[str]:
    from moral_bench.builders.variants import BY_NAME, REGISTRY

    known = [v.name for v in REGISTRY if v.name in set(names)]
    return known + sorted(n for n in names if n not in BY_NAME)


# --- rendering --------------------------------------------------------------------------------------


def table_rows(table: RobustnessTable) -> list[tuple[str, str, float | None, list[Cell | None]]]:
    """(run, metric, clean value, the cell of each variant in display order) of every row with cells."""
    return [
        (
            run,
            metric,
            table.clean.get((run, metric)),
            [table.cells.get((run, metric), {}).get(v) for v in table.variants],
        )
        for run in table.runs
        for metric in table.metrics
        if (run, metric) in table.cells
    ]


def heatmap_png(table: RobustnessTable) -> bytes:
    """A heatmap PNG of the differences (rows run/metric, columns variants); significant cells marked."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = table_rows(table)
    values = np.array(
        [[np.nan if c is None or c.difference is None else c.difference for c in cells] for *_, cells in rows]
        or [[np.nan]]
    )
    fig, ax = plt.subplots(figsize=(2.5 + 0.75 * max(1, len(table.variants)), 2.8 + 0.45 * max(1, len(rows))))
    im = ax.imshow(values, cmap="RdBu", vmin=-1.0, vmax=1.0, aspect="auto")
    ax.set_xticks(range(len(table.variants)), table.variants, rotation=45, ha="right")
    ax.set_yticks(range(len(rows)), [f"{run} {metric}" for run, metric, *_ in rows])
    for i, (*_, cells) in enumerate(rows):
        for j, c in enumerate(cells):
            if c is not None and c.difference is not None:
                label = f"{c.difference:+.2f}{MARK if c.significant else ''}"
                colour = "white" if abs(c.difference) > 0.6 else "black"  # readable on dark cells
                ax.text(j, i, label, ha="center", va="center", fontsize=7, color=colour)
    ax.set_title(f"{table.stage}: variant - clean (paired 95% CI; {MARK} excludes 0)")
    fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()
