"""Metrics of SPEC section 10: registry, Stage-1 and Stage-2 metrics, bootstrap intervals.

Importing this package registers every metric (moral_bench.metrics.stage1 / stage2 / temporal)."""

from moral_bench.metrics import stage1, stage2, temporal
from moral_bench.metrics.bootstrap import bootstrap_intervals
from moral_bench.metrics.registry import REGISTRY, Distinct, Metric, Ratio, get_metric, metric, metrics_for

__all__ = [
    "REGISTRY",
    "Distinct",
    "Metric",
    "Ratio",
    "bootstrap_intervals",
    "get_metric",
    "metric",
    "metrics_for",
    "stage1",
    "stage2",
    "temporal",
]
