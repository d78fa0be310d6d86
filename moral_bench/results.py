"""Results JSON (docs/architecture.md, schemas/results.schema.json): provenance, writing, reading.

The file `moral-bench score` writes and the leaderboard, `moral-bench compare` and the viewer
read, only through `read_results`, which validates it against the JSON Schema. Every results
file records the package version, the git commit of the package source (when it is a git
checkout), the spec/renderer/schema/rubric versions, the dataset version and manifest hash,
and the predictions file's hash.
"""

from __future__ import annotations

import json
import math
import operator
import subprocess
import time
from functools import cache
from importlib import resources
from pathlib import Path

from moral_bench import __version__
from moral_bench.errors import BadInput
from moral_bench.integrity import atomic_write, sha256_file
from moral_bench.metrics.registry import COMBINERS
from moral_bench.spec import RENDERER_VERSION, RUBRIC_VERSION, SCHEMA_VERSION, SPEC_VERSION

RESULTS_SCHEMA = "moral-bench/results/v3"
"""v3 (SPEC v1.2): scene-bootstrap intervals, per-scene sums (Pooled statistics included) and the
scored ids' digest that `moral-bench compare` needs; v2 (SPEC v1.1) resampled frames."""
RESULTS_SCHEMA_FILE = "results.schema.json"


def sidecar_path(predictions: str | Path) -> Path:
    """Where a prediction run's sidecar JSON lives (written by predict, read by score)."""
    predictions = Path(predictions)
    return predictions.with_name(predictions.name + ".run.json")


_PACKAGE_DIR = Path(__file__).resolve().parent

file_sha256 = sha256_file
"""SHA-256 of a file's bytes (moral_bench.integrity.sha256_file, the one implementation), under the
name score, annotate and the viewer import."""


def git_commit(path: Path = _PACKAGE_DIR) -> str | None:
    """HEAD commit of the git checkout holding `path` (the package source), or None (an
    installed wheel, no git, or not a checkout). A `+dirty` suffix marks uncommitted changes
    to tracked files, so a result is never attributed to a commit it did not run."""
    try:
        head = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(path), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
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


def read_contracted(path: str | Path, name: str, what: str, fix: str) -> dict:
    """Read the JSON file `path` and check it against the schema `name` (schemas/): the body of
    every contracted file's reader. BadInput naming the file and, for a contract breach, the
    field: "<path>: not a readable <what> (...); <fix>" or "<path>: field "x": ...; <fix>"."""
    path = Path(path)
    try:
        document = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInput(f"{path}: not a readable {what} ({exc}); {fix}") from exc
    problem = schema_problem(document, name)
    if problem is not None:
        raise BadInput(f"{path}: {problem}; {fix}")
    return document


def problems(results: dict) -> list[str]:
    """Every way `results` breaks the contract, one message per problem naming the field; [] when none.

    The JSON Schema first; then what a schema cannot say (or says slowly, item by item, for the
    tens of thousands of per-frame sums): frame ids distinct, sorted strings; each frame_sums
    column holds one number per frame; every column index points at a column."""
    problem = schema_problem(results, RESULTS_SCHEMA_FILE)
    if problem is not None:
        return [problem]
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
