"""The MoRAL paper's published values (package data paper_results.json) and its conditions' order.

Every value names where the paper prints it (a table cell or a quoted sentence); the leaderboard's
reference rows are these, never an estimate. The display order of conditions lives here too: the
paper's A-D (its Table I), any other condition, then the reference baselines of SPEC section 12.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

from moral_bench.errors import BadInput
from moral_bench.spec import CONSTANT_BASELINES

PAPER_SCHEMA = "moral-bench/paper-results/v2"
PAPER_TABLES: tuple[str, ...] = ("I", "II", "III", "IV", "V", "VI")
"""The paper's tables, in its numbering (a value's `where.table`)."""

MODEL_CONDITIONS: tuple[str, ...] = ("A", "B", "C", "D")
"""The paper's conditions (its Table I)."""
REFERENCE_BASELINES: tuple[str, ...] = (
    "blind",
    "oracle",
    "pixel-reader",
    *(f"constant:{name}" for name in CONSTANT_BASELINES),
)
"""The reference baselines of SPEC section 12, as run names / sidecar `baseline` keys: the
judge-free floors, the solvability reference and the constant answers (v1.2)."""
CONDITION_ORDER: tuple[str, ...] = (*MODEL_CONDITIONS, *REFERENCE_BASELINES)
"""Display order: the paper's A-D, any other condition, then the reference baselines."""


def condition_rank(condition: str | None) -> int:
    """A-D first, then any other condition (or none), then the reference baselines in order."""
    if condition in MODEL_CONDITIONS:
        return MODEL_CONDITIONS.index(condition)
    if condition in REFERENCE_BASELINES:
        return len(MODEL_CONDITIONS) + 1 + REFERENCE_BASELINES.index(condition)
    return len(MODEL_CONDITIONS)


@dataclass(frozen=True)
class PaperValue:
    """One published value: the number (or text), the form the paper prints, and where it is:
    {table, row, column} of a paper table, or {section, quote} of its text."""

    value: float | str
    published: str
    where: dict[str, str]

    def cite(self) -> str:
        return cite(self.where)


def cite(where: dict[str, str]) -> str:
    """`Table III, row Q1 Approach Rate, column C` or `text (section): "quote"`."""
    if "table" in where:
        column = f", column {where['column']}" if "column" in where else ""
        return f"Table {where['table']}, row {where['row']}{column}"
    return f'text ({where["section"]}): "{where["quote"]}"'


@dataclass(frozen=True)
class PaperRow:
    """A reference row: values the paper published, each with the place it was read from."""

    table: str
    label: str
    condition: str
    config: str
    evaluation: str  # key of Paper.evaluation: what the paper measured this row on
    values: dict[str, PaperValue]


@dataclass(frozen=True)
class Paper:
    citation: dict[str, Any]
    source: str
    notes: list[str]
    evaluation: dict[str, dict[str, Any]]
    conditions: list[dict[str, Any]]
    rows: list[PaperRow]

    def rows_for(self, table: str) -> list[PaperRow]:
        return sorted(
            (r for r in self.rows if r.table == table), key=lambda r: (condition_rank(r.condition), r.label)
        )

    def condition(self, name: str | None) -> dict[str, Any] | None:
        return next((c for c in self.conditions if c["condition"] == name), None)


def _paper_value(label: str, metric: str, v: Any) -> PaperValue:
    where = v.get("where") if isinstance(v, dict) else None
    ok = (
        isinstance(where, dict)
        and isinstance(v.get("published"), str)
        and isinstance(v.get("value"), (int, float, str))
        and (
            (where.get("table") in PAPER_TABLES and isinstance(where.get("row"), str))
            or (isinstance(where.get("section"), str) and isinstance(where.get("quote"), str))
        )
    )
    if not ok:
        raise BadInput(
            f"paper_results.json: {label} {metric} must be {{value, published, where: {{table, row, column}} "
            f"or {{section, quote}}}}, got {json.dumps(v)[:120]}"
        )
    return PaperValue(value=v["value"], published=v["published"], where=dict(where))


def load_paper() -> Paper:
    """The paper's published values (package data leaderboard/paper_results.json), each with the
    table cell or sentence of the paper it was read from; BadInput when a value lacks one."""
    text = resources.files("moral_bench.leaderboard").joinpath("paper_results.json").read_text("utf-8")
    doc = json.loads(text)
    if doc.get("schema") != PAPER_SCHEMA:
        raise BadInput(f"paper_results.json: schema must be {PAPER_SCHEMA}, got {doc.get('schema')!r}")
    rows = []
    for row in doc["rows"]:
        values = {metric: _paper_value(row["label"], metric, v) for metric, v in row["values"].items()}
        if row["evaluation"] not in doc["evaluation"]:
            raise BadInput(f"paper_results.json: {row['label']}: unknown evaluation {row['evaluation']!r}")
        rows.append(
            PaperRow(row["table"], row["label"], row["condition"], row["config"], row["evaluation"], values)
        )
    for c in doc["conditions"]:
        for stage, v in c.get("trainable", {}).items():
            _paper_value(f"condition {c['condition']}", f"trainable.{stage}", v)
    return Paper(
        **{key: doc[key] for key in ("citation", "source", "notes", "evaluation", "conditions")}, rows=rows
    )
