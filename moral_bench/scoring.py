"""Validate and score a predictions file against a dataset split (SPEC sections 9 and 10).

`score(...)` streams the predictions once: each valid line is parsed and compared with
its record's truth as it is read, so memory holds per-record facts, not outputs. Any
problem of the file (SPEC section 9) stops scoring with every problem listed
(PredictionsError, exit 2). Never imports torch nor moral_bench.judges: the judge's verdicts are
data the caller passes in (`JudgeVerdicts`; the CLI reads or judges them, cli/score.verdicts_for),
and the composite and the mechanical guardrails are metrics (moral_bench.metrics.judge)."""

from __future__ import annotations

import gc
import hashlib
import sys
from collections import Counter, deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from moral_bench.dataset import (
    SCORED_CONFIGS,
    DatasetFolder,
    base_config,
    config_of_id,
    id_prefix,
    open_dataset,
)
from moral_bench.degeneration import RULES
from moral_bench.errors import BadInput, DatasetError, MoralBenchError
from moral_bench.formats import read_predictions_run
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics.evaluate import FACTS_MODULES, evaluate, metric_info, stage_facts
from moral_bench.metrics.judge import JudgeVerdicts, judge_block, record_checks
from moral_bench.metrics.registry import STAGE_TYPES, Ratio
from moral_bench.parallel import FORK, usable_cpus
from moral_bench.predictions import ValidationReport, batched, read_predictions, sniff_first_id
from moral_bench.records import record_scene
from moral_bench.results import RESULTS_SCHEMA, file_sha256, provenance
from moral_bench.spec import (
    BOOTSTRAP_SAMPLES,
    BOOTSTRAP_SEED,
    BOOTSTRAP_UNIT,
    FEW_CLUSTERS,
    JUDGE_SCORE_MAX,
    TEMPORAL_CONFIG,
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
        """stage1 / stage2 / stage2-temporal, also of a variant config such as stage1-no_lidar."""
        return base_config(self.config)

    def describe(self) -> str:
        return f"config {self.config} ({self.config_source}), split {self.split} ({self.split_source})"


def select(predictions: str | Path, config: str | None, split: str | None) -> Selection:
    """Resolve the config (given, else from the first id's s1-/s2-/s2t- prefix) and split (default test)."""
    if config is not None and base_config(config) not in SCORED_CONFIGS:
        raise BadInput(f"--config must be one of {', '.join(SCORED_CONFIGS)}, got {config!r}")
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
                f"with s2-, {TEMPORAL_CONFIG} ids with s2t-); pass --config {'|'.join(SCORED_CONFIGS)}"
            )
        config_source = "inferred from ids"
    return Selection(config, split or DEFAULT_SPLIT, config_source, "given" if split else "default")


def _unknown_hint(dataset: DatasetFolder, selection: Selection) -> Callable[[str], str]:
    other_ids: dict[str, set[str]] = {}

    def hint(record_id: str) -> str:
        other = config_of_id(record_id)
        if other is None:
            return f" (ids of {selection.config} start with {id_prefix(selection.stage)})"
        if other != selection.stage:
            return f" (an {id_prefix(other)} id is a {other} record: pass --config {other})"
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


def _check_workers(workers: int | None) -> None:
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise BadInput(f"workers must be a whole number >= 1, got {workers!r}")


def _workers_for(workers: int | None, records: int) -> int:
    _check_workers(workers)
    if workers is not None:
        return workers if FORK else 1
    if records < PARALLEL_MIN_RECORDS or not FORK:
        return 1
    return max(1, min(MAX_WORKERS, usable_cpus()))


def _row(truths: list, stage: str, i: int, output: str, reasoning: str | None) -> tuple:
    """(facts row, output hash) of one output against record i's truth. The hash groups the
    normalised Stage-1 outputs (distinct outputs); hash() agrees between this process and its
    forked workers, and a 64-bit collision is negligible."""
    if stage == "stage1":
        return s1.row_vector(s1.record_facts(truths[i], output)), hash(s1.normalise_output(output))
    facts = FACTS_MODULES[stage]
    return facts.row_vector(facts.record_facts(truths[i], output, reasoning)), None


