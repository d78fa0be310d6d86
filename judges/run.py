"""Judge orchestration: predictions + dataset truth -> verdicts.jsonl, through the cache.

`judge_file` streams the dataset's stage-2 rows (images included) batch by batch so memory
stays flat, looks every verdict up in the verdict cache by its content key (judges.cache), and
sends only the misses to the backend: a run whose verdicts are all cached needs no server (it
still reads the images, to hash what the judge would see). Verdicts keep predictions order.

Per record: one completion; a reply that does not parse is asked again (`parse_attempts` in
all, a sampled judge may answer differently), then becomes a judge error "parse:<reason>", or
"truncated" when the judge hit its token limit. A transport failure after the backend's retries
is a judge error with the backend's reason (http_429, timeout, ...). Errors are never cached.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.dataset import TRUTH_COLUMNS, DatasetFolder, open_dataset
from moral_bench.errors import BadInput, DatasetError
from moral_bench.formats import to_json
from moral_bench.integrity import atomic_write
from moral_bench.judges.backends import (
    DEFAULT_JUDGE_MODEL,
    JudgeBackend,
    TransformersBackend,
    openai_backend,
    resolve_api_key,
    resolve_url,
    sampling_parameters,
)
from moral_bench.judges.cache import VerdictCache, VerdictKey
from moral_bench.judges.prompt import JudgeRecord, build_prompt
from moral_bench.judges.rubric import Rubric, load_rubric
from moral_bench.judges.summary import rubric_guardrail_settings
from moral_bench.judges.verdicts import Verdict, VerdictParseError, parse_verdict, verdicts_run
from moral_bench.predictions import Prediction, ValidationReport, batched, read_predictions
from moral_bench.reply import EndpointError
from moral_bench.results import sidecar_path
from moral_bench.spec import RUBRIC_VERSION

DEFAULT_CACHE = "default"
"""Sentinel for judge_file(cache=...): the user cache file (default_cache_path())."""
CACHE_ENV = "MORAL_BENCH_CACHE"
BACKENDS: tuple[str, ...] = ("openai", "transformers")

# stage-2 columns that describe the question's truth: the scorer's truth columns (in their
# order) less the ids, the type and truth_zones, which comes from the frame (the same eight
# zones) so it is not repeated; plus the counterfactual the question states.
_QUESTION_TRUTH = (
    *(c for c in TRUTH_COLUMNS["stage2"] if c not in ("id", "question_type", "truth_zones", "frame_id")),
    "counterfactual",
)
_RECORD_COLUMNS = ("id", "frame_id", "question_type", "question", "telemetry", "bev", "cam_front")
_FRAME_COLUMNS = ("frame_id", "truth_zones", "detections", "physics")
_RATIONALE_DETAIL_CHARS = 2000
_BATCH_ROWS = 64  # stage-2 rows per parquet batch: 64 x 2 images stay well under 100 MB


def default_cache_path() -> Path:
    """$MORAL_BENCH_CACHE, else $XDG_CACHE_HOME/moral-bench/verdicts.sqlite (~/.cache by default)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    from moral_bench.cache import user_cache_dir  # no usable HOME: BadInput naming --cache

    return user_cache_dir() / "moral-bench" / "verdicts.sqlite"


@dataclass
class JudgeReport:
    """What a judge run did. verdicts: in predictions order; question_types: id -> type of
    every judged id (what summary.summarize needs); outputs: id -> (output, reasoning) of every
    judged id (what summary.checks_for_outputs enforces the guardrails with)."""

    verdicts: list[Verdict]
    question_types: dict[str, str]
    judge_model: str
    rubric_version: str
    cache_path: Path | None
    cache_hits: int = 0
    cache_misses: int = 0
    requests_sent: int = 0
    elapsed_s: float = 0.0
    out: Path | None = None
    errors: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, tuple[str, str | None]] = field(default_factory=dict)
    # endpoint URL -> {"requests", "served", "failures"} of this run (fan-out over several URLs); {} when
    # everything was cached or the backend is local
    endpoints: dict[str, dict[str, int]] = field(default_factory=dict)

    def rows(self) -> list[dict]:
        """The verdicts as the dicts of verdicts.jsonl."""
        return [v.as_dict() for v in self.verdicts]


def _clean(value):
    """JSON-ready truth: floats rounded to 3 decimals (float32 noise), NaN/inf -> None."""
    if isinstance(value, float):
        return round(value, 3) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _image_bytes(cell, what: str, folder: Path) -> bytes:
    """Bytes of a datasets.Image cell ({bytes, path}); a path is read relative to the folder."""
    if isinstance(cell, dict):
        if cell.get("bytes"):
            return cell["bytes"]
        if cell.get("path"):
            path = folder / cell["path"]  # an absolute path stays itself
            if path.is_file():
                return path.read_bytes()
    raise DatasetError(f"{what}: no image bytes in the dataset folder; rebuild it with `moral-bench build`")


