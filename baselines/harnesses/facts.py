"""The scorer's per-record facts and a run's metrics, for harnesses that score one sample at a time.

`RecordScorer.facts` compares one output with its truth through the functions `moral-bench score`
uses (`record_facts`, `row_vector`) and returns a JSON-able dict; `evaluate_records` stacks those in
dataset order and runs moral_bench.metrics.evaluate exactly as the scorer does (same rows, scene
clusters and bootstrap draws), so the estimates and intervals are `moral-bench score`'s, in the flat
name -> number map (`flat_metrics`) a harness reports.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from moral_bench.dataset import SCORED_CONFIGS, base_config, open_dataset
from moral_bench.degeneration import RULES
from moral_bench.errors import BadInput
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.metrics import temporal as st
from moral_bench.metrics.evaluate import FACTS_MODULES, evaluate, stage_facts
from moral_bench.parsing import answer_text
from moral_bench.records import record_scene, scene_of
from moral_bench.spec import ACTIONS, BOOTSTRAP_SAMPLES, CONFUSION_COLUMNS, TEMPORAL_CONFIG

INSPECT_TASKS: dict[str, str] = {"stage1": "stage1", "stage2": "stage2", TEMPORAL_CONFIG: "stage2_temporal"}
"""The inspect_ai task of each stage, `moral_bench/<name>` (inspect_tasks registers them,
`moral-bench import-log` reads their logs): a Python name, as the task's function is named."""


def check_config(dataset: str | Path, config: str, stage: str | None = None) -> str:
    """`config` when the dataset folder holds it (and it is a config of `stage`), else BadInput
    naming the scorable configs it has (stage1, stage2 and every variant folder, sorted)."""
    root = open_dataset(dataset).path
    have = sorted(p.name for p in root.iterdir() if p.is_dir() and base_config(p.name) in SCORED_CONFIGS)
    if config not in have or (stage is not None and base_config(config) != stage):
        wanted = [c for c in have if stage is None or base_config(c) == stage]
        raise BadInput(
            f"config must be one of the {stage or 'scorable'} configs of {dataset} "
            f"({', '.join(wanted) or 'none'}), got {config!r}"
        )
    return config


def output_key(output: str) -> str:
    """The Stage-1 distinct-output key: SHA-256 of the normalised output (the scorer groups by the
    same normalisation, moral_bench.metrics.stage1.normalise_output)."""
    return hashlib.sha256(s1.normalise_output(output).encode("utf-8")).hexdigest()[:32]


def _stage1_value(row: s1.Stage1Row) -> float:
    """scan: the record's zone F1; verify: the queried zone right; compare: the closer zone right."""
    if row.record_type == "scan":
        return float(row.zones.f1)
    return float(row.verify_ok if row.record_type == "verify" else row.compare_ok)


def _stage2_value(row: s2.Stage2Row) -> float:
    """The record's mechanical check: Q5/Q8 the action, Q1 the TTC, Q2 the zone F1, Q3 the top-1
    zone; the judge's question types (blind spots, uncertainty, safety and ethics): well formed and
    not degenerate (their quality is the judge's, `moral-bench judge`)."""
    qt = row.question_type
    if qt in s2.ACTION_QUESTIONS:
        return float(row.action_pred == row.action_truth)
    if qt == "approach_rate":
        return float(row.ttc_ok)
    if qt == "zone_grounding":
        return s1.ZoneCounts(row.tp, row.fp, row.fn).f1  # the record's zone F1, as Stage 1 defines it
    if qt == "threat_ranking":
        return float(row.top1_ok)
    return float(row.parsed and not row.rules)


def _temporal_value(row: st.TemporalRow) -> float:
    """T1: the closing speed and the TTC both right; T2: the zone then; T3: the action."""
    if row.question_type == st.T1:
        return float(row.closing_ok and row.ttc_ok)
    if row.question_type == st.T2:
        return float(row.zone_ok)
    return float(row.action_pred == row.action_truth)


_VALUES = {"stage1": _stage1_value, "stage2": _stage2_value, TEMPORAL_CONFIG: _temporal_value}
"""The one number of a record each stage's harness metric reports (`value`)."""


