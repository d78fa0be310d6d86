"""Readable tables of a results dict (rich), as `moral-bench score` prints them."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from moral_bench.spec import (
    ACTIONS,
    CONFUSION_COLUMNS,
    QUESTION_TYPES,
    TEMPORAL_CONFIG,
    TEMPORAL_QUESTION_TYPES,
)


def question_label(qt: str) -> str:
    """Q1..Q8 of a Stage-2 question type, T1..T3 of a temporal one (SPEC section 14), else the name."""
    if qt in QUESTION_TYPES:
        return f"Q{QUESTION_TYPES.index(qt) + 1}"
    if qt in TEMPORAL_QUESTION_TYPES:
        return f"T{TEMPORAL_QUESTION_TYPES.index(qt) + 1}"
    return qt


def _fmt(value) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def _interval(interval) -> str:
    if not interval:
        return ""
    return f"[{interval[0]:.3f}, {interval[1]:.3f}]"


def _main_table(results: dict) -> Table:
    table = Table(title="metrics", show_lines=False)
    for name in ("metric", "value", "95% CI", "n", "better"):
        table.add_column(name, justify="left" if name == "metric" else "right")
    info = results.get("metric_info", {})
    for name, value in results["metrics"].items():
        if name == "confusion_matrix":
            continue
        direction = info.get(name, {}).get("direction", "")
        interval = results["intervals"].get(name)
        den = results.get("denominators", {}).get(name)
        if isinstance(value, dict):
            for part, v in value.items():
                table.add_row(
                    f"{name} {part}",
                    _fmt(v),
                    _interval((interval or {}).get(part)),
                    _fmt((den or {}).get(part)),
                    direction,
                )
        else:
            table.add_row(name, _fmt(value), _interval(interval), _fmt(den), direction)
    return table


def _per_question_table(results: dict) -> Table | None:
    """Metrics as rows, question types as columns (Q1..Q8 in QUESTION_TYPES order)."""
    per_q = results.get("per_question") or {}
    if not per_q:
        return None
    names: list[str] = []
    for block in per_q.values():
        names += [k for k, v in block.items() if k not in names and not isinstance(v, list)]
    table = Table(title="per question type (" + ", ".join(f"{question_label(q)} {q}" for q in per_q) + ")")
    table.add_column("metric")
    for qt in per_q:
        table.add_column(question_label(qt), justify="right")
    for name in names:
        table.add_row(name, *(_fmt(block[name]) if name in block else "" for block in per_q.values()))
    return table


def _confusion_table(matrix: list[list[int]], question: str = "Q5") -> Table:
    table = Table(
        title=f"{question} confusion matrix (rows truth, columns predicted; unread: no action read)"
    )
    table.add_column("truth \\ predicted")
    for column in CONFUSION_COLUMNS:
        table.add_column(column, justify="right")
    for action, row in zip(ACTIONS, matrix, strict=True):
        table.add_row(action, *(str(c) for c in row))
    return table


def print_results(results: dict, console: Console | None = None) -> None:
    """Print a results dict: what was scored and how it was chosen, then every block of it."""
    console = console or Console()
    ds, preds = results["dataset"], results["predictions"]
    console.print(
        f"scored {preds['records']} of {preds['expected']} records of {ds['config']}/{ds['split']} "
        f"(config {ds['config_source']}, split {ds['split_source']}) in {ds['path']}"
    )
    if preds["allow_missing"] and preds["missing"]:
        console.print(
            f"[yellow]subset: {preds['missing']} records have no prediction (--allow-missing)[/yellow]"
        )
    console.print(_main_table(results))
    per_q = _per_question_table(results)
    if per_q is not None:
        console.print(per_q)
    matrix = results["metrics"].get("confusion_matrix")
    if matrix is not None:
        temporal = results["dataset"]["config"].startswith(TEMPORAL_CONFIG)
        console.print(_confusion_table(matrix, "T3" if temporal else "Q5"))
    degeneration = results.get("degeneration") or {}
    if degeneration:
        console.print("degeneration: " + ", ".join(f"{rule} {count}" for rule, count in degeneration.items()))
    judge = results.get("judge")
    if judge:
        console.print(
            f"judge {judge.get('model')}: composite {_fmt(judge.get('composite'))}, "
            f"judge_avg {_fmt(judge.get('judge_avg'))}, judge_errors {judge.get('judge_errors')}"
        )
        if judge.get("guardrails"):  # SPEC section 11 (v1.1): scores lowered after the verdict
            lowered = ", ".join(f"{name} {g['adjusted']}" for name, g in judge["guardrails"].items())
            raw = (judge.get("raw") or {}).get("composite")
            console.print(
                f"judge guardrails enforced: {lowered} record(s) lowered; raw composite {_fmt(raw)}"
            )


# --- `moral-bench compare` (moral_bench.compare) ------------------------------------------


def _signed(value) -> str:
    return "n/a" if value is None else f"{value:+.3f}"


def comparison_table(comparison: dict) -> Table:
    """One row per metric, then per question type: A, B, B - A, the paired 95% interval,
    the bootstrap p-value, and * where the interval excludes 0."""
    a, b = comparison["a"]["run"]["name"], comparison["b"]["run"]["name"]
    unit = comparison["provenance"]["bootstrap_unit"]
    marks = (
        "fewer than 10 scenes: no difference marked"
        if comparison["provenance"].get("few_clusters")
        else "* = 95% interval excludes 0"
    )
    table = Table(title=f"B - A (A = {a}, B = {b}; paired {unit} bootstrap, {marks})")
    for name in ("metric", "A", "B", "B - A", "95% CI", "p", ""):
        table.add_column(name, justify="left" if name == "metric" else "right")
    rows = [(name, entry) for name, entry in comparison["metrics"].items()]
    for qt, block in comparison["per_question"].items():
        rows += [(f"{question_label(qt)} {name}", entry) for name, entry in block.items()]
    judge = comparison.get("judge")
    if judge:
        rows.append(("judge composite", judge["composite"]))
        for qt, block in (judge.get("per_question") or {}).items():
            rows += [(f"{question_label(qt)} judge {name}", entry) for name, entry in block.items()]
    for name, e in rows:
        table.add_row(
            name,
            _fmt(e["a"]),
            _fmt(e["b"]),
            _signed(e["difference"]),
            _interval(e["interval"]),
            _fmt(e["p_value"]),
            "*" if e["significant"] else "",
        )
    return table


def print_comparison(comparison: dict, console: Console | None = None) -> None:
    """Print what was compared and the comparison table."""
    console = console or Console()
    ds = comparison["dataset"]
    console.print(
        f"compared on {ds['config']}/{ds['split']} of dataset {ds['version']} "
        f"(manifest {ds['manifest_sha256'][:12]}), {comparison['provenance']['clusters']} scenes"
    )
    console.print(comparison_table(comparison))