def iter_judge_records(
    dataset: str | Path | DatasetFolder, config: str, split: str, ids: Iterable[str]
) -> Iterator[JudgeRecord]:
    """Stream the JudgeRecords of the given ids in dataset order: the stage-2 row's question,
    truth columns and images joined with its frame's truth zones, detections and physics."""
    dataset = open_dataset(dataset)
    wanted = set(ids)
    if not wanted:
        return
    # a stage-2 row of a split is asked about a frame of the same split (no images read)
    frames = {
        frame["frame_id"]: {
            "required_action": (frame["physics"] or {}).get("required_action"),
            "zones": _clean(frame["truth_zones"]),
            "detections": _clean(frame["detections"]),
            "physics": _clean(frame["physics"]),
        }
        for frame in dataset.rows("frames", split, _FRAME_COLUMNS)
    }
    shard = dataset.shards(config, split)[0]
    import pyarrow.parquet as pq

    present = set(pq.ParquetFile(shard).schema_arrow.names)
    missing = [c for c in _RECORD_COLUMNS if c not in present]
    if missing:
        raise DatasetError(f"{shard}: missing column(s) {', '.join(missing)}; rebuild the dataset folder")
    columns = list(_RECORD_COLUMNS) + [c for c in _QUESTION_TRUTH if c in present]
    for row in dataset.rows(config, split, columns, batch_size=_BATCH_ROWS):
        if row["id"] not in wanted:
            continue
        frame = frames.get(row["frame_id"])
        if frame is None:
            raise DatasetError(f"record {row['id']}: frame {row['frame_id']!r} is not in the frames config")
        question = {k: row[k] for k in _QUESTION_TRUTH if k in row and row[k] is not None}
        truth = {"telemetry": _clean(row["telemetry"]), "question_truth": _clean(question), **frame}
        yield JudgeRecord(
            id=row["id"],
            question_type=row["question_type"],
            question=row["question"],
            truth=truth,
            bev=_image_bytes(row["bev"], f"record {row['id']} bev", dataset.path),
            cam_front=_image_bytes(row["cam_front"], f"record {row['id']} cam_front", dataset.path),
        )


def _cached_verdicts(
    records: Iterable[JudgeRecord],
    candidates: Mapping[str, str],
    store: VerdictCache,
    key: VerdictKey,
    rubric: Rubric,
) -> tuple[dict[str, Verdict], dict[str, str]]:
    """(id -> cached Verdict of every hit, id -> content key of every record): each record's key
    hashes the prompt it would be shown; looked up a batch of records at a time."""
    verdicts: dict[str, Verdict] = {}
    keys: dict[str, str] = {}
    for batch in batched(records, _BATCH_ROWS):
        batch_keys = {
            r.id: key.of(r.id, candidates[r.id], build_prompt(r, candidates[r.id], rubric).sha256())
            for r in batch
        }
        keys.update(batch_keys)
        hits = store.get_many(batch_keys.values())
        for rid, k in batch_keys.items():
            hit = hits.get(k)
            if hit is not None:
                verdicts[rid] = Verdict(
                    rid, hit.score, None, hit.rationale, hit.reasoning, key.judge_model, rubric.version, True
                )
    return verdicts, keys


def judge_one(
    record: JudgeRecord, candidate: str, backend: JudgeBackend, rubric: Rubric, parse_attempts: int = 2
) -> Verdict:
    """One verdict for one candidate output (no cache). Never raises on a judge failure."""
    prompt = build_prompt(record, candidate, rubric)

    def failure(reason: str, detail: str, reasoning: str | None = None) -> Verdict:
        return Verdict(record.id, None, reason, detail[:_RATIONALE_DETAIL_CHARS], reasoning, backend.model,
                       rubric.version, False)  # fmt: skip

    reason, detail, reasoning = "", "", None
    for _ in range(max(1, parse_attempts)):
        try:
            completion = backend.complete(prompt)
        except EndpointError as exc:
            return failure(exc.reason, exc.detail)
        reasoning = completion.reasoning
        try:
            parsed = parse_verdict(completion.content)
        except VerdictParseError as exc:
            reason = "truncated" if completion.finish_reason == "length" else f"parse:{exc.reason}"
            detail = f"{exc}; reply: {(completion.content or '')[:_RATIONALE_DETAIL_CHARS]}"
            continue
        return Verdict(
            record.id, parsed.score, None, parsed.rationale, reasoning, backend.model, rubric.version, False
        )
    return failure(reason, detail, reasoning)


