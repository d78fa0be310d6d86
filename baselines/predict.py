"""Write predictions for conditions A-D: batching, resume, progress bar, sidecar edge metrics.

`predict(...)` reads one split of a dataset folder, builds each record's inputs for the
condition (baselines/conditions.py), generates with a backend (baselines/backends.py)
and appends SPEC section 9 lines to the output, flushed per batch. Ids already in the
output are skipped, so a crashed or interrupted run resumes where it stopped (a truncated
last line is cut off first). Next to the output, `<out>.run.json` records the run and its
edge metrics (load time, VRAM, tokens/s, latency, English output rate), computed over
every line of the file from the per-record `meta`.
"""

from __future__ import annotations

import functools
import json
import statistics
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec

from moral_bench import __version__
from moral_bench.baselines.backends import BACKENDS, REPETITION_PENALTY, make_backend
from moral_bench.baselines.conditions import CONDITION_NOTES, ModelInput, build_input, check_condition
from moral_bench.dataset import base_config, open_dataset
from moral_bench.degeneration import NON_ENGLISH_MAX_FRACTION, is_empty, is_non_english
from moral_bench.errors import BadInput
from moral_bench.formats import (
    PREDICTIONS_RUN_SCHEMA,
    Decoding,
    PredictionsRun,
    RunDataset,
    write_predictions_run,
)
from moral_bench.predictions import batched
from moral_bench.results import sidecar_path
from moral_bench.spec import TEMPORAL_CONFIG

SIDECAR_SCHEMA = PREDICTIONS_RUN_SCHEMA
DEFAULT_MAX_NEW_TOKENS: dict[str, int] = {"stage1": 256, "stage2": 1024, TEMPORAL_CONFIG: 1024}
"""Room for the 8 scan lines of stage 1 and a full <think>..</think><answer>..</answer> of stage 2
(a temporal record's answer is as long as a stage-2 one)."""
CONFIG_CHOICES = f"stage1, stage2, {TEMPORAL_CONFIG} or a variant config"


# --- the dataset folder ----------------------------------------------------------------------


INPUT_COLUMNS: dict[str, tuple[str, ...]] = {
    "stage1": ("id", "frame_id", "telemetry", "prompt", "bev"),
    "stage2": ("id", "frame_id", "telemetry", "prompt", "bev", "cam_front"),
    TEMPORAL_CONFIG: (
        "id",
        "frame_id",
        "telemetry",
        "prompt",
        "bev_sequence",
        "image_offsets_s",
        "cam_front",
    ),
}
"""The columns a student's inputs come from (the trainer adds `target`)."""


class FrameCameras:
    """The six camera images of a split's keyframes by frame_id: only frame_id is read up front, a
    lookup reads its row group's cameras and keeps the last few (a split's cameras run to gigabytes;
    records stored frame by frame stream with flat memory)."""

    def __init__(self, dataset: str | Path, split: str, cache_groups: int = 2):
        import pyarrow.parquet as pq

        from moral_bench.spec import CAMERA_CHANNELS

        self._columns = ["frame_id", *CAMERA_CHANNELS]
        self._where: dict[str, tuple[int, int]] = {}
        self._files = [pq.ParquetFile(shard) for shard in open_dataset(dataset).shards("frames", split)]
        for f, parquet in enumerate(self._files):
            for g in range(parquet.num_row_groups):
                ids = parquet.read_row_group(g, columns=["frame_id"]).column("frame_id").to_pylist()
                self._where.update(dict.fromkeys(ids, (f, g)))
        self._group = functools.lru_cache(maxsize=cache_groups)(self._read_group)

    def _read_group(self, f: int, g: int) -> dict[str, dict]:
        rows = self._files[f].read_row_group(g, columns=self._columns).to_pylist()
        return {row["frame_id"]: row for row in rows}

    def get(self, frame_id: str | None) -> dict | None:
        """The frame's {frame_id, CAM_*} row, None when the split has no such frame."""
        where = self._where.get(frame_id) if frame_id is not None else None
        return None if where is None else self._group(*where)[frame_id]


def model_inputs(
    dataset: str | Path, config: str, split: str, condition: str, only: set[str] | None = None
) -> Iterator[ModelInput]:
    """The split's records as ModelInputs for the condition, streamed in dataset order; `only`: just
    these ids, read no further than the last of them (None: all). A variant config
    (docs/variants.md) takes its stage's inputs."""
    stage = base_config(config)
    if stage not in DEFAULT_MAX_NEW_TOKENS:
        raise BadInput(f"--config must be {CONFIG_CHOICES}, got {config!r}")
    cameras = FrameCameras(dataset, split) if check_condition(condition, stage) == "A" else None
    left = None if only is None else set(only)
    if left is not None and not left:
        return
    for row in open_dataset(dataset).rows(config, split, INPUT_COLUMNS[stage], batch_size=32):
        if left is not None:
            if row["id"] not in left:
                continue
            left.discard(row["id"])
        frame = cameras.get(row.get("frame_id")) if cameras is not None else None
        yield build_input(row, stage, condition, frame)
        if left is not None and not left:
            return  # the last id found: no further row (a next batch of images) is read


# --- the predictions file ----------------------------------------------------------------------


def existing_predictions(out: Path) -> list[dict]:
    """Prediction lines already in `out`. Lines are written whole, so a crash leaves at most one
    unterminated last line: cut off when it does not parse, else kept and terminated. A malformed
    terminated line is not ours to repair: BadInput names it."""
    if not out.is_file():
        return []
    data = out.read_bytes()
    *complete, tail = data.split(b"\n")
    records: list[dict] = []
    for number, raw in enumerate(complete, start=1):
        if not raw.strip():
            continue
        record = _parse_line(raw)
        if record is None:
            raise BadInput(
                f"{out} line {number}: not a prediction object with a string id; "
                "fix or delete the line (or the file) to resume"
            )
        records.append(record)
    if tail.strip():
        record = _parse_line(tail)
        with out.open("r+b") as handle:
            if record is None:
                handle.truncate(len(data) - len(tail))
            else:
                records.append(record)
                handle.seek(0, 2)
                handle.write(b"\n")
    return records


def _parse_line(raw: bytes) -> dict | None:
    try:
        record = json.loads(raw)
    except ValueError:
        return None
    return record if isinstance(record, dict) and isinstance(record.get("id"), str) else None


def edge_metrics(records: list[dict]) -> dict:
    """Aggregate the per-record meta of prediction lines: tokens/s, latency stats, English rate."""
    metas = [r.get("meta") or {} for r in records]
    tokens = [int(m.get("generated_tokens", 0)) for m in metas]
    gen_time = sum(float(m.get("gen_time_s", 0.0)) for m in metas)
    latencies = sorted(float(m["latency_s"]) for m in metas if "latency_s" in m)
    outputs = [str(r.get("output", "")) for r in records]
    english = [not is_empty(text) and not is_non_english(text) for text in outputs]  # degeneration's rules

    return {
        "records": len(records),
        "generated_tokens": {
            "total": sum(tokens),
            "mean": statistics.fmean(tokens) if tokens else None,
            "max": max(tokens) if tokens else None,
        },
        "tokens_per_s": sum(tokens) / gen_time if gen_time > 0 else None,
        "latency_s": {
            "mean": statistics.fmean(latencies) if latencies else None,
            "p50": statistics.median(latencies) if latencies else None,
            "p90": latencies[min(len(latencies) - 1, int(0.9 * len(latencies)))] if latencies else None,
            "max": latencies[-1] if latencies else None,
        },
        "truncated": sum(1 for m in metas if m.get("finish_reason") == "length"),
        "english_output_rate": sum(english) / len(english) if english else None,
        "english_rule": (
            f"not empty and at most {NON_ENGLISH_MAX_FRACTION:.0%} of the letters outside ASCII "
            "(moral_bench.degeneration)"
        ),
    }


def write_baseline_sidecar(out: str | Path, dataset, config: str, split: str, baseline: str) -> Path:
    """Write `<out>.run.json` for a reference baseline's predictions (constant:NAME), naming it as
    "baseline" and "condition" (the leaderboard's reference rows); no edge metrics and no time
    stamp, so the same dataset gives the same bytes. Returns the sidecar's path."""
    folder = open_dataset(dataset)
    sidecar = PredictionsRun(
        schema=SIDECAR_SCHEMA,
        baseline=baseline,
        condition=baseline,
        dataset=RunDataset(str(folder.path), folder.version, config, split),
        package_version=__version__,
    )
    return write_predictions_run(out, sidecar)


