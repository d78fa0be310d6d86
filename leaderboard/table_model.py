"""The renderer-neutral table records (Cell, Row, Column, Table) and the cell formatters.

A table is built once as records; render.py and html.py only format it. A cell holds its plain
text, a sort key and a tooltip; a null metric is the dash, never 0.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from moral_bench.leaderboard.paper import Paper, PaperRow
from moral_bench.leaderboard.store import Bootstrap
from moral_bench.spec import FEW_CLUSTERS

DASH = "—"  # an empty cell: the value is not measured or not published
SIGNIFICANT = "*"
"""Appended to a paired difference whose 95% interval excludes 0."""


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
    key: str  # "I", "II", "IIb", "III", "IV", "V", "VI", "VIIa", ...
    title: str
    caption: str
    columns: tuple[Column, ...]
    rows: tuple[Row, ...] = field(default_factory=tuple)


def finite(value: Any) -> bool:
    """A real, finite number (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def fmt(value: Any, digits: int = 3, signed: bool = False) -> str:
    """A number with fixed decimals (`+` kept for signed metrics); anything else as text."""
    if value is None:
        return DASH
    if finite(value):
        return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"
    return str(value)  # text, and nan / inf, which stay visible rather than silently blank


def count(n: int, unit: str) -> str:
    """`1 scene`, `12 scenes`."""
    return f"{n} {unit}" + ("" if n == 1 else "s")


def _interval_title(interval: Any, digits: int, bootstrap: Bootstrap | None = None) -> str:
    """`95% scene-bootstrap interval [lo, hi] (12 scenes)`: the unit the results resampled
    (frames before v1.2), the cluster count and the few_clusters flag where the results give them."""
    if not (isinstance(interval, list) and len(interval) == 2 and all(finite(v) for v in interval)):
        return ""
    b = bootstrap or Bootstrap()
    unit = f"{b.unit}-bootstrap" if b.unit else "bootstrap"
    text = f"95% {unit} interval [{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"
    if b.clusters is not None:
        text += f" over {count(b.clusters, b.unit or 'cluster')}"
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
    sort = float(value) if finite(value) else (value if isinstance(value, str) else None)
    return Cell(fmt(value, digits, signed), sort, title)


_PLAIN_NUMBER = re.compile(r"^[+-]?\d+(\.\d+)?$")


def published(row: PaperRow, metric: str, paper: Paper, digits: int = 3, signed: bool = False) -> Cell:
    """A paper cell: the number as the paper states it (plain decimals verbatim; other
    forms such as `803/808` or `79.2%` after the value in this table's units)."""
    v = row.values.get(metric)
    if v is None:
        return Cell(DASH)
    source = f"paper, {v.cite()}"
    if not finite(v.value):
        return Cell(str(v.value), str(v.value), f"{source}; published as {v.published!r}")
    text = (
        v.published if _PLAIN_NUMBER.match(v.published) else f"{fmt(v.value, digits, signed)} ({v.published})"
    )
    return Cell(text, float(v.value), source)


def text_cell(value: str | None) -> Cell:
    return Cell(value if value else DASH, value if value else None)


def dash(_: Any = None) -> Cell:
    """The empty cell, whatever the row."""
    return Cell(DASH)


def where_cell(short: str, full: str | None = None) -> Cell:
    """A row's last cell: what it was measured on (or where the paper says it), full in the tooltip."""
    return Cell(short, short, short if full is None else full)