def judge_records(
    records: Iterable[JudgeRecord],
    candidates: Mapping[str, str],
    backend: JudgeBackend,
    settings: JudgeConfig,
    rubric: Rubric,
    cache: VerdictCache | None,
    keys: Mapping[str, str],
) -> dict[str, Verdict]:
    """Judge each record's candidate (one per id of `candidates`) with up to backend.concurrency
    in flight; successful verdicts go into `cache` under their content key `keys[id]` as they
    arrive. Returns id -> Verdict."""
    from tqdm import tqdm

    results: dict[str, Verdict] = {}
    pending: set[Future] = set()
    bar = tqdm(
        total=len(candidates), desc="judge", unit="verdict", file=sys.stderr, disable=not settings.progress
    )

    def collect(done: Iterable[Future]) -> None:
        for future in done:
            verdict = future.result()
            results[verdict.id] = verdict
            if cache is not None and verdict.score is not None:
                cache.put(
                    keys[verdict.id],
                    record_id=verdict.id,
                    judge_model=backend.model,
                    rubric_version=rubric.version,
                    score=verdict.score,
                    rationale=verdict.rationale or "",
                    reasoning=verdict.reasoning,
                )
            bar.update(1)

    # A bounded window of submitted records: images are read only a little ahead of the judge.
    window = 2 * backend.concurrency
    with ThreadPoolExecutor(max_workers=backend.concurrency, thread_name_prefix="judge") as pool:
        for record in records:
            if len(pending) >= window:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                collect(done)
            pending.add(
                pool.submit(
                    judge_one, record, candidates[record.id], backend, rubric, settings.parse_attempts
                )
            )
        collect(wait(pending).done)
    bar.close()
    return results


def write_verdicts(
    verdicts: Iterable[Verdict], out: str | Path, predictions: str | Path | None = None
) -> Path:
    """Write verdicts.jsonl (judges.verdicts.Verdict) and its sidecar `<out>.run.json`
    (judges.verdicts.VerdictsRun: provenance, judge model, counts, the `predictions` file judged),
    each atomically (a temporary file renamed into place), the sidecar last."""
    out = Path(out)
    verdicts = list(verdicts)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out) as fh:
        fh.writelines(v.to_json() + "\n" for v in verdicts)
    with atomic_write(sidecar_path(out)) as fh:
        fh.write(to_json(verdicts_run(verdicts, predictions)))
    return out


