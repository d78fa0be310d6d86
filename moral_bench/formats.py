"""File formats as typed records: the registry of schemas/, the schema generator, typed reading.

Each file format the package writes is one msgspec.Struct, the writer's and the reader's type;
its JSON Schema in schemas/ is generated from it, never edited by hand:

    python -m moral_bench.schemas --write    # regenerate schemas/ from the registry
    python -m moral_bench.schemas --check    # exit 1 naming each committed schema that differs

A format joins with one `register(...)` line below, naming its Struct as "module:Name"
(imported only when a schema is generated, so the core never imports a stage).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import msgspec

from moral_bench.errors import BadInput

T = TypeVar("T")

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def schemas_dir() -> Path:
    """The folder of the package data `moral_bench.schemas` (schemas/ in a checkout)."""
    from importlib import resources

    return Path(str(resources.files("moral_bench.schemas")))


@dataclass(frozen=True)
class Format:
    """One file format: its schema file in schemas/, its Struct ("module:Name"), a title, and
    schema keywords no Struct can state (e.g. a rule between two fields), merged at the top."""

    file: str
    struct: str
    title: str
    extra: tuple[tuple[str, Any], ...] = ()

    def type(self) -> type:
        module, name = self.struct.split(":")
        return getattr(importlib.import_module(module), name)


FORMATS: dict[str, Format] = {}


def register(file: str, struct: str, title: str, **extra: Any) -> Format:
    """Add a format to the registry (one line per format, below)."""
    FORMATS[file] = Format(file, struct, title, tuple(extra.items()))
    return FORMATS[file]


register(
    "compare.schema.json",
    "moral_bench.compare:Comparison",
    "moral-bench comparison of two runs (`moral-bench compare A B --json F`)",
)
register(
    "predictions_run.schema.json",
    "moral_bench.formats:PredictionsRun",
    "moral-bench prediction run sidecar (<predictions>.run.json, written by `moral-bench predict` or `import-log`)",
)
register(
    "ratings.schema.json",
    "moral_bench.judges.annotate:Rating",
    "moral-bench human rating (one line of a ratings JSON Lines file)",
)
register(
    "results.schema.json", "moral_bench.results:Results", "moral-bench results (`moral-bench score --json`)"
)
register(
    "train.schema.json",
    "moral_bench.baselines.train:TrainRecord",
    "moral-bench training record (<out>/train.json, written by `moral-bench train`)",
)
register(
    "verdicts.schema.json",
    "moral_bench.judges.verdicts:Verdict",
    "moral-bench judge verdict (one line of verdicts.jsonl, written by `moral-bench judge`)",
    # exactly one of score / error is null (the reader checks the same)
    **{
        "if": {"properties": {"score": {"type": "null"}}},
        "then": {"properties": {"error": {"type": "string"}}},
        "else": {"properties": {"error": {"type": "null"}}},
    },
)
register(
    "verdicts_run.schema.json",
    "moral_bench.judges.verdicts:VerdictsRun",
    "moral-bench judge run sidecar (<verdicts>.run.json, written beside verdicts.jsonl by `moral-bench judge`)",
)


# --- records shared by several formats ---------------------------------------------------------


class Provenance(msgspec.Struct, frozen=True):
    """What produced a file (moral_bench.results.provenance): package version, git commit of the
    package checkout (+dirty for uncommitted changes, null outside a checkout), the spec,
    renderer, schema and rubric versions, and the creation time (ISO-8601 UTC)."""

    package_version: str
    git_commit: str | None
    spec_version: str
    renderer_version: str
    schema_version: str
    rubric_version: str
    created: str


class RunDataset(msgspec.Struct, frozen=True):
    """The dataset a prediction run read: folder, dataset version, config and split."""

    path: str
    version: str
    config: str
    split: str


class Decoding(msgspec.Struct, frozen=True):
    """How a prediction run decoded (greedy, the paper's repetition penalty)."""

    greedy: bool
    temperature: float
    repetition_penalty: float
    max_new_tokens: int
    batch_size: int


class TokenCounts(msgspec.Struct, frozen=True):
    total: int
    mean: float | None
    max: int | None


class Latencies(msgspec.Struct, frozen=True):
    mean: float | None
    p50: float | None
    p90: float | None
    max: float | None


UNSET = msgspec.UNSET
Unset = msgspec.UnsetType


class Harness(msgspec.Struct, frozen=True):
    """The evaluation harness a predictions file was imported from (`moral-bench import-log`):
    its name ("inspect_ai" | "lmms-eval") and version, the log file (path, SHA-256), the harness's
    task, run id and model provider, and the generation settings the log records."""

    name: str
    version: str | None
    log: str
    log_sha256: str
    task: str
    run_id: str | None
    provider: str | None
    generate_config: dict[str, Any]


class PredictionsRun(msgspec.Struct, frozen=True):
    """What produced a predictions file: the condition (or the reference baseline) and model, the
    dataset, decoding, device, the edge metrics of the run and, for a run imported from a harness
    (`moral-bench import-log`), the harness. `moral-bench predict` writes it
    beside the predictions (baselines/predict.py); `moral_bench.scoring` reads it into the results'
    run block, every field other than the run's identity becoming an edge metric. A reference
    baseline's sidecar holds only its identity fields; a hand-written one needs only "schema"."""

    schema: str
    baseline: str | Unset = UNSET
    condition: str | None = None
    condition_note: str | Unset = UNSET
    model: str | None = None
    backend: str | None = None
    base_url: str | list[str] | None | Unset = UNSET
    endpoints: dict[str, dict[str, int]] | None | Unset = UNSET  # URL -> requests sent, served, failed
    dataset: RunDataset | Unset = UNSET
    decoding: Decoding | Unset = UNSET
    device: str | None | Unset = UNSET
    dtype: str | None | Unset = UNSET
    model_load_s: float | None | Unset = UNSET
    vram_load_gb: float | None | Unset = UNSET
    vram_peak_gb: float | None | Unset = UNSET
    resumed_records: int | Unset = UNSET
    generated_this_run: int | Unset = UNSET
    records: int | Unset = UNSET
    generated_tokens: TokenCounts | Unset = UNSET
    tokens_per_s: float | None | Unset = UNSET
    latency_s: Latencies | Unset = UNSET
    truncated: int | Unset = UNSET
    english_output_rate: float | None | Unset = UNSET
    english_rule: str | Unset = UNSET
    harness: Harness | Unset = UNSET  # a harness run's predictions (import-log)
    package_version: str | Unset = UNSET
    created: str | Unset = UNSET


PREDICTIONS_RUN_SCHEMA = "moral-bench/run/v1"
PREDICTIONS_RUN_IDENTITY = frozenset(
    (
        "schema",
        "baseline",
        "condition",
        "condition_note",
        "model",
        "backend",
        "dataset",
        "package_version",
        "created",
    )
)
"""The sidecar's fields that name the run; every other field is an edge metric of the results."""


class SidecarRead(NamedTuple):
    """A predictions sidecar as read: the typed record, and its edge metrics (every field but the
    run's identity, in the file's order, fields of hand-written sidecars beyond the record's kept)."""

    record: PredictionsRun
    edge: dict


def predictions_sidecar(predictions: str | Path) -> Path:
    """Where a predictions file's run sidecar lives: `<predictions>.run.json`."""
    predictions = Path(predictions)
    return predictions.with_name(predictions.name + ".run.json")


def write_predictions_run(predictions: str | Path, record: PredictionsRun) -> Path:
    """Write the sidecar of `predictions` atomically (indent 2, ASCII); returns its path."""
    from moral_bench.integrity import atomic_write

    path = predictions_sidecar(predictions)
    with atomic_write(path) as handle:
        handle.write(to_json(record, ensure_ascii=True))
    return path


def read_predictions_run(predictions: str | Path) -> SidecarRead | None:
    """The sidecar of `predictions`, typed; None when there is none. BadInput (exit 2) naming the
    sidecar and the field when it is unreadable, not an object or a field is of the wrong type."""
    path = predictions_sidecar(predictions)
    if not path.is_file():
        return None
    fix = "write it with `moral-bench predict` or remove it"
    try:
        document = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise BadInput(f"{path}: not a readable predictions run sidecar ({exc}); {fix}") from None
    record = decode(document, PredictionsRun, str(path), fix)
    return SidecarRead(record, {k: v for k, v in document.items() if k not in PREDICTIONS_RUN_IDENTITY})


# --- reading and writing -----------------------------------------------------------------------

_AT = re.compile(r" - at `\$(.*)`$")
_NAMED = re.compile(r"(?:missing required|unknown) field `([^`]*)`")


def field_of(error: msgspec.ValidationError) -> tuple[str, str]:
    """(dotted field, message) of a msgspec validation error: `$.a.b[0]` -> "a.b.0", and a
    missing or unknown field's own name appended."""
    text = str(error)
    at = _AT.search(text)
    path = at.group(1) if at else ""
    message = text[: at.start()] if at else text
    parts = [p for p in re.split(r"[.\[\]]+", path) if p]
    named = _NAMED.search(message)
    if named:
        parts.append(named.group(1))
    return ".".join(parts) or "(top level)", message


def decode(document: Any, kind: type[T], where: str, fix: str = "", at: str = "") -> T:
    """`document` (JSON bytes/str, or what json.loads gave) as the Struct `kind`; BadInput
    "<where>: field "x": <what is wrong>; <fix>" (exit 2) when it does not fit. `at`: the
    document's own place in a larger one ("judge"), put before the field's name."""
    tail = f"; {fix}" if fix else ""
    try:
        if isinstance(document, bytes | str):
            return msgspec.json.decode(document, type=kind)
        return msgspec.convert(document, kind)
    except msgspec.ValidationError as exc:
        name, message = _named_by_schema(document, kind) or field_of(exc)
        if at:
            name = at if name == "(top level)" else f"{at}.{name}"
        raise BadInput(f'{where}: field "{name}": {message}{tail}') from None
    except msgspec.DecodeError as exc:
        raise BadInput(f"{where}: not readable JSON ({exc}){tail}") from None


def problem(document: Any, kind: type) -> str | None:
    """'field "x": <what is wrong>' when `document` does not fit the Struct `kind`; None when it does."""
    try:
        msgspec.convert(document, kind)
    except msgspec.ValidationError as exc:
        name, message = _named_by_schema(document, kind) or field_of(exc)
        return f'field "{name}": {message}'
    return None


@functools.cache
def _validator(kind: type):
    import jsonschema

    return jsonschema.Draft202012Validator({"$schema": SCHEMA_DIALECT, **msgspec.json.schema(kind)})


def _named_by_schema(document: Any, kind: type) -> tuple[str, str] | None:
    """(dotted field, message) of the most relevant error of `document` against the generated
    schema of `kind`, which names a mapping's key where msgspec does not (errors only: a schema
    validator is slower than decoding)."""
    from jsonschema.exceptions import best_match

    if isinstance(document, bytes | str):
        try:
            document = json.loads(document)
        except ValueError:
            return None
    error = best_match(_validator(kind).iter_errors(document))
    if error is None:
        return None
    path = [str(p) for p in error.absolute_path]
    if error.validator == "required":
        path += [name for name in error.validator_value if name not in error.instance][:1]
    return ".".join(path) or "(top level)", error.message


def read_json(path: str | Path, kind: type[T], what: str, fix: str = "") -> T:
    """The JSON file `path` as the Struct `kind`: BadInput naming the file (and the field)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BadInput(f"{path}: not a readable {what} ({exc.strerror or exc}); {fix}") from exc
    return decode(data, kind, str(path), fix)


def to_json(record: msgspec.Struct, ensure_ascii: bool = False) -> str:
    """A Struct as indented JSON (indent 2) in its fields' order (unset optional fields left out),
    one trailing newline."""
    return json.dumps(msgspec.to_builtins(record), indent=2, ensure_ascii=ensure_ascii) + "\n"


# --- the schema generator ----------------------------------------------------------------------


def generate(fmt: Format) -> dict:
    """The JSON Schema of a format, generated from its Struct."""
    generated = msgspec.json.schema(fmt.type())
    defs = dict(generated.get("$defs", {}))
    top = defs.pop(generated["$ref"].rsplit("/", 1)[1])
    top.pop("title", None)
    out = {"$schema": SCHEMA_DIALECT, "$id": f"https://moral-bench/schemas/{fmt.file}", "title": fmt.title}
    out.update(top)
    _merge(out, getattr(fmt.type(), "__schema_extra__", {}))
    out.update(dict(fmt.extra))
    if defs:
        out["$defs"] = defs
    return out


def _merge(into: dict, extra: dict) -> None:
    """Deep-merge `extra` (a record's `__schema_extra__`: what its types cannot say) into `into`."""
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def schema_text(fmt: Format) -> str:
    return json.dumps(generate(fmt), indent=2, ensure_ascii=False) + "\n"


def stale(folder: Path | None = None) -> list[str]:
    """The registered schema files of `folder` that differ from (or lack) the generated text."""
    folder = folder or schemas_dir()
    out = []
    for fmt in FORMATS.values():
        path = folder / fmt.file
        if not path.is_file() or path.read_text("utf-8") != schema_text(fmt):
            out.append(fmt.file)
    return out


def write_schemas(folder: Path | None = None) -> list[Path]:
    """Write every registered schema into `folder`; returns the paths written."""
    folder = folder or schemas_dir()
    from moral_bench.integrity import atomic_write

    paths = []
    for fmt in FORMATS.values():
        path = folder / fmt.file
        with atomic_write(path) as handle:
            handle.write(schema_text(fmt))
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m moral_bench.schemas", description="Generate schemas/ from the typed file formats."
    )
    parser.add_argument("--write", action="store_true", help="write the generated schemas into schemas/")
    parser.add_argument("--check", action="store_true", help="exit 1 when a committed schema differs")
    parser.add_argument("--dir", type=Path, default=None, help="the schemas folder (default: schemas/)")
    args = parser.parse_args(argv)
    if args.write:
        for path in write_schemas(args.dir):
            print(f"wrote {path}")
        return 0
    folder = args.dir or schemas_dir()
    differ = stale(folder)
    for name in differ:
        print(
            f"{folder / name}: differs from its generated schema; run `python -m moral_bench.schemas --write`"
        )
    return 1 if differ else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
