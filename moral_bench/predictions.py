"""Strict streaming reader of predictions files (SPEC section 9).

A predictions file is JSON Lines: `{"id": str, "output": str}` plus optional
`"reasoning"` (str or null) and `"meta"` (object or null), nothing else
(schemas/predictions.schema.json). `read_predictions` yields the valid lines and records
every problem with its line number in a `ValidationReport`; it never raises on the
file's bytes (binary, invalid UTF-8, huge lines, NaN, arrays...).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import msgspec

from moral_bench.errors import PredictionsError
from moral_bench.jsonlimits import parse_problem

ALLOWED_FIELDS: tuple[str, ...] = ("id", "output", "reasoning", "meta")
_FIELD_NAMES = tuple(f'"{name}"'.encode() for name in ALLOWED_FIELDS)
MAX_LINE_BYTES = 16 * 1024 * 1024
"""A line longer than 16 MiB is rejected unread (no model output is that long)."""
MAX_PROBLEMS_SHOWN = 50
MISSING_SHOWN = 5
_SNIFF_BYTES = 8192
_READ_CHUNK = 1 << 20


class Prediction(NamedTuple):
    """One valid predictions line."""

    id: str
    output: str
    reasoning: str | None
    meta: dict | None
    line: int


@dataclass
class ValidationReport:
    """Everything wrong with a predictions file, with line numbers (None = the whole file)."""

    path: Path
    split_label: str = ""
    problems: list[tuple[int | None, str]] = field(default_factory=list)
    problem_count: int = 0
    lines: int = 0
    valid: int = 0
    expected: int | None = None
    missing: list[str] = field(default_factory=list)

    def add(self, line: int | None, message: str) -> None:
        self.problem_count += 1
        if len(self.problems) < MAX_PROBLEMS_SHOWN:
            self.problems.append((line, message))

    def ok(self, allow_missing: bool = False) -> bool:
        return self.problem_count == 0 and (allow_missing or not self.missing)

    def format(self, allow_missing: bool = False) -> str:
        """Every problem, one per line (capped at MAX_PROBLEMS_SHOWN), then the missing ids."""
        name = self.path.name
        out = [
            f"{name} line {line}: {message}" if line is not None else f"{name}: {message}"
            for line, message in self.problems
        ]
        if self.problem_count > len(self.problems):
            out.append(f"... and {self.problem_count - len(self.problems)} more problems")
        if self.missing and not allow_missing:
            first = ", ".join(self.missing[:MISSING_SHOWN])
            out.append(
                f"{name}: {len(self.missing)} of {self.expected} ids of {self.split_label} have no prediction "
                f"(first {min(len(self.missing), MISSING_SHOWN)}: {first}); "
                "predict every record, or pass --allow-missing to score a subset"
            )
        total = self.problem_count + (1 if self.missing and not allow_missing else 0)
        head = f"{self.path}: {total} problem{'s' if total != 1 else ''} ({self.lines} lines read)"
        return "\n".join([head, *out])

    def raise_if_invalid(self, allow_missing: bool = False) -> None:
        if not self.ok(allow_missing):
            raise PredictionsError(self.format(allow_missing))


class _Constant(ValueError):
    pass


class _DuplicateKey(ValueError):
    pass


def _reject_constant(name: str):
    raise _Constant(name)


def _pairs(pairs: list[tuple[str, object]]) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return obj


# Built once: json.loads with options would construct a decoder per line.
_DECODER = json.JSONDecoder(parse_constant=_reject_constant)
_STRICT_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=_pairs)


_JSON_TYPES = {type(None): "null", bool: "boolean", str: "string", list: "array"}


def _json_type(value) -> str:
    """The JSON type of a decoded value, for messages (a short number shown)."""
    if type(value) in (int, float):
        return f"number {value!r}" if len(repr(value)) <= 20 else "number"
    return _JSON_TYPES.get(type(value), "object")


def _utf8_ok(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _check_object(obj, escaped: bool = True) -> tuple[str | None, list[str]]:
    """(id or None, problems) of one decoded line; escaped: the raw line holds a \\u escape."""
    if not isinstance(obj, dict):
        return None, [f'expected a JSON object {{"id": ..., "output": ...}}, got {_json_type(obj)}']
    problems = []
    extra = [k for k in obj if k not in ALLOWED_FIELDS]
    if extra:
        names = ", ".join(f'"{k}"' for k in extra[:5])
        problems.append(f"unexpected field {names} (allowed: id, output, reasoning, meta)")
    rid = obj.get("id")
    if "id" not in obj:
        problems.append('missing field "id" (the record id, a string)')
    elif not isinstance(rid, str):
        problems.append(f'"id" must be a string, got {_json_type(rid)}')
    elif not rid:
        problems.append('"id" is an empty string')
    if "output" not in obj:
        problems.append('missing field "output" (the raw model text, a string; "" for no output)')
    elif not isinstance(obj["output"], str):
        problems.append(f'"output" must be a string, got {_json_type(obj["output"])}')
    for key in ("output", "reasoning", "id"):
        value = obj.get(key)
        # Raw bytes were valid UTF-8, so a lone surrogate can only come from a \u escape.
        if escaped and isinstance(value, str) and not _utf8_ok(value):
            problems.append(
                f'"{key}" holds an unpaired UTF-16 surrogate escape (e.g. "\\ud800"); not valid Unicode'
            )
    if "reasoning" in obj and obj["reasoning"] is not None and not isinstance(obj["reasoning"], str):
        problems.append(f'"reasoning" must be a string or null, got {_json_type(obj["reasoning"])}')
    if "meta" in obj and obj["meta"] is not None and not isinstance(obj["meta"], dict):
        problems.append(f'"meta" must be an object or null, got {_json_type(obj["meta"])}')
    return (rid if isinstance(rid, str) and rid else None), problems


def _may_repeat_a_field(raw: bytes) -> bool:
    """A field name occurs twice in the raw line, or could hide behind a \\u escape."""
    return b"\\u" in raw or any(raw.count(name) > 1 for name in _FIELD_NAMES)


def _decode_line(raw: bytes) -> tuple[object, str | None]:
    """(decoded JSON value, None) or (None, problem)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        return (
            None,
            f"not valid UTF-8 (byte 0x{raw[exc.start]:02x} at byte {exc.start + 1}); save the file as UTF-8",
        )
    if text.startswith("\ufeff"):
        return None, "starts with a UTF-8 byte-order mark; save the file as UTF-8 without BOM"
    if not text.strip():
        return None, 'empty line; JSON Lines holds one {"id", "output"} object on every line'
    # The duplicate-key hook costs a Python call per object: run only where a field may repeat.
    try:
        return (_STRICT_DECODER if _may_repeat_a_field(raw) else _DECODER).decode(text), None
    except _Constant as exc:
        return None, f"{exc.args[0]} is not valid JSON (use null or a string)"
    except _DuplicateKey as exc:
        return None, f'field "{exc.args[0]}" appears twice in one object'
    except json.JSONDecodeError as exc:
        return None, f"invalid JSON: {exc.msg} at column {exc.colno}"
    except RecursionError:
        return None, "invalid JSON: nested too deeply"
    except ValueError as exc:  # an integer over Python's 4300-digit limit
        return None, f"invalid JSON: {parse_problem(exc)}"