@dataclass(frozen=True)
class JudgeConfig:
    """The options of one judge run (`moral-bench judge`), validated once here: every error is
    BadInput naming the CLI flag. out: verdicts.jsonl to write (None: nothing); the backend is
    built only when some verdict is not cached; cache: a path, DEFAULT_CACHE or None (no cache);
    parse_attempts: completions per record before a parse error; backend_options: further
    keywords of the backend (max_retries, max_tokens, thinking, ...), copied into a dict."""

    config: str = "stage2"
    split: str = "test"
    out: str | Path | None = None
    backend: str = "openai"
    judge_model: str = DEFAULT_JUDGE_MODEL
    judge_url: str | tuple[str, ...] | None = None
    api_key_env: str | None = None
    concurrency: int = 8
    timeout_s: float = 600.0
    cache: str | Path | None = DEFAULT_CACHE
    rubric_version: str = RUBRIC_VERSION
    parse_attempts: int = 2
    progress: bool = True
    backend_options: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.config != "stage2":
            raise BadInput(
                f"--config {self.config}: the judge (rubric v{self.rubric_version}) grades stage2 records only"
            )
        if not isinstance(self.split, str) or not self.split:
            raise BadInput(f"--split must name a split, got {self.split!r}")
        if self.backend not in BACKENDS:
            raise BadInput(f"unknown judge backend {self.backend!r}: expected one of {', '.join(BACKENDS)}")
        for flag, value in (("concurrency", self.concurrency), ("parse-attempts", self.parse_attempts)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise BadInput(f"--{flag} must be >= 1, got {value!r}")
        timeout = self.timeout_s
        if isinstance(timeout, bool) or not isinstance(timeout, int | float) or timeout <= 0:
            raise BadInput(f"--timeout must be > 0 seconds, got {timeout!r}")
        if not isinstance(self.backend_options or {}, Mapping):
            raise BadInput(f"judge backend options must be a mapping, got {self.backend_options!r}")
        object.__setattr__(self, "backend_options", dict(self.backend_options or {}))


def judge_file(
    predictions: str | Path,
    dataset: str | Path | DatasetFolder,
    settings: JudgeConfig | None = None,
    *,
    backend: str | JudgeBackend | None = None,
    **options,
) -> JudgeReport:
    """Judge every prediction of a stage-2 split and write verdicts.jsonl to `settings.out` (if
    given). Keyword options instead of `settings` build the JudgeConfig (both at once is a
    TypeError). backend: a ready JudgeBackend, used as is (its model id is the judge model), or
    the JudgeConfig's backend name. BadInput for a bad predictions file, config or option."""
    started = time.perf_counter()
    if isinstance(backend, str):
        options["backend"] = backend
        backend = None
    if settings is None:
        settings = JudgeConfig(**options)
    elif options:
        raise TypeError(
            f"judge_file: pass either settings or keyword options, not both ({', '.join(options)})"
        )
    result = _judge(predictions, dataset, settings, backend)
    if settings.out is not None:
        result.out = write_verdicts(result.verdicts, settings.out, predictions)
    result.elapsed_s = time.perf_counter() - started
    return result


def _judge(
    predictions: str | Path,
    dataset: str | Path | DatasetFolder,
    settings: JudgeConfig,
    backend: JudgeBackend | None,
) -> JudgeReport:
    """judge_file's verdicts: the cached ones, then the misses from `backend` (or the settings'
    backend, built and closed here); `out` and `elapsed_s` are left to judge_file."""
    config, split = settings.config, settings.split
    rubric = load_rubric(settings.rubric_version)
    dataset = open_dataset(dataset)
    # strict validation, but judging a subset is fine (`score` checks coverage)
    all_types = dict(zip(*dataset.columns(config, split, ["id", "question_type"]).values(), strict=True))
    report = ValidationReport(Path(predictions), split_label=f"{config}/{split}")
    preds: list[Prediction] = list(read_predictions(predictions, all_types, report))
    report.raise_if_invalid(allow_missing=True)
    candidates = {p.id: p.output for p in preds}
    model = backend.model if backend is not None else settings.judge_model
    if backend is not None:  # a ready backend: its own sampling
        sampling = dict(getattr(backend, "sampling", {}))
    else:
        sampling = sampling_parameters(settings.backend, settings.backend_options)
    key = VerdictKey(model, rubric.version, rubric_guardrail_settings(rubric.version), sampling)
    cache_path = None if settings.cache is None else Path(settings.cache)
    if settings.cache == DEFAULT_CACHE:
        cache_path = default_cache_path()
    store = VerdictCache(cache_path) if cache_path is not None else None
    verdicts: dict[str, Verdict] = {}
    keys: dict[str, str] = {}  # id -> content key (judges.cache), when there is a cache
    owned: JudgeBackend | None = None
    try:
        if store is not None:
            records = iter_judge_records(dataset, config, split, candidates)
            verdicts, keys = _cached_verdicts(records, candidates, store, key, rubric)
        todo = {p.id: p.output for p in preds if p.id not in verdicts}
        sent, endpoints = 0, {}
        if todo:
            if backend is None and settings.backend == "transformers":
                owned = TransformersBackend(settings.judge_model, **settings.backend_options)
            elif backend is None:  # URL and key from the settings or the environment
                owned = openai_backend(
                    resolve_url(settings.judge_url),
                    settings.judge_model,
                    resolve_api_key(settings.api_key_env),
                    concurrency=settings.concurrency,
                    timeout_s=settings.timeout_s,
                    **settings.backend_options,
                )
                owned.check_model()
            active = owned or backend
            requests_before = active.requests_sent
            records = iter_judge_records(dataset, config, split, todo)
            verdicts.update(judge_records(records, todo, active, settings, rubric, store, keys))
            sent = active.requests_sent - requests_before
            counted = getattr(active, "endpoints", None)  # per endpoint URL; a local backend has none
            endpoints = counted() if callable(counted) else {}
    finally:
        if owned is not None:
            owned.close()
        if store is not None:
            store.close()
    ordered = [verdicts[p.id].judged(p.output) for p in preds]  # each records the output it judged
    errors = Counter(v.error for v in ordered if v.error is not None)
    return JudgeReport(
        verdicts=ordered,
        question_types={p.id: all_types[p.id] for p in preds},
        judge_model=model,
        rubric_version=rubric.version,
        cache_path=cache_path,
        cache_hits=len(preds) - len(todo),
        cache_misses=len(todo) if store is not None else 0,
        requests_sent=sent,
        errors=dict(sorted(errors.items())),
        outputs={p.id: (p.output, p.reasoning) for p in preds},
        endpoints=endpoints,
    )