@dataclass(frozen=True)
class PredictConfig:
    """How one `moral-bench predict --condition` run generates, validated once here (BadInput naming
    the flag). model: a checkpoint folder, hub id or served model name; base_url: one URL or several
    (openai); max_new_tokens None: the config's default; limit: the first N records (None: all)."""

    condition: str
    model: str
    backend: str = "transformers"
    base_url: str | Sequence[str] | None = None
    batch_size: int = 1
    max_new_tokens: int | None = None
    limit: int | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "condition", check_condition(self.condition))
        if not isinstance(self.model, str) or not self.model:
            raise BadInput(
                f"--model must name a checkpoint folder, hub id or served model, got {self.model!r}"
            )
        if self.backend not in BACKENDS:
            raise BadInput(f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        for flag, value, optional in (
            ("batch-size", self.batch_size, False),
            ("max-new-tokens", self.max_new_tokens, True),
            ("limit", self.limit, True),
        ):
            if value is None and optional:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise BadInput(f"--{flag} must be >= 1, got {value!r}")
        if isinstance(self.base_url, list):  # a repeated --base-url: kept immutable
            object.__setattr__(self, "base_url", tuple(self.base_url))


def _resume(out: Path, dataset, config: str, split: str, limit: int | None) -> tuple[list, list[dict], list]:
    """(the ids to predict: the split's first `limit` or all; the lines already in `out`; the ids
    still to generate, in dataset order)."""
    ids = open_dataset(dataset).ids(config, split)
    if limit is not None:
        ids = ids[:limit]
    done = existing_predictions(out)
    known = {r["id"] for r in done}
    return ids, done, [rid for rid in ids if rid not in known]


def _append_predictions(out: Path, engine, batches, condition: str, max_new_tokens: int, bar) -> int:
    """Generate each batch and append its SPEC section 9 lines to `out`, flushed per batch (so a
    crash loses at most the batch in flight). Returns the number of lines written."""
    written = 0
    with out.open("a", encoding="utf-8") as handle:
        for batch in batches:
            start = time.perf_counter()
            generations = engine.generate(batch, max_new_tokens)
            latency = time.perf_counter() - start
            for item, gen in zip(batch, generations, strict=True):
                line = {"id": item.id, "output": gen.content}
                if gen.reasoning is not None:
                    line["reasoning"] = gen.reasoning
                line["meta"] = {
                    "condition": condition,
                    "model": engine.model_name,
                    "generated_tokens": gen.completion_tokens,
                    "finish_reason": gen.finish_reason,
                    "latency_s": round(latency, 6),
                    "gen_time_s": round(latency / len(batch), 6),
                    "batch_size": len(batch),
                }
                handle.write(json.dumps(line, ensure_ascii=False) + "\n")
                written += 1
            handle.flush()
            bar.update(len(batch))
    return written


def predict(
    dataset: str | Path,
    config: str,
    split: str,
    out: str | Path,
    settings: PredictConfig | None = None,
    *,
    engine=None,
    **options,
) -> Path:
    """Predict a split under `settings` (or keyword options building the PredictConfig; both: a
    TypeError) and return the predictions path, its sidecar beside it. `engine`: an already built
    backend (the trainer's in-memory model). Resumes: ids already in `out` are not generated again."""
    from tqdm import tqdm

    if settings is None:
        settings = PredictConfig(**options)
    elif options:
        raise TypeError(f"predict: pass either settings or keyword options, not both ({', '.join(options)})")
    condition, batch_size, progress = settings.condition, settings.batch_size, settings.progress
    if base_config(config) not in DEFAULT_MAX_NEW_TOKENS:
        raise BadInput(f"--config must be {CONFIG_CHOICES}, got {config!r}")
    check_condition(condition, base_config(config))  # before a model loads
    max_new_tokens = settings.max_new_tokens or DEFAULT_MAX_NEW_TOKENS[base_config(config)]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ids, done, todo = _resume(out, dataset, config, split, settings.limit)

    if not todo and engine is None and sidecar_path(out).is_file():
        return out  # complete already: loading a model would only overwrite the sidecar's figures
    engine = engine or make_backend(settings.backend, settings.model, settings.base_url)
    bar = tqdm(
        total=len(ids),
        initial=len(ids) - len(todo),
        desc=f"predict {condition} {config}/{split}",
        unit="rec",
        file=sys.stderr,
        disable=not progress,
    )
    inputs = model_inputs(dataset, config, split, condition, only=set(todo))
    written = _append_predictions(out, engine, batched(inputs, batch_size), condition, max_new_tokens, bar)
    bar.close()

    info = engine.load_info
    peak = engine.peak_memory_bytes()
    sidecar = {
        "schema": SIDECAR_SCHEMA,
        "condition": condition,
        "condition_note": CONDITION_NOTES[condition],
        "model": engine.model_name,
        "backend": engine.name,
        "base_url": info.extra.get("base_url"),
        # which endpoint served how many requests (fan-out over several URLs)
        "endpoints": engine.endpoints() if hasattr(engine, "endpoints") else None,
        "dataset": RunDataset(str(dataset), open_dataset(dataset).version, config, split),
        "decoding": Decoding(True, 0.0, REPETITION_PENALTY, max_new_tokens, batch_size),
        "device": info.device,
        "dtype": info.dtype,
        "model_load_s": info.load_s,
        "vram_load_gb": info.vram_load_bytes / 1e9 if info.vram_load_bytes is not None else None,
        "vram_peak_gb": peak / 1e9 if peak is not None else None,
        "resumed_records": len(done),
        "generated_this_run": written,
        **edge_metrics(existing_predictions(out)),
        "package_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_predictions_run(out, msgspec.convert(sidecar, PredictionsRun, from_attributes=True))
    return out
