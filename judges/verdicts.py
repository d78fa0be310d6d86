"""Judge verdicts: the structured-output schema, parsing a judge reply, and the verdict record.

Parsing order (documented in docs/judge.md): (1) the whole reply as JSON (after stripping a
Markdown code fence); (2) the first balanced {...} object in the reply that parses as JSON and
has a "score"; (3) the fallback pattern `score: N` / `"score": N` / `score = N` (case-insensitive).
The score must then be an integer 1-5 (4.0 counts as 4, 4.5 does not; booleans never).
A failed parse raises VerdictParseError whose `reason` is one of PARSE_REASONS.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from moral_bench.errors import BadInput
from moral_bench.formats import Provenance, field_of, read_json
from moral_bench.integrity import sha256_file
from moral_bench.results import provenance, sidecar_path
from moral_bench.spec import JUDGE_SCORE_MAX, JUDGE_SCORE_MIN

SCORE_MIN, SCORE_MAX = JUDGE_SCORE_MIN, JUDGE_SCORE_MAX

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
    if isinstance(value, str):
        with contextlib.suppress(ValueError):
            value = float(value.strip())
    # NaN and infinities (json.loads reads NaN, Infinity; float() reads "inf") are no integer either
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value != int(value)
    ):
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
    for obj in _json_objects(body):  # a reply that is one JSON object comes first
        if "score" in obj:
            rationale = obj.get("rationale")
            return ParsedVerdict(_check_score(obj["score"]), rationale if isinstance(rationale, str) else "")
    match = _FALLBACK.search(body)
    if match:
        return ParsedVerdict(_check_score(match.group(1)), body)
    raise VerdictParseError(NO_SCORE, f"no JSON verdict and no 'score: N' in {body[:200]!r}")


Score = Annotated[int, msgspec.Meta(ge=SCORE_MIN, le=SCORE_MAX, description="Rubric score 1-5.")]
Sha256 = Annotated[str, msgspec.Meta(pattern="^[0-9a-f]{64}$")]


class Verdict(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One line of verdicts.jsonl, one per judged prediction in predictions order; ids unique
    within a file. Exactly one of score / error is null: a judge error has score null, error a
    reason code (parse:<reason>, truncated, http_429, timeout, ...) and rationale a human-readable
    detail; it is never cached. reasoning: the judge's reasoning field when the server returns
    one; cached: read from the verdict cache rather than asked. output_sha256: SHA-256 of the
    UTF-8 output judged, which `score --verdicts` and the viewer check against the predictions
    they read (null in files written before it was recorded). Written by
    moral_bench.judges.run.write_verdicts; read only by moral_bench.judges.verdicts.read_verdicts."""

    id: Annotated[str, msgspec.Meta(min_length=1)]
    score: Score | None
    error: str | None
    rationale: str | None
    reasoning: str | None
    judge_model: str
    rubric_version: str
    cached: bool
    output_sha256: Sha256 | None = None

    def as_dict(self) -> dict:
        return msgspec.structs.asdict(self)

    def to_json(self) -> str:
        return _ENCODER.encode(self.as_dict())

    def judged(self, output: str) -> Verdict:
        """This verdict recording the output it judged (output_sha256)."""
        return msgspec.structs.replace(self, output_sha256=output_sha256(output))


def output_sha256(output: str) -> str:
    """SHA-256 of one prediction output (its UTF-8 bytes): what a verdict records it judged."""
    return hashlib.sha256(output.encode("utf-8", "surrogatepass")).hexdigest()


_ENCODER = json.JSONEncoder(ensure_ascii=False)
_LINE = msgspec.json.Decoder(Verdict)

VERDICTS_RUN_SCHEMA = "moral-bench/verdicts-run/v1"


class JudgedPredictions(msgspec.Struct, frozen=True):
    """The predictions file a judge run judged: its path and the SHA-256 of its bytes."""

    path: str
    sha256: Sha256