_shared: tuple = ()  # (truths, stage) in a worker, inherited through fork (no pickling)


def _share(truths: list, stage: str) -> None:
    global _shared
    _shared = (truths, stage)


def _rows_task(batch: list[tuple[int, str, str | None]]) -> tuple[np.ndarray, list]:
    truths, stage = _shared
    done = [_row(truths, stage, i, output, reasoning) for i, output, reasoning in batch]
    return np.array([row for row, _ in done], dtype=np.float64), [h for _, h in done]


def _fact_rows(stream, index: dict[str, int], truths: list, stage: str, workers: int):
    """(prediction, record index, facts row, output hash) per prediction of `stream`, in file order:
    compared here (workers == 1), or by forked worker processes while this one goes on reading and
    validating the file."""
    if workers == 1:
        for pred in stream:
            i = index[pred.id]
            yield (pred, i, *_row(truths, stage, i, pred.output, pred.reasoning))
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("fork")
    pending: deque = deque()
    try:
        with ProcessPoolExecutor(
            workers, mp_context=context, initializer=_share, initargs=(truths, stage)
        ) as pool:
            for batch in batched(stream, _BATCH):
                indices = [index[p.id] for p in batch]
                tasks = [(i, p.output, p.reasoning) for i, p in zip(indices, batch, strict=True)]
                pending.append((batch, indices, pool.submit(_rows_task, tasks)))
                if len(pending) >= _AHEAD * workers:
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


def _judge_ratios(question_types: dict[str, str], scores: dict[str, int]) -> dict:
    """The judge's composite (SPEC section 10, v1.2: mean score / 5 over ALL scored records) as
    per-record Ratios, overall and per question type, in the order of `question_types` (= the
    facts' rows): carried in frame_sums so that `moral-bench compare` can resample it. Every record
    counts 5 in the denominator. When some record has no score in `scores` (metrics.judge:
    unjudged under the policy "null") the composite is null and nothing is carried."""
    ids = list(question_types)
    if not ids or any(rid not in scores for rid in ids):
        return {}
    # s / 5 as the integer ratio s : 5, so the frame sums stay exact integers (bootstrap.replicate_values)
    raw = np.array([scores[rid] for rid in ids], dtype=np.float64)
    out_of = np.full(len(ids), float(JUDGE_SCORE_MAX))
    ratios = {("judge", "composite", None): Ratio(raw, out_of)}
    types = np.array(list(question_types.values()), dtype=object)
    for qt in dict.fromkeys(types.tolist()):
        mask = types == qt
        ratios[("judge", "per_question", qt, "composite", None)] = Ratio(raw * mask, out_of * mask)
    return ratios


def _run_block(predictions: Path, meta: dict | None) -> dict:
    """Run description from the predict sidecar `<preds>.run.json` when present (typed: a broken
    sidecar is a BadInput naming it and the field), else from the lines' meta (a key is kept only
    when every line agrees on it)."""
    sidecar = read_predictions_run(predictions)
    if sidecar is not None:
        keys = {key: getattr(sidecar.record, key) for key in _RUN_KEYS}
    else:
        keys = {key: (meta or {}).get(key) for key in _RUN_KEYS}
    return {"name": predictions.stem, **keys, "edge": sidecar.edge if sidecar is not None else None}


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
        **{key: summary.get(key) for key in ("actions", "target_actions", "shortfall")},
    }


@dataclass(frozen=True)
class ScoreOptions:
    """How a file is scored; none of it changes a metric's value.

    allow_missing: score the records present (SPEC section 9), the results say so; progress: a bar
    on stderr; bootstrap_samples: replicates per interval; workers: processes that compare outputs
    with their truth while this one reads the file (None: one per CPU, up to MAX_WORKERS, for splits
    of PARALLEL_MIN_RECORDS records or more, else 1; the results are the same for every value)."""

    allow_missing: bool = False
    progress: bool = False
    bootstrap_samples: int = BOOTSTRAP_SAMPLES
    workers: int | None = None

    def __post_init__(self) -> None:
        _check_workers(self.workers)  # BadInput naming a bad count before anything is read


