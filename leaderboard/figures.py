"""The leaderboard's figures as PNG bytes (matplotlib, Agg canvas, no pyplot state).

Deterministic: a bare `Figure` under a fixed rc context, saved without metadata, so the same
store gives the same bytes. Labels are drawn as text, never as mathtext (`$` is escaped).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable

from moral_bench.leaderboard.paper import Paper
from moral_bench.leaderboard.store import Run, Store
from moral_bench.leaderboard.table_model import finite
from moral_bench.spec import ACTIONS, BANDS, CONFUSION_COLUMNS, QUESTION_TYPES

DPI = 110
_RC = {
    "font.family": "DejaVu Sans",
    "font.size": 8.5,
    "axes.titlesize": 9.5,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": False,
    "figure.facecolor": "white",
    "savefig.facecolor": "white",
    "image.cmap": "Blues",
}
# A fixed colour per run position (tab10 order); the paper's reference marks are grey.
_PALETTE = (
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#9467bd",
    "#ff7f0e",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
)
_PAPER_COLOUR = "#bbbbbb"
_ACTION_SHORT = {"MAINTAIN": "MAINT", "MONITOR": "MON", "EMERGENCY_BRAKE": "EB"}  # others as they are


def _label(text: str, limit: int = 28) -> str:
    text = text if len(text) <= limit else text[: limit - 1] + "…"
    return text.replace("$", r"\$")


def _run_label(run: Run) -> str:
    return _label(f"{run.name} ({run.condition})" if run.condition else run.name)


def _render(width_in: float, height_in: float, draw: Callable) -> bytes:
    """Create a figure, let `draw(fig)` fill it, and return its PNG bytes."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with matplotlib.rc_context(_RC):
        fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
        draw(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def _empty(ax, message: str) -> None:
    ax.set_axis_off()
    ax.text(0.5, 0.5, message, ha="center", va="center", wrap=True, color="#555555")


def composite_by_condition(store: Store) -> bytes:
    """Bar chart: judge composite of every judged Stage-2 run (a null composite has no bar). No paper
    bars (SPEC section 10): its composite is not the equal-weight mean of its per-question scores."""
    bars: list[tuple[str, float, str]] = []  # label, value, colour
    for i, run in enumerate(store.stage("stage2")):
        if run.judge is not None and finite(run.judge.composite):
            bars.append((_run_label(run), run.judge.composite, _PALETTE[i % len(_PALETTE)]))

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        if not bars:
            _empty(
                ax, "No judged runs: score with --judge-url (the demo judges when MORAL_JUDGE_URL is set)."
            )
            return
        xs = range(len(bars))
        for x, (_, value, colour) in zip(xs, bars, strict=True):
            ax.bar([x], [value], color=colour, edgecolor="#333333")
            ax.text(x, value + 0.02, f"{value:.3f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(list(xs), [b[0] for b in bars], rotation=20, ha="right")
        ax.set_ylim(0, 1.08)
        ax.set_ylabel("composite (mean judge score / 5)")
        ax.set_title("Judge composite, equal weight over types")

    return _render(max(5.0, 1.1 * len(bars) + 2), 3.6, draw)


_PAPER_RADAR_STYLES = ("dotted", "dashed", "dashdot", (0, (5, 1, 1, 1)))
"""Line styles of the paper's four Table III rows (A-D), all grey, in the radar chart."""


def per_question_radar(store: Store, paper: Paper | None = None) -> bytes:
    """Radar chart over the eight question types: judge composite per question of every judged
    Stage-2 run, with the paper's Table III rows as grey outlines; without a judged run, the
    judge-free per-question parse rate (the title says which) and no paper outlines."""
    runs = store.stage("stage2")
    judged = [r for r in runs if r.judge is not None and r.judge.per_question]
    if judged:
        series = [(r, [r.judge.per_question.get(qt) for qt in QUESTION_TYPES]) for r in judged]
        title = "Judge composite per question type"
    else:
        series = [
            (r, [(r.per_question.get(qt) or {}).get("parse_rate") for qt in QUESTION_TYPES]) for r in runs
        ]
        title = "Parse rate per question type (no judged runs)"
    positions = {id(r): i for i, r in enumerate(runs)}
    outlines = []
    for row in paper.rows_for("III") if paper and judged else []:
        values = [row.values.get(qt) for qt in QUESTION_TYPES]
        if all(v is not None and finite(v.value) for v in values):
            outlines.append((_label(row.label) + " (paper)", [float(v.value) for v in values]))

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1, projection="polar")
        n = len(QUESTION_TYPES)
        angles = [2 * math.pi * k / n for k in range(n)]
        ax.set_xticks(angles, [f"Q{k + 1} {qt.replace('_', ' ')}" for k, qt in enumerate(QUESTION_TYPES)])
        ax.set_ylim(0, 1)
        ax.set_yticks([0.25, 0.5, 0.75, 1.0], ["0.25", "0.5", "0.75", "1"], fontsize=7)
        ax.set_title(title, pad=18)
        if not series:
            ax.text(0, 0, "no Stage-2 runs", ha="center", va="center", color="#555555")
            return
        for run, values in series:
            vals = [float(v) if finite(v) else math.nan for v in values]  # null: a gap, never 0
            colour = _PALETTE[positions[id(run)] % len(_PALETTE)]
            ax.plot(
                [*angles, angles[0]], [*vals, vals[0]], color=colour, linewidth=1.5, label=_run_label(run)
            )
            ax.fill([*angles, angles[0]], [*vals, vals[0]], color=colour, alpha=0.12)
        for k, (label, vals) in enumerate(outlines):
            style = _PAPER_RADAR_STYLES[k % len(_PAPER_RADAR_STYLES)]
            ax.plot([*angles, angles[0]], [*vals, vals[0]], color=_PAPER_COLOUR, linestyle=style,
                    linewidth=1.2, label=label)  # fmt: skip
        ax.legend(loc="upper left", bbox_to_anchor=(1.08, 1.05), fontsize=7.5, frameon=False)

    return _render(6.4, 4.4, draw)


def action_confusion(store: Store) -> bytes:
    """One 4x5 action confusion matrix per Stage-2 run (truth rows, predicted columns then `unread`),
    counts annotated, colour = share of the truth row; titles give EMERGENCY_BRAKE recall."""
    runs = [r for r in store.stage("stage2") if isinstance(r.metrics.get("confusion_matrix"), list)]
    cols = min(3, max(1, len(runs)))
    rows = max(1, math.ceil(len(runs) / cols))
    row_ticks = [_ACTION_SHORT.get(a, a) for a in ACTIONS]
    column_ticks = [_ACTION_SHORT.get(c, c) for c in CONFUSION_COLUMNS]

    def draw(fig):
        if not runs:
            _empty(fig.add_subplot(1, 1, 1), "No Stage-2 runs with a confusion matrix.")
            return
        for k, run in enumerate(runs):
            ax = fig.add_subplot(rows, cols, k + 1)
            matrix = [[float(c) for c in row] for row in run.metrics["confusion_matrix"]]
            shares = [[c / sum(row) if sum(row) else 0.0 for c in row] for row in matrix]
            ax.imshow(shares, vmin=0.0, vmax=1.0)
            for i, row in enumerate(matrix):
                for j, count in enumerate(row):
                    colour = "white" if shares[i][j] > 0.6 else "black"
                    ax.text(j, i, f"{count:g}", ha="center", va="center", fontsize=8, color=colour)
            ax.set_xticks(range(len(CONFUSION_COLUMNS)), column_ticks, fontsize=7)
            ax.set_yticks(range(len(ACTIONS)), row_ticks, fontsize=7)
            ax.set_xlabel("predicted")
            ax.set_ylabel("truth")
            recall = run.metrics.get("eb_recall")
            recall_text = f"{recall:.3f}" if finite(recall) else "n/a"
            ax.set_title(f"{_run_label(run)}\nEB recall {recall_text}", fontsize=8.5)

    return _render(3.0 * cols + 0.4, 3.0 * rows + 0.3, draw)


def ring_accuracy_by_band(store: Store, paper: Paper | None) -> bytes:
    """Ring (distance band) accuracy per truth band for every Stage-1 run; paper points as grey x."""
    runs = store.stage("stage1")
    paper_points = []  # one series per paper row (the paper gives no 20-30 m value: a gap)
    for row in paper.rows_for("II") if paper else []:
        values = [row.values.get(f"ring_accuracy/{band}") for band in BANDS]
        if any(v is not None and finite(v.value) for v in values):
            ys = [float(v.value) if v is not None and finite(v.value) else math.nan for v in values]
            paper_points.append((ys, _label(f"{row.label} ({row.condition}), paper")))

    def draw(fig):
        ax = fig.add_subplot(1, 1, 1)
        xs = list(range(len(BANDS)))
        for i, run in enumerate(runs):
            rings = run.metrics.get("ring_accuracy") or {}
            ys = [float(rings[b]) if finite(rings.get(b)) else math.nan for b in BANDS]
            ax.plot(xs, ys, marker="o", color=_PALETTE[i % len(_PALETTE)], label=_run_label(run))
        for ys, label in paper_points:
            ax.plot(xs, ys, marker="x", markersize=9, linestyle="none", color="#444444", label=label)
        ax.set_xticks(xs, list(BANDS))
        ax.set_ylim(-0.03, 1.05)
        ax.set_xlabel("truth distance band")
        ax.set_ylabel("ring accuracy")
        ax.set_title("Ring accuracy by distance band (Stage 1)")
        if runs or paper_points:
            ax.legend(fontsize=7.5, frameon=False, loc="lower left")
        else:
            ax.text(2.5, 0.5, "no Stage-1 runs", ha="center", color="#555555")

    return _render(6.0, 3.6, draw)


FIGURES: tuple[tuple[str, str], ...] = (
    ("composite_by_condition.png", "Judge composite (equal weight over types) by run"),
    ("per_question_radar.png", "Per-question scores (radar)"),
    ("action_confusion.png", "Action confusion matrices (EMERGENCY_BRAKE recall)"),
    ("ring_accuracy_by_band.png", "Ring accuracy by distance band"),
)
"""File name and caption of every figure, in page order."""


def render_figures(store: Store, paper: Paper | None) -> dict[str, bytes]:
    """All figures as {file name: PNG bytes}, in FIGURES order. `paper=None`: no reference marks."""
    return {
        "composite_by_condition.png": composite_by_condition(store),
        "per_question_radar.png": per_question_radar(store, paper),
        "action_confusion.png": action_confusion(store),
        "ring_accuracy_by_band.png": ring_accuracy_by_band(store, paper),
    }
