"""Results JSON (docs/architecture.md, schemas/results.schema.json): provenance, writing, reading.

The file `moral-bench score` writes and the leaderboard, `moral-bench compare` and the viewer
read, only through `read_results`, which validates it against the JSON Schema."""

from __future__ import annotations

import json
import math
import operator
import subprocess
import time
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from moral_bench import __version__
from moral_bench.errors import BadInput
from moral_bench.formats import Provenance, predictions_sidecar
from moral_bench.formats import problem as record_problem
from moral_bench.integrity import atomic_write, sha256_file
from moral_bench.metrics.registry import COMBINERS
from moral_bench.spec import RENDERER_VERSION, RUBRIC_VERSION, SCHEMA_VERSION, SPEC_VERSION

RESULTS_SCHEMA = "moral-bench/results/v3"
"""v3 (SPEC v1.2): scene-bootstrap intervals, per-scene sums (Pooled statistics included) and the
scored ids' digest that `moral-bench compare` needs; v2 (SPEC v1.1) resampled frames."""
RESULTS_SCHEMA_FILE = "results.schema.json"


# --- the results record (schemas/results.schema.json is generated from it) ---------------------

Count = Annotated[int, msgspec.Meta(ge=0)]
Sha256 = Annotated[str, msgspec.Meta(pattern="^[0-9a-f]{64}$")]
Value = float | None | Literal["pass", "fail"] | list[list[Count]] | dict[str, float | None]
"""A metric value: a number, null (n/a), pass/fail (a gate), a count matrix, or {part: value}."""
Interval = tuple[float, float] | None
IntervalBlock = dict[str, Interval | dict[str, Interval]]
Entry = Annotated[list[int | str], msgspec.Meta(min_length=2)]
"""[numerator column, denominator column], or [statistic name, count column, ...]."""
ColumnPairs = dict[str, Entry | dict[str, Entry]]
Absent = msgspec.UnsetType
ABSENT = msgspec.UNSET


class RunBlock(msgspec.Struct, frozen=True):
    """The run scored: its name, condition, model and backend, and the predict sidecar's edge metrics."""

    name: str
    condition: str | None
    model: str | None
    backend: str | None
    edge: dict[str, Any] | None


class ActionMixBlock(msgspec.Struct, frozen=True):
    """Stage 2: the evaluation action mix of the split as the manifest records it."""

    mode: str | None
    actions: dict[str, dict[str, int]] | None
    target_actions: dict[str, dict[str, int]] | None
    shortfall: dict[str, int] | None


class DatasetBlock(msgspec.Struct, frozen=True):
    """The dataset scored against: folder, version, manifest hash, source, config and split."""

    path: str
    version: str | None
    manifest_sha256: Sha256
    source: str | None
    source_version: str | None
    config: Annotated[str, msgspec.Meta(pattern="^stage[12](-temporal)?(-[a-z0-9_]+)?$")]
    split: Annotated[str, msgspec.Meta(min_length=1)]
    config_source: str | Absent = ABSENT
    split_source: str | Absent = ABSENT
    action_mix: ActionMixBlock | None | Absent = ABSENT
    # stage2-temporal (SPEC section 14): the BEV images per record; absent for single-frame configs
    temporal_k: Annotated[int, msgspec.Meta(ge=1)] | None | Absent = ABSENT


class PredictionsBlock(msgspec.Struct, frozen=True):
    """The predictions file scored, its hash, the record counts and the scored ids' digest."""

    path: str
    sha256: Sha256
    records: Count
    expected: Count
    missing: Count
    allow_missing: bool
    scored_ids_sha256: Sha256
    invalid: Count | Absent = ABSENT
    by_type: dict[str, Count] | Absent = ABSENT


class ResultsProvenance(Provenance, frozen=True):
    """`provenance()` and the scene bootstrap's settings."""

    bootstrap_samples: Count
    bootstrap_seed: int
    bootstrap_unit: Literal["scene"]
    bootstrap_clusters: Count
    few_clusters: bool
    bootstrap_skipped: dict[str, Annotated[int, msgspec.Meta(ge=1)]]