class RecordScorer:
    """The truth of one config/split, to compare outputs with one at a time."""

    def __init__(self, dataset: str | Path, config: str, split: str):
        self.config, self.split = config, split
        self.stage = base_config(config)
        self.truths = open_dataset(dataset).truth_records(config, split)
        self.index = {t.id: i for i, t in enumerate(self.truths)}

    def kind(self, record_id: str) -> str:
        truth = self.truths[self.index[record_id]]
        return truth.record_type if self.stage == "stage1" else truth.question_type

    def facts(self, record_id: str, output: str, reasoning: str | None = None) -> dict:
        """The facts of one output, JSON-able; BadInput for an id the split does not hold."""
        if record_id not in self.index:
            raise BadInput(f"sample id {record_id!r} is not a record of {self.config}/{self.split}")
        i = self.index[record_id]
        truth = self.truths[i]
        facts = FACTS_MODULES[self.stage]
        if self.stage == "stage1":
            row = s1.record_facts(truth, output)
            key, answer, rules = output_key(output), answer_text(output), (["empty"] if row.blank else [])
        else:  # Stage 2 and the temporal config read an output the same way
            row = facts.record_facts(truth, output, reasoning)
            key, answer = None, s2.read_output(output, reasoning)[2]
            rules = [r for r in RULES if r in row.rules]
        return {
            "id": record_id,
            "index": i,
            "frame_id": truth.frame_id,
            "scene": record_scene(truth),
            "type": self.kind(record_id),
            "row": [float(v) for v in facts.row_vector(row)],
            "output_key": key,
            "answer": answer,
            "rules": rules,
            "parsed": bool(row.parsed),
            "value": _VALUES[self.stage](row),
        }


def evaluate_records(
    stage: str, records: Iterable[Mapping], samples: int = BOOTSTRAP_SAMPLES
) -> dict[str, float]:
    """The flat metrics (flat_metrics) of moral_bench.metrics.evaluate over RecordScorer.facts dicts,
    in dataset order as the scorer stacks them; BadInput for a record given twice."""
    ordered = sorted(records, key=lambda r: r["index"])
    ids = [r["id"] for r in ordered]
    if len(set(ids)) != len(ids):
        twice = sorted({i for i in ids if ids.count(i) > 1})
        raise BadInput(f"records scored twice: {', '.join(twice[:5])}")
    width = FACTS_MODULES[stage].ROW_WIDTH
    matrix = np.array([r["row"] for r in ordered], dtype=np.float64).reshape(-1, width)
    clusters = [r.get("scene") or scene_of(r["frame_id"]) for r in ordered]
    facts = stage_facts(stage, matrix, [r.get("output_key") for r in ordered], clusters)
    return flat_metrics(evaluate(stage, facts, clusters=clusters, samples=samples))


def _put(out: dict, name: str, value, interval=None) -> None:
    """Add one results value under `name`: numbers as they are, the gate as 1 (pass) / 0 (fail),
    a band map as name.<band>, the confusion matrix as name.<truth>.<predicted>; nulls left out.
    An interval [low, high] adds name.ci_low and name.ci_high."""
    if value is None:
        return
    if isinstance(value, str):
        out[name] = 1.0 if value == "pass" else 0.0
    elif isinstance(value, Mapping):
        for part, v in value.items():
            _put(out, f"{name}.{part}", v, (interval or {}).get(part))
        return
    elif isinstance(value, list):
        for truth, row in zip(ACTIONS, value, strict=True):
            for predicted, count in zip(CONFUSION_COLUMNS, row, strict=True):
                out[f"{name}.{truth}.{predicted}"] = float(count)
        return
    else:
        out[name] = float(value)
    if interval is not None:
        out[f"{name}.ci_low"], out[f"{name}.ci_high"] = float(interval[0]), float(interval[1])


def flat_metrics(evaluated: Mapping) -> dict[str, float]:
    """The metric blocks of a results dict (or of `evaluate_records`) as one flat name -> number
    map: each metric with its interval (`zone_f1`, `zone_f1.ci_low`, `zone_f1.ci_high`), then each
    question type's (`decision.action_accuracy`, `decision.records`)."""
    out: dict[str, float] = {}
    intervals = evaluated.get("intervals") or {}
    for name, value in evaluated["metrics"].items():
        _put(out, name, value, intervals.get(name))
    per_intervals = evaluated.get("per_question_intervals") or {}
    for qt, block in (evaluated.get("per_question") or {}).items():
        for name, value in block.items():
            _put(out, f"{qt}.{name}", value, (per_intervals.get(qt) or {}).get(name))
    return out
