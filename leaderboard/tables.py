"""The leaderboard's tables in paper order: Tables I-VI beside the paper's rows, the Temporal
table, Table VII (paired differences) and VIII (robustness). Each is a renderer-neutral `Table`
(table_model.py) built in paper_tables.py, temporal_table.py or difference_tables.py; this module
is the public face and re-exports what callers use (`__all__`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from moral_bench.compare import compare as compare_runs
from moral_bench.leaderboard.difference_tables import (
    DIFFERENCE_METRICS,
    Compare,
    robustness_tables,
    table_differences,
    table_robustness,
)
from moral_bench.leaderboard.metric_table import SPEC_REFERENCES
from moral_bench.leaderboard.paper import Paper
from moral_bench.leaderboard.paper_rows import micro_f1_range, not_micro, paper_basis
from moral_bench.leaderboard.paper_tables import (
    table_conditions,
    table_edge,
    table_grounding,
    table_human,
    table_judge,
    table_readability,
    table_safety,
)
from moral_bench.leaderboard.render import latex_document, markdown_document, to_latex, to_markdown
from moral_bench.leaderboard.robustness import RobustnessTable
from moral_bench.leaderboard.store import Store
from moral_bench.leaderboard.table_model import DASH, Cell, Table
from moral_bench.leaderboard.temporal_table import table_temporal

__all__ = [
    "DASH",
    "DIFFERENCE_METRICS",
    "SPEC_REFERENCES",
    "Cell",
    "Table",
    "build_tables",
    "latex_document",
    "markdown_document",
    "micro_f1_range",
    "not_micro",
    "paper_basis",
    "robustness_tables",
    "table_conditions",
    "table_differences",
    "table_edge",
    "table_grounding",
    "table_human",
    "table_judge",
    "table_readability",
    "table_robustness",
    "table_safety",
    "table_temporal",
    "to_latex",
    "to_markdown",
]


def build_tables(
    store: Store,
    paper: Paper,
    include_paper: bool = True,
    compare: Compare = compare_runs,
    robust: Sequence[RobustnessTable] = (),
) -> list[Table]:
    """All tables in paper order, then the paired differences (Table VII, by `compare`) and the
    robustness tables of `robust` (Table VIII); `include_paper=False` leaves the paper's rows out."""
    ref = paper if include_paper else replace(paper, notes=[], rows=[])
    tables = [
        table_conditions(store, ref),
        table_readability(store, ref),
        table_grounding(store, ref),
        table_judge(store, ref),
        table_human(store, ref),
        table_safety(store, ref),
        table_edge(store, ref),
        *(t for t in (table_temporal(store, ref),) if t is not None),  # only with temporal runs
        table_differences(store, "stage1", compare),
        table_differences(store, "stage2", compare),
        *(table_robustness(t) for t in robust),
    ]
    if include_paper:
        return tables
    # Table I's paper rows are the condition definitions; without the paper they go too.
    first = tables[0]
    return [replace(first, rows=tuple(r for r in first.rows if r.kind != "paper")), *tables[1:]]
