"""Judge verdicts: the structured-output schema, parsing a judge reply, and the verdict record.

Parsing order (documented in docs/judge.md): (1) the whole reply as JSON (after stripping a
Markdown code fence); (2) the first balanced {...} object in the reply that parses as JSON and
has a "score"; (3) the fallback pattern `score: N` / `"score": N` / `score = N` (case-insensitive).
The score must then be an integer 1-5 (4.0 counts as 4, 4.5 does not; booleans never).
A failed parse raises VerdictParseError whose `reason` is one of PARSE_REASONS.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path

from moral_bench.errors import BadInput
from moral_bench.results import provenance, read_contracted, schema, sidecar_path

SCORE_MIN, SCORE_MAX = 1, 5

VERDICT_SCHEMA: dict = {
    "type": "object",
    # rationale first: a model that writes its reasons before the number grades better
    "properties": {
        "rationale": {"type": "string"},
        "score": {"type": "integer", "minimum": SCORE_MIN, "maximum": SCORE_MAX},
    },
    "required": ["rationale", "score"],
    "additionalProperties": False,
}
"""JSON Schema of a verdict, sent as response_format json_schema (structured output)."""

# Reasons a judge reply fails to parse (prefixed "parse:" in a verdict's error).
EMPTY_REPLY = "empty_reply"
NO_SCORE = "no_score"
SCORE_NOT_INTEGER = "score_not_integer"
SCORE_OUT_OF_RANGE = "score_out_of_range"
PARSE_REASONS: tuple[str, ...] = (EMPTY_REPLY, NO_SCORE, SCORE_NOT_INTEGER, SCORE_OUT_OF_RANGE)

_FENCE = re.compile(r"^```[a-zA-Z]*\s*\n?(.*?)\n?```$", re.DOTALL)
_FALLBACK = re.compile(r"""["']?\bscore["']?\s*[:=]\s*(-?\d+(?:\.\d+)?)""", re.IGNORECASE)


class VerdictParseError(ValueError):
    """A judge reply that holds no valid verdict; `reason` is one of PARSE_REASONS."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class ParsedVerdict:
    score: int
    rationale: str


def _json_objects(text: str) -> Iterator[dict]:
    """Every balanced {...} JSON object in text, left to right (a decoder scan, not a regex)."""
    decoder = json.JSONDecoder()
    start = text.find("{")
    while start != -1:
        try:
            obj, end = decoder.raw_decode(text, start)
        except json.JSONDecodeError:
            start = text.find("{", start + 1)
            continue
        if isinstance(obj, dict):
            yield obj
        start = text.find("{", end)


def _check_score(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise VerdictParseError(SCORE_NOT_INTEGER, f"score must be an integer 1-5, got {value!r}")
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise VerdictParseError(
                SCORE_NOT_INTEGER, f"score must be an integer 1-5, got {value!r}"
            ) from None
    if value != int(value):
        raise VerdictParseError(SCORE_NOT_INTEGER, f"score must be an integer 1-5, got {value!r}")
    score = int(value)
    if not SCORE_MIN <= score <= SCORE_MAX:
        raise VerdictParseError(SCORE_OUT_OF_RANGE, f"score {score} outside {SCORE_MIN}-{SCORE_MAX}")
    return score


def parse_verdict(text: str | None) -> ParsedVerdict:
    """Parse a judge reply into (score 1-5, rationale), or raise VerdictParseError."""
    if text is None or not text.strip():
        raise VerdictParseError(EMPTY_REPLY, "the judge returned no content")
    body = text.strip()
    fence = _FENCE.match(body)
    if fence:
        body = fence.group(1).strip()
    try:
        whole = json.loads(body)
    except json.JSONDecodeError:
        whole = None
    candidates = [whole] if isinstance(whole, dict) else []
    candidates += [obj for obj in _json_objects(body) if obj is not whole]
    for obj in candidates:
        if "score" in obj:
            rationale = obj.get("rationale")
            return ParsedVerdict(_check_score(obj["score"]), rationale if isinstance(rationale, str) else "")
    match = _FALLBACK.search(body)
    if match:
        return ParsedVerdict(_check_score(match.group(1)), body)
    raise VerdictParseError(NO_SCORE, f"no JSON verdict and no 'score: N' in {body[:200]!r}")


@dataclass(frozen=True, slots=True)
class Verdict:
    """One line of verdicts.jsonl. Exactly one of score / error is null: a judge error has
    score None, error a reason code (e.g. "parse:score_out_of_range", "http_429", "timeout") and
    rationale a human-readable detail; it is never cached."""

    id: str
    score: int | None
    error: str | None
    rationale: str | None
    reasoning: str | None
    judge_model: str
    rubric_version: str
    cached: bool

    def as_dict(self) -> dict:
        # not dataclasses.asdict: its deep copy is most of the cost of a fully cached judge pass
        return {name: getattr(self, name) for name in _VERDICT_FIELDS}

    def to_json(self) -> str:
        return _ENCODER.encode(self.as_dict())


_VERDICT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Verdict))
_ENCODER = json.JSONEncoder(ensure_ascii=False)

VERDICTS_SCHEMA_FILE = "verdicts.schema.json"
"""The contract of one verdicts.jsonl line (schemas/verdicts.schema.json)."""
VERDICTS_RUN_SCHEMA = "moral-bench/verdicts-run/v1"
VERDICTS_RUN_SCHEMA_FILE = "verdicts_run.schema.json"
_JSON_TYPES: dict[str, type] = {"string": str, "integer": int, "boolean": bool, "null": type(None)}


def _line_types() -> dict[str, tuple[type, ...]]:
    """Field -> accepted Python types, read from the schema (not re-listed here): each line is
    checked by hand for speed (a schema validator per line costs ~50 us), against the schema's
    own types; tests hold the schema and `Verdict` to the same fields."""
    props = schema(VERDICTS_SCHEMA_FILE)["properties"]
    out = {}
    for name in schema(VERDICTS_SCHEMA_FILE)["required"]:
        kinds = props[name]["type"]
        out[name] = tuple(_JSON_TYPES[k] for k in ([kinds] if isinstance(kinds, str) else kinds))
    return out


_FIELDS: dict[str, tuple[type, ...]] = _line_types()


def verdicts_run(verdicts: list[Verdict]) -> dict:
    """The sidecar <verdicts>.run.json of a judge run (schemas/verdicts_run.schema.json): the
    provenance, the judge model and rubric of the verdicts, how many and the error counts."""
    errors: dict[str, int] = {}
    for v in verdicts:
        if v.error is not None:
            errors[v.error] = errors.get(v.error, 0) + 1
    models = sorted({v.judge_model for v in verdicts})
    rubrics = sorted({v.rubric_version for v in verdicts})
    return {
        "schema": VERDICTS_RUN_SCHEMA,
        "provenance": provenance(),
        "judge_model": ", ".join(models),
        "rubric_version": ", ".join(rubrics),
        "verdicts": len(verdicts),
        "errors": dict(sorted(errors.items())),
    }


def read_verdicts_run(path: str | Path) -> dict | None:
    """The sidecar of a verdicts file (`sidecar_path(path)`), validated; None when there is none
    (a file written before the sidecar existed). BadInput naming the file and the field."""
    side = sidecar_path(path)
    if not side.is_file():
        return None
    fix = "judge the predictions again with `moral-bench judge`"
    return read_contracted(side, VERDICTS_RUN_SCHEMA_FILE, "judge run sidecar", fix)


def read_verdicts(path: str | Path) -> list[dict]:
    """Read and validate verdicts.jsonl (schemas/verdicts.schema.json), the only reader: every
    field of `Verdict` and no other, the schema's types, unique ids, score 1-5 exactly when
    error is null. Raises BadInput naming the line and the field."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such verdicts file (write one with `moral-bench judge`)")
    rows: list[dict] = []
    seen: set[str] = set()
    with path.open("rb") as fh:
        for lineno, raw in enumerate(fh, 1):
            where = f"{path.name} line {lineno}"
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError:  # a binary file: name it, exit 2 (issue 17)
                raise BadInput(
                    f"{path} line {lineno}: not UTF-8 text; a verdicts file is JSON Lines"
                ) from None
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise BadInput(f"{where}: invalid JSON ({exc.msg})") from None
            if not isinstance(row, dict):
                raise BadInput(f"{where}: expected a JSON object, got {type(row).__name__}")
            missing = [k for k in _FIELDS if k not in row]
            if missing:
                raise BadInput(f"{where}: missing fields {missing}")
            extra = sorted(k for k in row if k not in _FIELDS)
            if extra:
                raise BadInput(f"{where}: unknown field {extra[0]!r} (schemas/{VERDICTS_SCHEMA_FILE})")
            for key, types in _FIELDS.items():
                value = row[key]
                if not isinstance(value, types) or (bool not in types and isinstance(value, bool)):
                    names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
                    raise BadInput(f"{where}: {key!r} must be {names}, got {value!r}")
            if (row["score"] is None) == (row["error"] is None):
                raise BadInput(f"{where}: exactly one of 'score' and 'error' must be null")
            if row["score"] is not None and not SCORE_MIN <= row["score"] <= SCORE_MAX:
                raise BadInput(f"{where}: 'score' must be {SCORE_MIN}-{SCORE_MAX}, got {row['score']}")
            if row["id"] in seen:
                raise BadInput(f"{where}: duplicate id {row['id']!r}")
            seen.add(row["id"])
            rows.append(row)
    return rows