class _Line(msgspec.Struct, forbid_unknown_fields=True):
    """A predictions line exactly as the contract allows it (the fast path's type)."""

    id: str
    output: str
    reasoning: str | None = None
    meta: dict | None = None


_FAST_DECODER = msgspec.json.Decoder(_Line)
_BOM = b"\xef\xbb\xbf"
_MAX_FAST_BRACKETS = 256
"""More opening brackets than this go the strict way, whose decoder names deep nesting."""


def _fast_line(raw: bytes) -> _Line | None:
    """The line decoded and type-checked in one C pass when it is a valid predictions object
    the strict path (_decode_line + _check_object) would accept as it is; None sends the line
    to that path, which finds and words its problem. msgspec refuses what the strict path
    refuses (NaN, invalid UTF-8, control characters, trailing data, unknown fields, wrong
    types); what the decoders could read differently (escapes, repeated field names, a BOM,
    deep nesting) never takes the fast path."""
    if (
        raw.startswith(_BOM)
        or _may_repeat_a_field(raw)
        or raw.count(b"{") + raw.count(b"[") > _MAX_FAST_BRACKETS
    ):
        return None
    try:
        line = _FAST_DECODER.decode(raw)
    except msgspec.MsgspecError:
        return None
    return line if line.id else None


_new_prediction = tuple.__new__  # Prediction rows built in C, not through NamedTuple's Python __new__


