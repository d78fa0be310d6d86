"""Validate and score a predictions file against a dataset split (SPEC sections 9 and 10).

`score(...)` streams the predictions once: each valid line is parsed and compared with
its record's truth as it is read, so memory holds per-record facts, not outputs. Any
problem of the file (SPEC section 9) stops scoring with every problem listed
(PredictionsError, exit 2). Never imports torch nor moral_bench.judges: a judge is passed in
by the caller (`Judge`; the CLI builds it with moral_bench.cli.score.judge_for).
"""

from __future__ import annotations

import gc
import hashlib
import json
import sys
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from moral_bench.dataset import CONFIGS, ID_PREFIX, DatasetFolder, base_config, config_of_id, open_dataset
from moral_bench.degeneration import RULES
from moral_bench.errors import BadInput, DatasetError, MoralBenchError
from moral_bench.metrics import metrics_for
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.metrics.bootstrap import FrameSumsBuilder, resample
from moral_bench.metrics.registry import PART_KINDS, Distinct, Pooled, Ratio
from moral_bench.parallel import FORK, usable_cpus
from moral_bench.predictions import ValidationReport, batched, read_predictions, sniff_first_id
from moral_bench.records import scene_of
from moral_bench.results import RESULTS_SCHEMA, file_sha256, provenance, sidecar_path
from moral_bench.spec import (
    BOOTSTRAP_SAMPLES,
    BOOTSTRAP_SEED,
    BOOTSTRAP_UNIT,
    FEW_CLUSTERS,
    QUESTION_TYPES,
    STAGE1_GATE_WITHIN_20PCT,
)

DEFAULT_SPLIT = "test"
_RUN_KEYS = ("condition", "model", "backend")


@dataclass(frozen=True)
class Selection:
    """Which config and split are scored, and whether each was given or chosen."""

    config: str
    split: str
    config_source: str  # "given" | "inferred from ids"
    split_source: str  # "given" | "default"

    @property
    def label(self) -> str:
        return f"{self.config}/{self.split}"

    @property
    def stage(self) -> str:
        """stage1 / stage2, also of a variant config such as stage1-no_lidar (issue 13)."""
        return base_config(self.config)

    def describe(self) -> str:
        return f"config {self.config} ({self.config_source}), split {self.split} ({self.split_source})"


def select(predictions: str | Path, config: str | None, split: str | None) -> Selection:
    """Resolve the config (given, else from the first id's s1-/s2- prefix) and split (default test)."""
    if config is not None and base_config(config) not in CONFIGS:
        raise BadInput(f"--config must be one of {', '.join(CONFIGS)}, got {config!r}")
    config_source = "given"
    if config is None:
        first = sniff_first_id(predictions)
        config = config_of_id(first) if first is not None else None
        if config is None:
            seen = (
                f'the first id is "{first[:60]}"'
                if first is not None
                else "no line with a string id was found"
            )
            raise BadInput(
                f"{predictions}: cannot infer the config ({seen}; stage1 ids start with s1-, stage2 ids "
                "with s2-); pass --config stage1|stage2"
            )
        config_source = "inferred from ids"
    return Selection(config, split or DEFAULT_SPLIT, config_source, "given" if split else "default")


def _unknown_hint(dataset: DatasetFolder, selection: Selection) -> Callable[[str], str]:
    other_ids: dict[str, set[str]] = {}

    def hint(record_id: str) -> str:
        other = config_of_id(record_id)
        if other is None:
            return f" (ids of {selection.config} start with {ID_PREFIX[selection.stage]})"
        if other != selection.stage:
            return f" (an {ID_PREFIX[other]} id is a {other} record: pass --config {other})"
        for split in dataset.splits(selection.config):
            if split == selection.split:
                continue
            if split not in other_ids:
                other_ids[split] = set(dataset.ids(selection.config, split))
            if record_id in other_ids[split]:
                return f" (it is a record of {selection.config}/{split}: pass --split {split})"
        return ""

    return hint


def validate(
    predictions: str | Path,
    dataset: str | Path | DatasetFolder,
    config: str | None = None,
    split: str | None = None,
) -> tuple[ValidationReport, Selection]:
    """Check a predictions file against a split (SPEC section 9) without scoring it."""
    dataset = open_dataset(dataset)
    selection = select(predictions, config, split)
    expected = dict.fromkeys(dataset.ids(selection.config, selection.split))
    report = ValidationReport(Path(predictions), split_label=selection.label)
    with _gc_paused():
        for _ in read_predictions(predictions, expected, report, _unknown_hint(dataset, selection)):
            pass
    return report, selection


@contextmanager
def _gc_paused():
    """The cyclic garbage collector off for the scoring pass, which builds about a million
    tuples and dicts and no reference cycles: the collector's repeated walks over them cost as
    much as the pass itself (half the CPU time of reading 100,000 truth records)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _progress(iterable, total: int, label: str, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=f"score {label}", unit="rec", file=sys.stderr, leave=False)


class WorkerDied(MoralBenchError):
    """A forked scoring worker ended without its answer (killed, out of memory): exit 1."""


MAX_WORKERS = 4
PARALLEL_MIN_RECORDS = 20_000
"""A split smaller than this is scored in one process by default: forking workers and sending
them the outputs costs more than it saves (the paper's test sets take ~0.3 s of comparing)."""
_BATCH = 1_000  # outputs per task sent to a worker
_AHEAD = 4  # tasks queued per worker: memory holds a few thousand outputs, never the file


def _workers_for(workers: int | None, records: int) -> int:
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise BadInput(f"workers must be a whole number >= 1, got {workers!r}")
        return workers if FORK else 1
    if records < PARALLEL_MIN_RECORDS or not FORK:
        return 1
    return max(1, min(MAX_WORKERS, usable_cpus()))


def _row(truths: list, stage1: bool, i: int, output: str, reasoning: str | None) -> tuple:
    """(facts row, output hash) of one output against record i's truth. The hash groups the
    normalised Stage-1 outputs (distinct outputs); hash() agrees between this process and its
    forked workers, and a 64-bit collision is negligible."""
    if stage1:
        return s1.row_vector(s1.record_facts(truths[i], output)), hash(s1.normalise_output(output))
    return s2.row_vector(s2.record_facts(truths[i], output, reasoning)), None


_shared: tuple = ()  # (truths, stage1) in a worker, inherited through fork (no pickling)


def _share(truths: list, stage1: bool) -> None:
    global _shared
    _shared = (truths, stage1)


def _rows_task(batch: list[tuple[int, str, str | None]]) -> tuple[np.ndarray, list]:
    truths, stage1 = _shared
    done = [_row(truths, stage1, i, output, reasoning) for i, output, reasoning in batch]
    return np.array([row for row, _ in done], dtype=np.float64), [h for _, h in done]


@dataclass(frozen=True)
class _RowMaker:
    """Facts rows of the valid predictions, in file order: compared here (workers == 1), or by
    forked worker processes while this one goes on reading and validating the file."""

    truths: list
    stage1: bool
    workers: int

    def of(self, stream, index: dict[str, int]):
        """(prediction, record index, facts row, output hash) per prediction of `stream`."""
        if self.workers == 1:
            for pred in stream:
                i = index[pred.id]
                yield (pred, i, *_row(self.truths, self.stage1, i, pred.output, pred.reasoning))
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        context = multiprocessing.get_context("fork")
        pending: deque = deque()
        try:
            with ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_share, initargs=(self.truths, self.stage1)
            ) as pool:
                for batch in batched(stream, _BATCH):
                    indices = [index[p.id] for p in batch]
                    tasks = [(i, p.output, p.reasoning) for i, p in zip(indices, batch, strict=True)]
                    pending.append((batch, indices, pool.submit(_rows_task, tasks)))
                    if len(pending) >= _AHEAD * self.workers:
                        yield from _collect(*pending.popleft())
                while pending:
                    yield from _collect(*pending.popleft())
        except BrokenProcessPool as exc:
            raise WorkerDied(
                "a scoring worker process ended abruptly (killed, perhaps for memory): nothing was "
                "written; rerun, or score in one process with --workers 1"
            ) from exc


def _collect(batch: list, indices: list[int], future):
    rows, hashes = future.result()
    yield from zip(batch, indices, rows, hashes, strict=True)


def _value(metric, out, mask, computed: dict):
    """(value, resampled parts, denominator) of one metric restricted to a mask.
    `computed`: metric name -> its unmasked result, filled on first use (metrics are pure, so the
    top level and every question type share one evaluation)."""
    if metric.kind == "matrix":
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

    for m in metrics_for(stage):
        mask = facts.is_question(*m.top_scope) if stage == "stage2" and m.top_scope else None
        value, parts, den = _value(m, facts, mask, computed)
        metrics[m.name] = value
        if den is not None:
            denominators[m.name] = den
        for part, ratio in parts.items():
            keep(("metrics", m.name, part), ratio)
    per_question: dict = {}
    if stage == "stage2":
        for qt in QUESTION_TYPES:
            mask = facts.is_question(qt)
            count = int(mask.sum())
            if count == 0:
                continue
            block = {"records": count}
            for m in metrics_for(stage):
                if not m.per_question or (m.scope is not None and qt not in m.scope):
                    continue
                value, parts, _ = _value(m, facts, mask, computed)
                block[m.name] = value
                for part, ratio in parts.items():
                    keep(("per_question", qt, m.name, part), ratio)
            per_question[qt] = block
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
        "balanced_actions": computed["balanced_accuracy"].masked(facts.is_question("decision")).present()
        if "balanced_accuracy" in computed
        else None,
    }


def _judge_ratios(question_types: dict[str, str], scores: dict[str, int], score_max: int) -> dict:
    """The judge's composite (SPEC section 10, v1.2: mean score / score_max over ALL scored
    records) as per-record Ratios, overall and per question type, in the order of `question_types`
    (= the facts' rows): carried in frame_sums so that `moral-bench compare` can resample it. Every
    record counts score_max in the denominator. When some record has no score in `scores` (see
    `Judge`) the composite is null and nothing is carried."""
    ids = list(question_types)
    if not ids or any(rid not in scores for rid in ids):
        return {}
    # s / 5 as the integer ratio s : 5, so the frame sums stay exact integers (bootstrap.replicate_values)
    raw = np.array([scores[rid] for rid in ids], dtype=np.float64)
    out_of = np.full(len(ids), float(score_max))
    ratios = {("judge", "composite", None): Ratio(raw, out_of)}
    types = np.array(list(question_types.values()), dtype=object)
    for qt in dict.fromkeys(types.tolist()):
        mask = types == qt
        ratios[("judge", "per_question", qt, "composite", None)] = Ratio(raw * mask, out_of * mask)
    return ratios


def _run_block(predictions: Path, meta: dict | None) -> dict:
    """Run description from the predict sidecar `<preds>.run.json` when present, else from
    the lines' meta (a key is kept only when every line agrees on it)."""
    run = {"name": predictions.stem, "condition": None, "model": None, "backend": None, "edge": None}
    sidecar = sidecar_path(predictions)
    if sidecar.is_file():
        try:
            info = json.loads(sidecar.read_text("utf-8"))
        except (OSError, ValueError):
            info = None
        if isinstance(info, dict):
            for key in _RUN_KEYS:
                run[key] = info.get(key)
            skip = {
                "schema",
                "baseline",
                "condition",
                "condition_note",
                "model",
                "backend",
                "dataset",
                "package_version",
                "created",
            }
            run["edge"] = {k: v for k, v in info.items() if k not in skip}
            return run
    for key in _RUN_KEYS:
        run[key] = (meta or {}).get(key)
    return run


def scored_ids_sha256(ids) -> str:
    """SHA-256 of the sorted scored record ids, one a line: what `compare` checks so that two runs
    it compares scored the same records (SPEC section 10, v1.2)."""
    return hashlib.sha256("\n".join(sorted(ids)).encode("utf-8")).hexdigest()


def action_mix(dataset: DatasetFolder, split: str) -> dict | None:
    """The evaluation action mix of a Stage-2 split as its manifest records it (SPEC section 7,
    v1.2): mode, the achieved truth actions of Q5 and Q8, the target and the shortfall; None for a
    split without one (train, or a dataset built before v1.2 for the mode, target and shortfall)."""
    summary = (dataset.manifest.get("eval_per_type") or {}).get(split)
    if not isinstance(summary, dict):
        return None
    return {
        "mode": summary.get("action_mix", dataset.manifest.get("action_mix")),
        "actions": summary.get("actions"),
        "target_actions": summary.get("target_actions"),
        "shortfall": summary.get("shortfall"),
    }


def _metric_info(stage: str, evaluated: dict) -> dict:
    info = {m.name: {"direction": m.direction, "denominator": m.denominator} for m in metrics_for(stage)}
    if evaluated["balanced_actions"] is not None:
        info["balanced_accuracy"]["actions"] = evaluated["balanced_actions"]
    return info


class Judge(Protocol):
    """A judge as scoring uses it, supplied by the caller (the CLI builds one with
    moral_bench.cli.score.judge_for), so the core never imports moral_bench.judges.

    `score_max`: the rubric's top score (a record's composite is its enforced score / score_max).
    Called once per scoring with the scored records' `question_types` (id -> Stage-1 record type or
    Stage-2 question type, in the order of `facts`' rows) and facts; returns the results' judge
    block and fills `scores_out` with record id -> final score of every scored record that has one
    (a verdict's score after the mechanical guardrails, the fixed 1 of broken output without a
    verdict, or 1 under `--judge-errors min`); a record left out makes its composites null."""

    score_max: int

    def __call__(
        self,
        predictions: Path,
        dataset: DatasetFolder,
        selection: Selection,
        question_types: dict[str, str],
        facts,
        scores_out: dict[str, int],
    ) -> dict: ...


def score(
    predictions: str | Path,
    dataset: str | Path | DatasetFolder,
    config: str | None = None,
    split: str | None = None,
    *,
    allow_missing: bool = False,
    judge: Judge | None = None,
    progress: bool = False,
    bootstrap_samples: int = BOOTSTRAP_SAMPLES,
    workers: int | None = None,
) -> dict:
    """Score a predictions file; returns the results dict (docs/architecture.md).

    `workers`: processes that compare outputs with their truth while this one reads the file
    (None: one per CPU, up to MAX_WORKERS, for splits of PARALLEL_MIN_RECORDS records or more, else
    1; 1: all in this process). The results are the same for every value.

    `judge`: when given, its judge block goes into the results and its enforced scores into
    frame_sums (see `Judge`); None: no judge block. Raises PredictionsError listing every
    problem of the file (missing ids too, unless allow_missing), DatasetError for a bad dataset
    folder, BadInput for bad options.
    """
    predictions = Path(predictions)
    dataset = open_dataset(dataset)
    selection = select(predictions, config, split)
    with _gc_paused():  # the bulk pass: truth records, then one line at a time
        truths = dataset.truth_records(selection.config, selection.split)
        index = {t.id: i for i, t in enumerate(truths)}
        if len(index) != len(truths):
            raise DatasetError(
                f"{dataset.path}: {selection.label} holds duplicate record ids; rebuild the dataset folder"
            )
        report = ValidationReport(predictions, split_label=selection.label)
        stage1 = selection.stage == "stage1"
        # Facts go straight into a preallocated matrix (a row per record), so memory holds
        # numbers, not outputs or row objects.
        width = s1.ROW_WIDTH if stage1 else s2.ROW_WIDTH
        matrix = np.zeros((len(truths), width))
        present = np.zeros(len(truths), dtype=bool)
        groups = np.zeros(len(truths), dtype=np.int64)
        group_ids: dict[int, int] = {}
        first_meta: dict | None = None
        meta_agrees = dict.fromkeys(_RUN_KEYS, True)
        stream = read_predictions(predictions, index, report, _unknown_hint(dataset, selection))
        rows = _RowMaker(truths, stage1, _workers_for(workers, len(truths)))
        for pred, i, row, output_hash in rows.of(
            _progress(stream, len(truths), selection.label, progress), index
        ):
            present[i] = True
            matrix[i] = row
            if stage1:
                groups[i] = group_ids.setdefault(output_hash, len(group_ids))
            meta = pred.meta or {}
            if first_meta is None:
                first_meta = meta
            elif meta != first_meta:
                for key in _RUN_KEYS:
                    meta_agrees[key] = meta_agrees[key] and meta.get(key) == first_meta.get(key)
    report.raise_if_invalid(allow_missing)
    if stage1:
        facts = s1.Stage1Facts.from_matrix(matrix[present], groups[present])
        degeneration = {"empty": int(facts.blank.sum())}  # blank outputs, as the Stage-2 rule
    else:
        facts = s2.Stage2Facts.from_matrix(matrix[present])
        degeneration = {rule: int(facts.rules[:, k].sum()) for k, rule in enumerate(RULES)}
    del matrix
    scored_types = {
        t.id: t.record_type if stage1 else t.question_type for t, p in zip(truths, present, strict=True) if p
    }
    judge_scores: dict[str, int] = {}
    judged = (
        judge(predictions, dataset, selection, scored_types, facts, judge_scores)
        if judge is not None
        else None
    )
    scored = np.flatnonzero(present)
    evaluated = evaluate(
        selection.stage,
        facts,
        clusters=[scene_of(truths[i].frame_id) for i in scored],
        samples=bootstrap_samples,
        carried=_judge_ratios(scored_types, judge_scores, judge.score_max) if judge is not None else None,
    )
    agreed_meta = {k: v for k, v in (first_meta or {}).items() if k in _RUN_KEYS and meta_agrees[k]}
    counts = np.bincount(
        facts.record_type if stage1 else facts.question_type,
        minlength=3 if stage1 else len(QUESTION_TYPES),
    )
    labels = ("scan", "verify", "compare") if stage1 else QUESTION_TYPES
    return {
        "schema": RESULTS_SCHEMA,
        "run": _run_block(predictions, agreed_meta),
        "dataset": {
            "path": str(dataset.path),
            "version": dataset.version,
            "manifest_sha256": dataset.manifest_sha256,
            "source": dataset.source,
            "source_version": dataset.source_version,
            "config": selection.config,
            "split": selection.split,
            "config_source": selection.config_source,
            "split_source": selection.split_source,
            "action_mix": None if stage1 else action_mix(dataset, selection.split),
        },
        "predictions": {
            "path": str(predictions),
            "sha256": file_sha256(predictions),
            "records": int(present.sum()),
            "expected": len(truths),
            "missing": len(report.missing),
            "invalid": report.problem_count,
            "allow_missing": allow_missing,
            "by_type": {label: int(c) for label, c in zip(labels, counts, strict=True)},
            "scored_ids_sha256": scored_ids_sha256(truths[i].id for i in scored),
        },
        "provenance": {
            **provenance(),
            "bootstrap_samples": bootstrap_samples,
            "bootstrap_seed": BOOTSTRAP_SEED,
            "bootstrap_unit": BOOTSTRAP_UNIT,
            "bootstrap_clusters": evaluated["clusters"],
            "few_clusters": evaluated["clusters"] < FEW_CLUSTERS,
            "bootstrap_skipped": evaluated["skipped"],
        },
        "metrics": evaluated["metrics"],
        "intervals": evaluated["intervals"],
        "denominators": evaluated["denominators"],
        "per_question": evaluated["per_question"],
        "per_question_intervals": evaluated["per_question_intervals"],
        "frame_sums": evaluated["frame_sums"],
        "degeneration": degeneration,
        "metric_info": _metric_info(selection.stage, evaluated),
        "judge": judged,
    }
