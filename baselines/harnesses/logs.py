"""A harness run back into a predictions file and its sidecar (`moral-bench import-log`).

An inspect_ai log (`.eval` or `.json`) of a moral-bench task, or an lmms-eval samples file
(`<date>_samples_<task>.jsonl`, `--log_samples`) of a `moral-bench lmms-task` folder, becomes SPEC
section 9 lines in dataset order with the meta `predict` writes; the sidecar
(moral_bench.formats.PredictionsRun) names the condition, model, dataset, decoding and the harness
(name, version, the log and its SHA-256, task, run, generation settings), so every command and the
leaderboard take a harness run like any other.

Refused with BadInput (exit 2), every problem named: a log of another task, a sample id given
twice, an id the split does not hold, a sample that errored, and the split's records the log lacks
(unless allow_missing: a `--limit` run).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from moral_bench import __version__
from moral_bench.baselines.conditions import CONDITION_NOTES, check_condition
from moral_bench.baselines.harnesses.facts import INSPECT_TASKS as TASK_NAMES
from moral_bench.baselines.harnesses.facts import check_config
from moral_bench.baselines.predict import SIDECAR_SCHEMA, edge_metrics
from moral_bench.baselines.reference import write_lines
from moral_bench.dataset import open_dataset
from moral_bench.errors import BadInput, DatasetError
from moral_bench.formats import Decoding, Harness, PredictionsRun, RunDataset, write_predictions_run
from moral_bench.results import file_sha256

FORMATS: tuple[str, ...] = ("inspect", "lmms-eval")
INSPECT_TASKS: dict[str, str] = {f"moral_bench/{name}": stage for stage, name in TASK_NAMES.items()}
"""The moral-bench inspect tasks and the stage (the default config) of each."""
SHOWN = 5
LMMS_NO_PENALTY = frozenset({"openai"})
"""lmms-eval models that drop `repetition_penalty` (0.7.3's openai model sends only top_p, seed and the
presence and frequency penalties of a task's generation_kwargs); its vllm model passes it on."""


@dataclass
class HarnessRun:
    """A harness log as read: what it ran (dataset, config, split, condition), its samples in the
    log's order (id, output, reasoning, meta) and what the sidecar says about it."""

    path: Path
    dataset: str
    config: str
    split: str
    condition: str
    model: str | None
    decoding: Decoding
    harness: Harness
    lines: list[dict] = field(default_factory=list)
    errored: dict[str, str] = field(default_factory=dict)  # sample id -> the run's error
    base_url: str | None = None
    created: str | None = None


def guess_format(path: Path) -> str:
    """inspect for `.eval` and `.json`, lmms-eval for `.jsonl`; BadInput otherwise."""
    if path.suffix in (".eval", ".json"):
        return "inspect"
    if path.suffix == ".jsonl":
        return "lmms-eval"
    raise BadInput(
        f"{path}: cannot tell the harness from the name (.eval/.json: inspect, .jsonl: lmms-eval "
        "samples); pass --format inspect|lmms-eval"
    )


def _shown(ids: list[str]) -> str:
    more = f" and {len(ids) - SHOWN} more" if len(ids) > SHOWN else ""
    return ", ".join(ids[:SHOWN]) + more


# --- inspect_ai --------------------------------------------------------------------------------


def _inspect_log(path: Path):
    try:
        from inspect_ai.log import read_eval_log
    except ImportError:
        raise BadInput(
            "reading an inspect log needs inspect_ai: pip install 'moral-bench[inspect]'"
        ) from None
    try:
        return read_eval_log(str(path))
    except Exception as exc:  # inspect's reader raises what its zip or JSON parser raised
        raise BadInput(f"{path}: not a readable inspect log ({type(exc).__name__}: {exc})") from None


def _inspect_line(sample, condition: str, model: str) -> dict:
    from moral_bench.baselines.harnesses.inspect_tasks import output_text

    text, reasoning = output_text(sample.output)
    usage = sample.output.usage
    line = {"id": str(sample.id), "output": text}
    if reasoning is not None:
        line["reasoning"] = reasoning
    line["meta"] = {
        "condition": condition,
        "model": model,
        "generated_tokens": usage.output_tokens if usage is not None else 0,
        "finish_reason": "length" if sample.output.stop_reason == "max_tokens" else "stop",
        "latency_s": round(sample.total_time or 0.0, 6),
        "gen_time_s": round(sample.working_time or 0.0, 6),
        "batch_size": 1,
    }
    return line


def read_inspect(path: Path) -> HarnessRun:
    """An inspect log of a moral-bench task (INSPECT_TASKS) as a HarnessRun; BadInput for a log of
    another task."""
    log = _inspect_log(path)
    spec = log.eval
    if spec.task not in INSPECT_TASKS:
        *tasks, last = INSPECT_TASKS
        raise BadInput(
            f"{path}: a log of the task {spec.task!r}, not of {', '.join(tasks)} or {last}; "
            "import the log of a moral-bench task"
        )
    args = spec.task_args
    stage = INSPECT_TASKS[spec.task]
    samples = log.samples or []
    decoding_used = next((s.store.get("moral_bench:decoding") for s in samples if s.store), None) or {}
    generate = {k: v for k, v in log.plan.config.model_dump().items() if v is not None}
    penalty = decoding_used.get("repetition_penalty")
    temperature = float(generate.get("temperature", 1.0))
    condition = check_condition(args.get("condition") or "B")
    run = HarnessRun(
        path=path,
        dataset=str(args.get("dataset") or ""),
        config=str(args.get("config") or stage),
        split=str(args.get("split") or "test"),
        condition=condition,
        model=spec.model,
        base_url=spec.model_base_url,
        created=spec.created,
        decoding=Decoding(
            temperature == 0.0, temperature, float(penalty or 1.0), int(generate.get("max_tokens", 0)), 1
        ),
        harness=Harness(
            name="inspect_ai",
            version=spec.packages.get("inspect_ai"),
            log=str(path),
            log_sha256=file_sha256(path),
            task=spec.task,
            run_id=spec.run_id or None,
            provider=decoding_used.get("provider") or spec.model.split("/", 1)[0],
            generate_config={**generate, "repetition_penalty": penalty},
        ),
    )
    for sample in samples:
        if sample.error is None:
            run.lines.append(_inspect_line(sample, condition, spec.model))
        else:
            run.errored[str(sample.id)] = (
                sample.error.message.splitlines()[0] if sample.error.message else "error"
            )
    return run


# --- lmms-eval -----------------------------------------------------------------------------------


def _lmms_results(path: Path) -> dict:
    """The aggregated results file lmms-eval wrote beside a samples file (`<date>_results.json`),
    {} when there is none."""
    date = path.name.split("_samples_", 1)[0]
    results = path.with_name(f"{date}_results.json")
    try:
        return json.loads(results.read_text("utf-8")) if results.is_file() else {}
    except (OSError, ValueError):
        return {}


def _lmms_record(sample) -> dict | None:
    """The moral-bench record of a samples line: the value process_results gave each metric."""
    values = sample.values() if isinstance(sample, dict) else ()
    return next(
        (v for v in values if isinstance(v, dict) and v.get("harness") == "lmms-eval" and "id" in v), None
    )


def read_lmms(path: Path) -> HarnessRun:
    """An lmms-eval samples file of a moral-bench task as a HarnessRun; BadInput for a line that
    is not JSON or carries no moral-bench record (a foreign task's samples)."""
    records = []
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: not a readable lmms-eval samples file ({exc})") from None
    for number, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            sample = json.loads(raw)
        except ValueError as exc:
            raise BadInput(f"{path} line {number}: not JSON ({exc})") from None
        record = _lmms_record(sample)
        if record is None:
            raise BadInput(
                f"{path} line {number}: no moral-bench record: the samples of another task, not "
                "of a task folder written by `moral-bench lmms-task`"
            )
        records.append(record)
    if not records:
        raise BadInput(f"{path}: no samples")
    first = records[0]
    results = _lmms_results(path)
    config = results.get("config") or {}
    task_config = (results.get("configs") or {}).get(first.get("task"), {})
    generation = task_config.get("generation_kwargs") or first.get("generation_kwargs") or {}
    model = results.get("model_name") or config.get("model_args") or config.get("model")
    model = model if isinstance(model, str) or model is None else json.dumps(model, sort_keys=True)
    temperature = float(generation.get("temperature", 0.0))
    penalty = float(generation.get("repetition_penalty", 1.0))
    if config.get("model") in LMMS_NO_PENALTY:
        penalty = 1.0  # asked for in the task's generation_kwargs, never sent
    condition = check_condition(first.get("condition") or "B")
    meta = {"condition": condition, "model": model}
    lines = [{"id": str(r["id"]), "output": str(r["output"]), "meta": dict(meta)} for r in records]
    return HarnessRun(
        path=path,
        dataset=str(first.get("dataset") or ""),
        config=str(first.get("config")),
        split=str(first.get("split") or "test"),
        condition=condition,
        model=model,
        decoding=Decoding(
            temperature == 0.0, temperature, penalty, int(generation.get("max_new_tokens", 0)), 1
        ),
        harness=Harness(
            name="lmms-eval",
            version=results.get("lmms_eval_version"),
            log=str(path),
            log_sha256=file_sha256(path),
            task=str(first.get("task")),
            run_id=path.name.split("_samples_", 1)[0] or None,
            provider=config.get("model"),
            generate_config={**generation, "repetition_penalty_sent": penalty != 1.0},
        ),
        lines=lines,
    )


# --- the predictions file ------------------------------------------------------------------------


def _ordered(run: HarnessRun, ids: list[str], allow_missing: bool) -> list[dict]:
    """The run's lines in dataset order; BadInput naming every duplicated, unknown and (unless
    allow_missing) missing id, and every sample that errored."""
    problems = [f"sample {rid} errored in the run ({message})" for rid, message in run.errored.items()]
    seen: dict[str, dict] = {}
    twice: list[str] = []
    for line in run.lines:
        if line["id"] in seen:
            twice.append(line["id"])
        seen.setdefault(line["id"], line)
    known = set(ids)
    unknown = [rid for rid in seen if rid not in known]
    if twice:
        problems.append(f"{len(twice)} sample ids given twice: {_shown(sorted(set(twice)))}")
    if unknown:
        problems.append(f"{len(unknown)} ids are not records of {run.config}/{run.split}: {_shown(unknown)}")
    missing = [rid for rid in ids if rid not in seen and rid not in run.errored]
    if missing and not allow_missing:
        problems.append(
            f"{len(missing)} of {len(ids)} records of {run.config}/{run.split} have no sample: "
            f"{_shown(missing)} (pass --allow-missing to import a subset)"
        )
    if problems:
        raise BadInput(f"{run.path}: " + "; ".join(problems))
    return [seen[rid] for rid in ids if rid in seen]


def import_log(
    log: str | Path,
    out: str | Path,
    *,
    fmt: str | None = None,
    dataset: str | Path | None = None,
    allow_missing: bool = False,
) -> tuple[Path, HarnessRun]:
    """Write the predictions of a harness log to `out` (and `<out>.run.json`); returns (out, the
    run read). `dataset`: the dataset folder when the one the log names is elsewhere."""
    log = Path(log)
    if not log.is_file():
        raise BadInput(f"{log}: no such log file")
    fmt = fmt or guess_format(log)
    if fmt not in FORMATS:
        raise BadInput(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    run = read_inspect(log) if fmt == "inspect" else read_lmms(log)
    folder = str(dataset or run.dataset)
    try:
        opened = open_dataset(folder)
        check_config(folder, run.config)
        ids = opened.ids(run.config, run.split)
    except DatasetError as exc:
        raise BadInput(
            f"{log}: the run's dataset {folder!r} cannot be read ({exc}); pass --dataset FOLDER"
        ) from None
    lines = _ordered(run, ids, allow_missing)
    out = write_lines(out, lines)
    sidecar = {
        "schema": SIDECAR_SCHEMA,
        "condition": run.condition,
        "condition_note": CONDITION_NOTES[run.condition],
        "model": run.model,
        "backend": run.harness.name,
        "base_url": run.base_url,
        "dataset": RunDataset(str(opened.path), opened.version or "", run.config, run.split),
        "decoding": run.decoding,
        **edge_metrics(lines),
        "harness": run.harness,
        "package_version": __version__,
    }
    if run.created:  # the run's time, so one log imports to the same bytes
        sidecar["created"] = run.created
    write_predictions_run(out, msgspec.convert(sidecar, PredictionsRun, from_attributes=True))
    return out, run