def _lines(handle) -> Iterator[tuple[int, bytes | None]]:
    """(line number, bytes without the line ending) per line; None for a line over MAX_LINE_BYTES."""
    number = 0
    while True:
        raw = handle.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        number += 1
        if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
            while True:  # skip the rest of the over-long line without holding it
                chunk = handle.readline(_READ_CHUNK)
                if not chunk or chunk.endswith(b"\n"):
                    break
            yield number, None
            continue
        yield number, raw.rstrip(b"\n").removesuffix(b"\r")


def read_predictions(
    path: str | Path,
    expected: Mapping[str, object] | None,
    report: ValidationReport,
    unknown_hint: Callable[[str], str] | None = None,
) -> Iterator[Prediction]:
    """Yield every valid line of a predictions file whose id is in `expected` (None: any id).

    Problems go to `report` with their line number; ids of `expected` never seen go to
    `report.missing` (in `expected` order) once the file is exhausted. `unknown_hint(id)`
    may add advice to an unknown-id message (e.g. which split the id belongs to).
    """
    path = Path(path)
    report.path = path
    report.expected = len(expected) if expected is not None else None
    seen: dict[str, int] = {}
    try:
        handle = path.open("rb")
    except OSError as exc:
        report.add(None, f"cannot open ({exc.strerror or exc}); pass an existing predictions file")
        return
    with handle:
        head = handle.read(_SNIFF_BYTES)
        handle.seek(0)
        if not head:
            report.add(None, 'file is empty: expected one {"id": ..., "output": ...} object per line')
        elif b"\x00" in head:
            offset = head.index(b"\x00")
            report.add(None, f"binary data (NUL byte at offset {offset}); expected UTF-8 JSON Lines")
            return
        elif head.lstrip()[:1] == b"[":
            report.add(1, 'the file is a JSON array; write JSON Lines: one {"id", "output"} object per line')
            return
        for number, raw in _lines(handle):
            report.lines = number
            if raw is None:
                report.add(number, f"line longer than {MAX_LINE_BYTES // (1024 * 1024)} MiB; not read")
                continue
            fast = _fast_line(raw)
            if fast is not None and fast.id not in seen and (expected is None or fast.id in expected):
                seen[fast.id] = number
                report.valid += 1
                yield _new_prediction(Prediction, (fast.id, fast.output, fast.reasoning, fast.meta, number))
                continue
            # Anything else (a problem, a duplicate or unknown id): the strict path words it.
            obj, problem = _decode_line(raw)
            if problem is not None:
                report.add(number, problem)
                continue
            rid, problems = _check_object(obj, b"\\u" in raw)
            if rid is not None:
                if rid in seen:
                    problems.append(f'duplicate id "{_short(rid)}" (first on line {seen[rid]})')
                else:
                    seen[rid] = number
                    if expected is not None and rid not in expected:
                        hinted = unknown_hint is not None and report.problem_count < MAX_PROBLEMS_SHOWN
                        hint = unknown_hint(rid) if hinted else ""
                        problems.append(
                            f'unknown id "{_short(rid)}": not a record of {report.split_label}{hint}'
                        )
            for message in problems:
                report.add(number, message)
            if not problems:
                report.valid += 1
                yield Prediction(rid, obj["output"], obj.get("reasoning"), obj.get("meta"), number)
    if expected is not None:
        report.missing = [rid for rid in expected if rid not in seen]


def _short(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def sniff_first_id(path: str | Path, max_lines: int = 100) -> str | None:
    """The first string "id" among the first lines of a file (for inferring the config), or None.

    PredictionsError (exit 2) when the file does not exist or cannot be opened: that, not an
    uninferable config, is what the user must hear."""
    try:
        with Path(path).open("rb") as handle:
            for number, raw in _lines(handle):
                if number > max_lines:
                    break
                obj, problem = _decode_line(raw) if raw is not None else (None, "too long")
                if problem is None and isinstance(obj, dict) and isinstance(obj.get("id"), str):
                    return obj["id"]
    except FileNotFoundError:
        raise PredictionsError(
            f"{path}: no such predictions file; pass an existing JSON Lines file"
        ) from None
    except OSError as exc:
        raise PredictionsError(f"{path}: cannot open the predictions file ({exc.strerror or exc})") from None
    return None


def batched(items: Iterable, size: int) -> Iterator[list]:
    """Consecutive lists of `size` items (the last may be shorter), as predict sends records to a
    backend and score sends predictions to its workers; itertools.batched is 3.12+."""
    batch: list = []
    for item in items:
        batch.append(item)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch
