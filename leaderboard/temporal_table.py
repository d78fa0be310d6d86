"""The Temporal table (SPEC section 14, beyond the paper): sequences and outcome-grounded actions.

One row per run scored on `stage2-temporal`, then one per `stage2` run whose truth holds MAINTAIN
outcomes (a `--temporal` build): those show the outcome metrics of their Q5 records only, their T
columns empty (a Q5 action is not a T3 one). No paper rows (the paper has no temporal results);
left out when no run has temporal figures, so a single-frame leaderboard is unchanged.
"""

from __future__ import annotations

from typing import Any

from moral_bench.leaderboard.metric_table import (
    MetricColumn,
    MetricTableSpec,
    TextColumn,
    metric_table,
    run_metric,
)
from moral_bench.leaderboard.paper import Paper
from moral_bench.leaderboard.store import Run, Store
from moral_bench.leaderboard.table_model import Cell, Column, Table, text_cell
from moral_bench.spec import TEMPORAL_CONFIG

KEY = "T"
OUTCOME_METRICS: tuple[str, ...] = (
    "outcome_conflict_recall",
    "outcome_false_alarm_rate",
    "outcome_unscored",
    "outcome_rear_conflicts",
)
"""The outcome-grounded metrics, on T3 records of stage2-temporal and Q5 records of stage2."""


def _lookup(run: Run, metric: str) -> tuple[Any, Any, str]:
    if run.config != TEMPORAL_CONFIG and metric not in OUTCOME_METRICS:
        return None, None, "a stage2 run: its Q5 records have outcome metrics only"
    return run_metric(run, metric)


def _records(run: Run) -> Cell:
    return text_cell("T1-T3" if run.config == TEMPORAL_CONFIG else "Q5")


TEMPORAL = MetricTableSpec(
    KEY,
    "Temporal. Keyframe sequences and outcome-grounded actions",
    "stage2-temporal records show K bird's-eye views (t - 1.0 s, t - 0.5 s, t) and CAM_FRONT of t. "
    "T1: closing speed and TTC within 20% of the truth from the two distances 1.0 s apart; T2: the "
    "zone the object held at the oldest image, over all T2 records and over those whose object changed "
    "zone (naming the zone at t scores 0 there); T3: the action after confirmation (EMERGENCY_BRAKE "
    "only for a threat that already called for it at the keyframe before), balanced accuracy its "
    "headline, with the share of flipped actions between consecutive keyframes of the same truth and "
    "of three-keyframe windows right throughout. Outcomes: had the ego kept speed and yaw rate for "
    "3 s, the share of conflicts it braked for and of conflict-free records it called "
    "EMERGENCY_BRAKE, and how many records had too little future to tell (real drivers reacted, so a "
    "conflict means `had the ego not reacted`). Q5 rows: stage2 runs of a --temporal build.",
    (
        MetricColumn("T1 closing", "closing_within_20pct"),
        MetricColumn("T1 TTC", "ttc_within_20pct"),
        MetricColumn("T2 zone then", "zone_history_accuracy"),
        MetricColumn("T2 moved", "zone_history_moved_accuracy"),
        MetricColumn("T3 bal. acc.", "balanced_accuracy"),
        MetricColumn("T3 EB recall", "eb_recall"),
        MetricColumn("Flip rate", "action_flip_rate"),
        MetricColumn("Seq. consistency", "sequence_consistency"),
        MetricColumn("Conflict recall", "outcome_conflict_recall"),
        MetricColumn("False alarms", "outcome_false_alarm_rate"),
        MetricColumn("Unscored", "outcome_unscored", digits=0),
    ),
    _lookup,
    leading=(TextColumn(Column("Records"), _records, lambda row: text_cell(None)),),
)


def table_temporal(store: Store, paper: Paper) -> Table | None:
    """The Temporal table, or None when no run has temporal figures: the stage2-temporal runs, then
    the stage2 runs whose truth held MAINTAIN outcomes (their results carry the outcome metrics)."""
    outcomes = (r for r in store.stage("stage2") if r.metrics.get("outcome_unscored") is not None)
    runs = [*store.stage(TEMPORAL_CONFIG), *outcomes]
    return metric_table(TEMPORAL, runs, (), paper) if runs else None