class JudgeSums(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The judge's composite columns, overall and per question type."""

    composite: Entry | Absent = ABSENT
    per_question: dict[str, ColumnPairs] | Absent = ABSENT


class FrameSumsBlock(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What `moral-bench compare` resamples: the cluster (scene) ids once (sorted), the distinct
    per-cluster sum columns, and every metric's entry into them (checked by read_results)."""

    clusters: list[Any]
    columns: list[list[Any]]
    metrics: ColumnPairs | Absent = ABSENT
    per_question: dict[str, ColumnPairs] | Absent = ABSENT
    judge: JudgeSums | Absent = ABSENT


class MetricInfo(msgspec.Struct, frozen=True):
    direction: Literal["higher", "lower", "zero", "none"]
    denominator: str
    actions: list[str] | Absent = ABSENT


class JudgeRaw(msgspec.Struct, frozen=True):
    """The composite and judge average before the mechanical guardrails."""

    composite: float | None
    judge_avg: float | None = None


class Guardrail(msgspec.Struct, frozen=True):
    """A guardrail's number in the rubric and how many records it lowered."""

    id: int
    adjusted: int


class JudgeQuestion(msgspec.Struct, frozen=True):
    composite: float | None = None


class JudgeResults(msgspec.Struct, frozen=True):
    """The judge block: composite and judge_avg after the mechanical guardrails over every scored
    record (null while a record is unjudged under the judge-errors policy null), the counts, raw
    before the guardrails, and each guardrail's adjustments."""

    model: str | None
    composite: float | None
    judge_avg: float | None
    judged: Count
    judge_errors: Count
    rubric_version: str | None | Absent = ABSENT
    unjudged: Count | Absent = ABSENT
    per_question: dict[str, JudgeQuestion] | Absent = ABSENT
    records: Count | Absent = ABSENT
    fixed_without_verdict: Count | Absent = ABSENT
    judge_errors_policy: Literal["null", "min"] | Absent = ABSENT
    guardrail_settings: dict[str, Any] | Absent = ABSENT
    raw: JudgeRaw | Absent = ABSENT
    guardrails: dict[str, Guardrail] | Absent = ABSENT


class Results(msgspec.Struct, frozen=True):
    """One scored run (`moral-bench score --json`): what was scored against what, the metrics with
    their scene-bootstrap intervals and denominators, per question type, the per-scene sums that
    `moral-bench compare` resamples, degeneration counts, each metric's direction and, when judged,
    the judge block. Written by moral_bench.results.write_results; read only by read_results."""

    schema: Literal["moral-bench/results/v3"]
    run: RunBlock
    dataset: DatasetBlock
    predictions: PredictionsBlock
    provenance: ResultsProvenance
    metrics: dict[str, Value]
    intervals: IntervalBlock
    denominators: dict[str, Count | dict[str, Count]]
    per_question: dict[str, dict[str, Value]]
    per_question_intervals: dict[str, IntervalBlock]
    frame_sums: FrameSumsBlock
    degeneration: dict[str, Count]
    metric_info: dict[str, MetricInfo]
    judge: JudgeResults | None


sidecar_path = predictions_sidecar
"""Where a run's sidecar JSON lives, `<file>.run.json` (predict's and judge's)."""


_PACKAGE_DIR = Path(__file__).resolve().parent

file_sha256 = sha256_file
"""SHA-256 of a file's bytes (moral_bench.integrity.sha256_file, the one implementation), under the
name score, annotate and the viewer import."""


def git_commit(path: Path = _PACKAGE_DIR) -> str | None:
    """HEAD commit of the git checkout holding `path` (the package source), or None (an
    installed wheel, no git, or not a checkout). A `+dirty` suffix marks uncommitted changes
    to tracked files, so a result is never attributed to a commit it did not run."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(path), *args], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+dirty" if dirty else head or None


def provenance() -> dict:
    """The results' provenance block."""
    return {
        "package_version": __version__,
        "git_commit": git_commit(),
        "spec_version": SPEC_VERSION,
        "renderer_version": RENDERER_VERSION,
        "schema_version": SCHEMA_VERSION,
        "rubric_version": RUBRIC_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


_NUMBERS = frozenset((int, float))
_NOT_FLOATS = frozenset((str, int, bool, type(None)))


def _finite(value):
    """JSON has no NaN or infinity: such values become null (n/a)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        # a per-frame sum column or the frame ids (100,000s of scalars): checked at C speed
        kinds = set(map(type, value))
        if kinds <= _NOT_FLOATS or (kinds <= _NUMBERS and all(map(math.isfinite, value))):
            return list(value)
        return [_finite(v) for v in value]
    return value


@cache
def schema(name: str) -> dict:
    """A JSON Schema shipped in schemas/ (e.g. "results.schema.json")."""
    return json.loads(resources.files("moral_bench.schemas").joinpath(name).read_text(encoding="utf-8"))


def results_schema() -> dict:
    """The JSON Schema of a results file (schemas/results.schema.json)."""
    return schema(RESULTS_SCHEMA_FILE)


@cache
def _validator(name: str):
    import jsonschema  # lazily: only reading or writing a contracted file needs it

    return jsonschema.Draft202012Validator(schema(name))


def _field(error) -> str:
    """The dotted path of the field a jsonschema error is about (a missing field included)."""
    path = [str(p) for p in error.absolute_path]
    if error.validator == "required":
        missing = [name for name in error.validator_value if name not in error.instance]
        path += missing[:1]
    return ".".join(path) or "(top level)"


def schema_problem(document, name: str) -> str | None:
    """The most relevant way `document` breaks the schema `name`, naming the field; None if none."""
    from jsonschema.exceptions import best_match

    error = best_match(_validator(name).iter_errors(document))
    return None if error is None else f'field "{_field(error)}": {error.message}'


def problems(results: dict) -> list[str]:
    """Every way `results` breaks the contract, one message per problem naming the field; [] when none.

    The JSON Schema first; then what a schema cannot say (or says slowly, item by item, for the
    tens of thousands of per-frame sums): frame ids distinct, sorted strings; each frame_sums
    column holds one number per frame; every column index points at a column."""
    problem = record_problem(results, Results)
    if problem is not None:
        return [problem]
    for qt, block in results["per_question"].items():
        records = block.get("records")
        if isinstance(records, bool) or not isinstance(records, int) or records < 1:
            return [f'field "per_question.{qt}.records": must be an integer >= 1, got {records!r}']
    block = results["frame_sums"]
    ids, columns = block["clusters"], block["columns"]
    if not set(map(type, ids)) <= {str} or not all(map(operator.lt, ids, ids[1:])):
        return ['field "frame_sums.clusters": must be distinct cluster id strings in sorted order']
    clusters = len(ids)
    out = [
        f'field "frame_sums.columns.{j}": {len(c)} sums for {clusters} clusters'
        for j, c in enumerate(columns)
        if len(c) != clusters
    ]
    for j, column in enumerate(columns):
        # bool is an int in Python and not a number in JSON Schema; one pass per column
        if not set(map(type, column)) <= _NUMBERS:
            out.append(f'field "frame_sums.columns.{j}": every per-cluster sum must be a number')

    def walk(node: dict, path: str) -> None:
        for name, value in node.items():
            if isinstance(value, dict):
                walk(value, f"{path}.{name}")
                continue
            pooled = isinstance(value[0], str)
            indices = value[1:] if pooled else value
            if pooled and value[0] not in COMBINERS:
                out.append(f'field "{path}.{name}": unknown statistic {value[0]!r}')
            elif not indices or not set(map(type, indices)) <= {int}:
                out.append(f'field "{path}.{name}": column indices must be integers')
            elif max(indices) >= len(columns):
                out.append(f'field "{path}.{name}": column {max(indices)} of {len(columns)} columns')

    walk({k: v for k, v in block.items() if k not in ("clusters", "columns")}, "frame_sums")
    return out


def write_results(results: dict, path: str | Path) -> Path:
    """Write results JSON (indent 2, UTF-8, no NaN), atomically, after checking it against the
    contract: a results dict that breaks it is a bug of its producer (ValueError, nothing written)."""
    results = _finite(results)
    bad = problems(results)
    if bad:
        raise ValueError(
            f"{path}: refusing to write results that break schemas/{RESULTS_SCHEMA_FILE}: {bad[0]}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as handle:  # a full disk leaves no partial file and names the path
        handle.write(_dumps(results) + "\n")
    return path


def _dumps(results: dict) -> str:
    """Indented JSON, except that the frame ids and each per-frame sum column stay on one line:
    indenting them would put tens of thousands of numbers on a line each."""
    block = results["frame_sums"]
    compact = {"clusters": block["clusters"], **{f"column {j}": c for j, c in enumerate(block["columns"])}}
    marks = {name: f"@@moral-bench frame_sums {name}@@" for name in compact}
    shell = {
        **results,
        "frame_sums": {
            **block,
            "clusters": marks["clusters"],
            "columns": [marks[f"column {j}"] for j in range(len(block["columns"]))],
        },
    }
    text = json.dumps(shell, indent=2, ensure_ascii=False, allow_nan=False)
    if any(text.count(json.dumps(mark)) != 1 for mark in marks.values()):  # a mark inside the data
        return json.dumps(results, indent=2, ensure_ascii=False, allow_nan=False)
    for name, mark in marks.items():
        line = json.dumps(compact[name], ensure_ascii=False, allow_nan=False, separators=(", ", ": "))
        text = text.replace(json.dumps(mark), line)
    return text


def read_results(path: str | Path) -> dict:
    """Read and validate a results file: the only reader of the format (leaderboard, compare,
    viewer). BadInput naming the file and the field when it is unreadable or breaks the contract."""
    path = Path(path)
    try:
        results = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInput(
            f"{path}: not a readable results JSON file ({exc}); write it with `moral-bench score --json`"
        ) from exc
    if not isinstance(results, dict) or results.get("schema") != RESULTS_SCHEMA:
        got = results.get("schema") if isinstance(results, dict) else type(results).__name__
        hint = (
            " (results v1 and v2 predate SPEC v1.2's scene bootstrap: score the predictions again)"
            if got in ("moral-bench/results/v1", "moral-bench/results/v2")
            else " (from `moral-bench score --json`)"
        )
        raise BadInput(f'{path}: "schema" must be "{RESULTS_SCHEMA}", got {got!r}{hint}')
    bad = problems(results)
    if bad:
        raise BadInput(f"{path}: {bad[0]}; write results with `moral-bench score --json`")
    return results