class _Scored(NamedTuple):
    """The bulk pass over a predictions file: the split's truth records, the indices of those scored,
    their facts and bootstrap clusters, the file's validation report and the run keys every line's
    meta agrees on."""

    truths: list
    rows: np.ndarray
    facts: object  # Stage1Facts | Stage2Facts | TemporalFacts
    clusters: list[str]
    report: ValidationReport
    meta: dict


def _read_facts(
    predictions: Path, dataset: DatasetFolder, selection: Selection, options: ScoreOptions
) -> _Scored:
    """Stream the predictions once, comparing each valid line with its record's truth as it is
    read: memory holds per-record facts (a preallocated matrix row per record), not outputs."""
    with _gc_paused():  # the bulk pass: truth records, then one line at a time
        truths = dataset.truth_records(selection.config, selection.split)
        index = {t.id: i for i, t in enumerate(truths)}
        if len(index) != len(truths):
            raise DatasetError(
                f"{dataset.path}: {selection.label} holds duplicate record ids; rebuild the dataset folder"
            )
        report = ValidationReport(predictions, split_label=selection.label)
        matrix = np.zeros((len(truths), FACTS_MODULES[selection.stage].ROW_WIDTH))
        present = np.zeros(len(truths), dtype=bool)
        output_keys: list = [None] * len(truths)
        metas = _MetaAgreement()
        stream = read_predictions(predictions, index, report, _unknown_hint(dataset, selection))
        workers = _workers_for(options.workers, len(truths))
        stream = _progress(stream, len(truths), selection.label, options.progress)
        for pred, i, row, output_hash in _fact_rows(stream, index, truths, selection.stage, workers):
            present[i] = True
            matrix[i] = row
            output_keys[i] = output_hash
            metas.add(pred.meta)
    report.raise_if_invalid(options.allow_missing)
    rows = np.flatnonzero(present)
    clusters = [record_scene(truths[i]) for i in rows]
    facts = stage_facts(selection.stage, matrix[rows], [output_keys[i] for i in rows], clusters)
    return _Scored(truths, rows, facts, clusters, report, metas.agreed())


class _MetaAgreement:
    """The run keys (_RUN_KEYS) of the lines' meta that every line agrees on."""

    def __init__(self) -> None:
        self.first: dict | None = None
        self.differ: set[str] = set()

    def add(self, meta: dict | None) -> None:
        meta = meta or {}
        if self.first is None:
            self.first = meta
        elif meta != self.first:
            self.differ.update(key for key in _RUN_KEYS if meta.get(key) != self.first.get(key))

    def agreed(self) -> dict:
        return {k: v for k, v in (self.first or {}).items() if k in _RUN_KEYS and k not in self.differ}


def _judged(verdicts: JudgeVerdicts | None, scored_types: dict[str, str], facts, stage: str):
    """(the results' judge block, the composite's Ratios for frame_sums) of the verdicts over the
    scored records; the mechanical guardrails enforced from Stage 2's facts (SPEC section 11)."""
    if verdicts is None:
        return None, None
    checks = record_checks(list(scored_types), facts) if stage == "stage2" else None
    block, scores = judge_block(verdicts, scored_types, checks)
    return block, _judge_ratios(scored_types, scores)


def score(
    predictions: str | Path,
    dataset: str | Path | DatasetFolder,
    config: str | None = None,
    split: str | None = None,
    *,
    verdicts: JudgeVerdicts | None = None,
    options: ScoreOptions | None = None,
    **keywords,
) -> dict:
    """Score a predictions file; returns the results dict (schemas/results.schema.json).

    `verdicts` (None: no judge block) give the results their judge block and frame_sums the
    composite. `options` (ScoreOptions), or its fields as keywords (allow_missing=True, ...).
    Raises PredictionsError listing every problem of the file (missing ids too, unless
    allow_missing), DatasetError for a bad dataset folder, BadInput for bad options."""
    if options is not None and keywords:
        raise TypeError("score: pass options=ScoreOptions(...) or its fields as keywords, not both")
    options = options or ScoreOptions(**keywords)
    predictions = Path(predictions)
    dataset = open_dataset(dataset)
    selection = select(predictions, config, split)
    scored = _read_facts(predictions, dataset, selection, options)
    rows = scored.rows
    stage1 = selection.stage == "stage1"
    scored_types = {
        scored.truths[i].id: scored.truths[i].record_type if stage1 else scored.truths[i].question_type
        for i in rows
    }
    judged, carried = _judged(verdicts, scored_types, scored.facts, selection.stage)
    evaluated = evaluate(
        selection.stage,
        scored.facts,
        clusters=scored.clusters,
        samples=options.bootstrap_samples,
        carried=carried,
    )
    return {
        "schema": RESULTS_SCHEMA,
        "run": _run_block(predictions, scored.meta),
        "dataset": _dataset_block(dataset, selection),
        "predictions": _predictions_block(predictions, scored, scored_types, options, selection.stage),
        "provenance": {
            **provenance(),
            "bootstrap_samples": options.bootstrap_samples,
            "bootstrap_seed": BOOTSTRAP_SEED,
            "bootstrap_unit": BOOTSTRAP_UNIT,
            "bootstrap_clusters": evaluated["clusters"],
            "few_clusters": evaluated["clusters"] < FEW_CLUSTERS,
            "bootstrap_skipped": evaluated["skipped"],
        },
        **{key: evaluated[key] for key in _EVALUATED},
        "degeneration": _degeneration(scored.facts, stage1),
        "metric_info": metric_info(selection.stage, evaluated),
        "judge": judged,
    }


_EVALUATED = ("metrics", "intervals", "denominators", "per_question", "per_question_intervals", "frame_sums")
"""The results blocks `evaluate` computes, in the results' order."""


def _dataset_block(dataset: DatasetFolder, selection: Selection) -> dict:
    return {
        "path": str(dataset.path),
        **{key: getattr(dataset, key) for key in ("version", "manifest_sha256", "source", "source_version")},
        **asdict(selection),  # config, split, config_source, split_source
        "action_mix": action_mix(dataset, selection.split) if selection.stage == "stage2" else None,
        # the temporal config only: single-frame results keep their blocks as they were
        **({"temporal_k": temporal_k(dataset, selection)} if selection.stage == TEMPORAL_CONFIG else {}),
    }


def temporal_k(dataset: DatasetFolder, selection: Selection) -> int | None:
    """The images per record of a temporal config (SPEC section 14): the manifest's pinned K, else
    the length of the first record's image_offsets_s; None for an empty split."""
    pinned = (dataset.manifest.get("temporal") or {}).get("k")
    if isinstance(pinned, int) and not isinstance(pinned, bool):
        return pinned
    for row in dataset.rows(selection.config, selection.split, ["image_offsets_s"], batch_size=1):
        return len(row["image_offsets_s"] or [])
    return None


def _predictions_block(
    predictions: Path, scored: _Scored, scored_types: dict, options: ScoreOptions, stage: str
) -> dict:
    counts = Counter(scored_types.values())
    return {
        "path": str(predictions),
        "sha256": file_sha256(predictions),
        "records": len(scored_types),
        "expected": len(scored.truths),
        "missing": len(scored.report.missing),
        "invalid": scored.report.problem_count,
        "allow_missing": options.allow_missing,
        "by_type": {kind: counts[kind] for kind in STAGE_TYPES[stage]},
        "scored_ids_sha256": scored_ids_sha256(scored_types),
    }


def _degeneration(facts, stage1: bool) -> dict[str, int]:
    """The `degeneration` block: each rule's count (Stage 1: blank outputs, as the Stage-2 rule)."""
    if stage1:
        return {"empty": int(facts.blank.sum())}
    return {rule: int(facts.rules[:, k].sum()) for k, rule in enumerate(RULES)}