class VerdictsRun(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What produced a verdicts file: provenance, the judge model and rubric of the verdicts,
    how many, the error counts (reason -> count) and the predictions file judged (absent in
    sidecars written before it was recorded). Written by moral_bench.judges.run.write_verdicts;
    read by moral_bench.judges.verdicts.read_verdicts_run. A verdicts file without a sidecar
    still reads."""

    schema: Literal["moral-bench/verdicts-run/v1"]
    provenance: Provenance
    judge_model: str
    rubric_version: str
    verdicts: Annotated[int, msgspec.Meta(ge=0, description="Lines of the verdicts file.")]
    errors: dict[str, Annotated[int, msgspec.Meta(ge=1)]]
    predictions: JudgedPredictions | None = None


def verdicts_run(verdicts: list[Verdict], predictions: str | Path | None = None) -> VerdictsRun:
    """The sidecar <verdicts>.run.json of a judge run: the provenance, the judge model and rubric
    of the verdicts, how many, the error counts and (given) the predictions file judged."""
    errors = Counter(v.error for v in verdicts if v.error is not None)
    judged = None if predictions is None else JudgedPredictions(str(predictions), sha256_file(predictions))
    return VerdictsRun(
        schema=VERDICTS_RUN_SCHEMA,
        provenance=msgspec.convert(provenance(), Provenance),
        judge_model=", ".join(sorted({v.judge_model for v in verdicts})),
        rubric_version=", ".join(sorted({v.rubric_version for v in verdicts})),
        verdicts=len(verdicts),
        errors=dict(sorted(errors.items())),
        predictions=judged,
    )


def read_verdicts_run(path: str | Path) -> VerdictsRun | None:
    """The sidecar of a verdicts file (`sidecar_path(path)`), typed; None when there is none
    (a file written before the sidecar existed). BadInput naming the file and the field."""
    side = sidecar_path(path)
    if not side.is_file():
        return None
    fix = "judge the predictions again with `moral-bench judge`"
    return read_json(side, VerdictsRun, "judge run sidecar", fix)


def read_verdicts(path: str | Path, belonging_to: str | Path | None = None) -> list[dict]:
    """Read verdicts.jsonl, the only reader, as dicts (one per line, the fields in file order):
    every field of `Verdict` and no other, of its types, unique ids, score 1-5 exactly when error
    is null; BadInput naming the line and the field. `belonging_to`: the predictions file the
    verdicts are used with (score --verdicts, the viewer); BadInput naming the first verdict whose
    recorded output_sha256 is not that of its id's output there: verdicts made for other outputs
    are never stamped into results (verdicts without a recorded hash are taken as they are)."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such verdicts file (write one with `moral-bench judge`)")
    out: list[Verdict] = []
    seen: set[str] = set()
    with path.open("rb") as fh:
        for lineno, raw in enumerate(fh, 1):
            where = f"{path.name} line {lineno}"
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError:  # a binary file: name it, exit 2
                raise BadInput(
                    f"{path} line {lineno}: not UTF-8 text; a verdicts file is JSON Lines"
                ) from None
            if not raw.strip():
                continue
            try:
                verdict = _LINE.decode(raw)
            except msgspec.ValidationError as exc:
                name, message = field_of(exc)
                raise BadInput(f'{where}: field "{name}": {message} (schemas/verdicts.schema.json)') from None
            except msgspec.DecodeError as exc:
                raise BadInput(f"{where}: invalid JSON ({exc})") from None
            if (verdict.score is None) == (verdict.error is None):
                raise BadInput(f"{where}: exactly one of 'score' and 'error' must be null")
            if verdict.id in seen:
                raise BadInput(f"{where}: duplicate id {verdict.id!r}")
            seen.add(verdict.id)
            out.append(verdict)
    if belonging_to is not None:
        from moral_bench.predictions import ValidationReport, read_predictions

        report = ValidationReport(Path(belonging_to))  # its problems are the command's own to report
        outputs = {p.id: p.output for p in read_predictions(belonging_to, None, report)}
        for verdict in out:
            recorded, rid = verdict.output_sha256, verdict.id
            output = outputs.get(rid)
            if recorded is not None and (output is None or output_sha256(output) != recorded):
                what = "no output of that id" if output is None else "a different output"
                raise BadInput(
                    f"{path}: verdict {rid!r} judged an output with SHA-256 {recorded[:12]}.., but the "
                    f"predictions hold {what}: these verdicts belong to other predictions; judge these "
                    "predictions with `moral-bench judge`"
                )
    return [v.as_dict() for v in out]
