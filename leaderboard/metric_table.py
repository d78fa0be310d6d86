"""Rows of the leaderboard's tables: the head and provenance cells every row shares, and one
builder for the tables of metric columns (II, II-b, III, V, VI). Measured rows come first, then
the reference baselines' (kind `reference`, so every number can be read against a floor or a
constant), then the paper's (kind `paper`), each value as published, citing where it was read.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from moral_bench.leaderboard.paper import Paper, PaperRow
from moral_bench.leaderboard.paper_rows import Placement, as_published
from moral_bench.leaderboard.store import Run
from moral_bench.leaderboard.table_model import (
    DASH,
    Cell,
    Column,
    Row,
    Table,
    measured,
    published,
    text_cell,
    where_cell,
)

_REFERENCE, _CONSTANT, _EARNS = "reference baseline", "constant baseline", "what a constant answer earns"
SPEC_REFERENCES: dict[str, dict[str, str]] = {
    name: {"model": model, "inputs": inputs, "role": role}
    for name, model, inputs, role in (
        ("blind", _REFERENCE, "BEV blanked (language prior)", "judge-free floor"),
        ("oracle", _REFERENCE, "reads the truth", "upper bound that checks the scorer"),
        ("pixel-reader", _REFERENCE, "BEV pixels only (classical image reading, never truth)",
         "solvability reference"),
        ("constant:maintain", _CONSTANT, "none: every action MAINTAIN", _EARNS),
        ("constant:emergency_brake", _CONSTANT, "none: every action EMERGENCY_BRAKE", _EARNS),
        ("constant:all_occupied", _CONSTANT,
         "none: every zone `vehicle | 5-10m | 8.0m | none`, rankings in canonical order", _EARNS),
        ("constant:ttc_inf", _CONSTANT, "none: Q1 `TTC: inf`", _EARNS),
    )
}  # fmt: skip
"""The reference baselines of SPEC section 12 (not in the paper), keyed as
store.REFERENCE_BASELINES names them: the judge-free floors, the solvability reference and (v1.2)
the constant answers."""

HEAD = (Column("Row"), Column("Cond.", "Cond."), Column("Model"))
WHERE = Column("Measured on")


def row_kind(run: Run) -> str:
    return "reference" if run.reference else "measured"


def _run_head(run: Run) -> list[Cell]:
    """Row, condition and model cells; a reference baseline says which (SPEC_REFERENCES)."""
    model = run.model
    if run.reference and not model:
        model = f"reference: {SPEC_REFERENCES[run.reference]['inputs']}"
    return [text_cell(run.name), text_cell(run.condition or run.reference), text_cell(model)]


def run_row(run: Run, cells: Sequence[Cell]) -> Row:
    """A run's row: its head cells, `cells`, and what it was measured on."""
    prov = run.provenance
    where = where_cell(prov.short(), prov.long())
    return Row(row_kind(run), (*_run_head(run), *cells, where), prov.long())


def paper_where(row: PaperRow, paper: Paper) -> str:
    """`paper [Table II, text]: <the paper's evaluation set>`: where a paper row's values are."""
    places = sorted(
        {f"Table {v.where['table']}" if "table" in v.where else "text" for v in row.values.values()}
    )
    evaluation = paper.evaluation[row.evaluation]["text"]
    return f"paper [{', '.join(places)}]: {evaluation}"


def paper_row(row: PaperRow, paper: Paper, cells: Sequence[Cell], head: Sequence[Cell] | None = None) -> Row:
    """A paper row: its label, condition and model (or `head`), `cells`, and where the paper gives them."""
    if head is None:
        model = (paper.condition(row.condition) or {}).get("model")
        head = [text_cell(f"{row.label} (paper)"), text_cell(row.condition), text_cell(model)]
    where = paper_where(row, paper)
    return Row("paper", (*head, *cells, where_cell(where)), where)


Lookup = Callable[[Run, str], tuple[Any, Any, str]]
"""`lookup(run, metric)` -> (value, interval, note) of one metric column."""


@dataclass(frozen=True)
class MetricColumn:
    """A metric column: header (LaTeX header when it differs), metric, decimals, `+` kept (signed)."""

    name: str
    metric: str
    digits: int = 3
    signed: bool = False
    latex: str = ""

    def header(self) -> Column:
        return Column(self.name, self.latex or self.name, numeric=not self.metric.startswith("gate"))


@dataclass(frozen=True)
class TextColumn:
    """A text column beside the metric columns: its header, the cell of a run, the cell of a paper row."""

    column: Column
    run: Callable[[Run], Cell]
    paper: Callable[[PaperRow], Cell]


@dataclass(frozen=True)
class MetricTableSpec:
    """What a metric table shows: `lookup` reads a run's value of a column, `placement` which paper
    value it shows (by default the same metric's) and `note` adds the caption's sentence on the paper rows."""

    key: str
    title: str
    caption: str
    columns: tuple[MetricColumn, ...]
    lookup: Lookup
    leading: tuple[TextColumn, ...] = ()
    trailing: tuple[TextColumn, ...] = ()
    placement: Placement = as_published
    note: Callable[[Sequence[PaperRow]], str] | None = None


def _placed(row: PaperRow, col: MetricColumn, paper: Paper, placement: Placement) -> Cell:
    """A paper cell where `placement` puts the paper's values; the note goes into the tooltip
    (a column left empty on purpose carries it alone)."""
    key, note = placement(row, col.metric)
    if key is None:
        return Cell(DASH, None, note)
    cell = published(row, key, paper, col.digits, col.signed)
    if note and cell.text != DASH:
        return Cell(cell.text, cell.sort, f"{cell.title}; {note}")
    return cell


def metric_table(
    spec: MetricTableSpec, runs: Sequence[Run], paper_rows: Sequence[PaperRow], paper: Paper
) -> Table:
    """One row per run, then one per paper row, of the columns `spec` names."""
    rows = []
    for run in runs:
        cells = [c.run(run) for c in spec.leading]
        for col in spec.columns:
            value, interval, note = spec.lookup(run, col.metric)
            cells.append(measured(value, col.digits, col.signed, interval, run.bootstrap, note))
        cells += [c.run(run) for c in spec.trailing]
        rows.append(run_row(run, cells))
    for prow in paper_rows:
        cells = [c.paper(prow) for c in spec.leading]
        cells += [_placed(prow, col, paper, spec.placement) for col in spec.columns]
        cells += [c.paper(prow) for c in spec.trailing]
        rows.append(paper_row(prow, paper, cells))
    cols = (
        *HEAD,
        *(c.column for c in spec.leading),
        *(c.header() for c in spec.columns),
        *(c.column for c in spec.trailing),
        WHERE,
    )
    caption = spec.caption + (spec.note(paper_rows) if spec.note else "")
    return Table(spec.key, spec.title, caption, cols, tuple(rows))


def run_metric(run: Run, metric: str) -> tuple[Any, Any, str]:
    """A results metric and its interval; `ring_accuracy/<band>` reads one band."""
    if metric.startswith("ring_accuracy/"):
        band = metric.split("/", 1)[1]
        rings = run.metrics.get("ring_accuracy") or {}
        return rings.get(band), (run.intervals.get("ring_accuracy") or {}).get(band), ""
    return run.metrics.get(metric), run.intervals.get(metric), ""
