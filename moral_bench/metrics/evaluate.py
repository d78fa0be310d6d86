"""Every registered metric of a stage over its facts, with intervals: the results' metric blocks.

`evaluate` computes each metric once (a question type is a mask over the same result), sums
what the bootstrap resamples per cluster as it goes (so a metric's per-record arrays are dropped
once summed) and resamples them all under the same draws (moral_bench.metrics.bootstrap)."""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np

from moral_bench.metrics import stage1, stage2, temporal
from moral_bench.metrics.bootstrap import FrameSumsBuilder, resample
from moral_bench.metrics.registry import PART_KINDS, STAGE_TYPES, Distinct, Pooled, Ratio, metrics_for
from moral_bench.spec import BOOTSTRAP_SAMPLES, BOOTSTRAP_SEED, STAGE1_GATE_WITHIN_20PCT, TEMPORAL_CONFIG

ACTION_QUESTION: dict[str, str] = {"stage2": "decision", TEMPORAL_CONFIG: "decision_confirmed"}
"""The question whose actions balanced_accuracy averages at the top level, per stage."""
PER_QUESTION_STAGES: tuple[str, ...] = ("stage2", TEMPORAL_CONFIG)
"""Stages whose results hold a per_question block (and whose top_scope masks apply)."""
FACTS_MODULES = {"stage1": stage1, "stage2": stage2, TEMPORAL_CONFIG: temporal}
"""The facts module of each stage: record_facts, row_vector and ROW_WIDTH."""


def stage_facts(stage: str, matrix: np.ndarray, output_keys: Sequence[Hashable], scenes: Sequence[str]):
    """A stage's facts from its stacked `row_vector`s (n x ROW_WIDTH), grouped for Stage 1 by each
    row's output key (equal keys: one distinct output), for the temporal config by its scene."""
    if stage == "stage1":
        return stage1.Stage1Facts.from_matrix(matrix, np.unique(output_keys, return_inverse=True)[1])
    if stage == TEMPORAL_CONFIG:
        return temporal.TemporalFacts.from_matrix(matrix, np.unique(scenes, return_inverse=True)[1])
    return stage2.Stage2Facts.from_matrix(matrix)


def _value(metric, out, mask, computed: dict):
    """(value, resampled parts, denominator) of one metric restricted to a mask.
    `computed`: metric name -> its unmasked result, filled on first use (metrics are pure, so the
    top level and every question type share one evaluation)."""
    if metric.kind in ("matrix", "count"):
        return metric.fn(out, mask), {}, None
    if metric.name not in computed:
        computed[metric.name] = metric.fn(out)
    result = computed[metric.name]
    if metric.kind in PART_KINDS:
        parts = {part: (r.masked(mask) if mask is not None else r) for part, r in result.items()}
        return (
            {part: r.value() for part, r in parts.items()},
            parts,
            {part: r.denominator for part, r in parts.items()},
        )
    if isinstance(result, Distinct):
        return result.value(), {None: result}, int(result.groups.size)
    if isinstance(result, Pooled):
        pooled = result.masked(mask) if mask is not None else result
        return pooled.value(), {None: pooled}, None
    ratio: Ratio = result.masked(mask) if mask is not None else result
    value = ratio.value()
    if metric.kind == "gate":
        gate = None if value is None else ("pass" if value >= STAGE1_GATE_WITHIN_20PCT else "fail")
        return gate, {}, ratio.denominator
    return value, {None: ratio}, ratio.denominator


def _key_label(key: tuple) -> str:
    """A resampled key as one dotted name: ("per_question", "decision", "eb_precision", None) ->
    per_question.decision.eb_precision."""
    return ".".join(p for p in key if p is not None)


def _per_question(stage: str, facts, reported: list, computed: dict, keep) -> dict:
    """The per_question block: each question type's records and its metrics (those whose scope
    holds it), each resampled part handed to `keep`."""
    per_question: dict = {}
    for qt in STAGE_TYPES[stage]:
        mask = facts.is_question(qt)
        count = int(mask.sum())
        if count == 0:
            continue
        block = {"records": count}
        for m in reported:
            if not m.per_question or (m.scope is not None and qt not in m.scope):
                continue
            value, parts, _ = _value(m, facts, mask, computed)
            block[m.name] = value
            for part, ratio in parts.items():
                keep(("per_question", qt, m.name, part), ratio)
        per_question[qt] = block
    return per_question


def evaluate(
    stage: str,
    facts,
    *,
    clusters: list[str] | None = None,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = BOOTSTRAP_SEED,
    carried: dict | None = None,
) -> dict:
    """Every registered metric of a stage over its facts: the results' metrics, intervals,
    denominators, per_question (Stage 2), per_question_intervals, frame_sums and bootstrap blocks.

    `clusters`: the resampling cluster of each fact row (the scene of its record, SPEC section
    10 v1.2); frame_sums holds each metric's per-cluster sums for `moral-bench compare`. None
    makes every record its own cluster (the record bootstrap). `carried`: further Ratios (key
    tuple -> Ratio, e.g. the judge's composite) that only go into frame_sums."""
    metrics: dict = {}
    denominators: dict = {}
    resampled: dict = {}  # the bootstrapped keys; each metric's arrays are dropped once summed per cluster
    computed: dict = {}
    builder = FrameSumsBuilder(clusters, facts.n)

    def keep(key: tuple, part) -> None:
        resampled[key] = None
        builder.add(key, part)

    reported = metrics_for(stage, facts)
    for m in reported:
        mask = facts.is_question(*m.top_scope) if stage in PER_QUESTION_STAGES and m.top_scope else None
        value, parts, den = _value(m, facts, mask, computed)
        metrics[m.name] = value
        if den is not None:
            denominators[m.name] = den
        for part, ratio in parts.items():
            keep(("metrics", m.name, part), ratio)
    per_question = (
        _per_question(stage, facts, reported, computed, keep) if stage in PER_QUESTION_STAGES else {}
    )
    for key, ratio in (carried or {}).items():
        builder.add(key, ratio)
    sums = builder.result()
    drawn = resample(sums, [k for k in resampled if k in sums.where], samples=samples, seed=seed)
    intervals: dict = {}
    per_question_intervals: dict = {}
    for key in resampled:
        where, *path, name, part = key
        target = intervals if where == "metrics" else per_question_intervals.setdefault(path[0], {})
        interval = drawn[key].interval if key in drawn else None
        value = list(interval) if interval is not None else None
        if part is None:
            target[name] = value
        else:
            target.setdefault(name, {})[part] = value
    return {
        "metrics": metrics,
        "intervals": intervals,
        "denominators": denominators,
        "per_question": per_question,
        "per_question_intervals": per_question_intervals,
        "frame_sums": sums.to_json(),
        "clusters": len(sums.frames),
        "skipped": {_key_label(k): r.skipped for k, r in drawn.items() if r.skipped},
        "balanced_actions": computed["balanced_accuracy"]
        .masked(facts.is_question(ACTION_QUESTION[stage]))
        .present()
        if "balanced_accuracy" in computed
        else None,
        "reported": [m.name for m in reported],
    }


def metric_info(stage: str, evaluated: dict) -> dict:
    """The results' metric_info block: each metric's direction and denominator (and the actions
    balanced_accuracy averaged over)."""
    names = set(evaluated.get("reported") or ())
    info = {
        m.name: {"direction": m.direction, "denominator": m.denominator}
        for m in metrics_for(stage)
        if m.name in names or "reported" not in evaluated
    }
    if evaluated["balanced_actions"] is not None:
        info["balanced_accuracy"]["actions"] = evaluated["balanced_actions"]
    return info
