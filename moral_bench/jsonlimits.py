"""Limits on the JSON the package reads from outside (predictions lines, manifests, endpoint
replies): how deep its arrays and objects may nest, checked on the raw bytes before parsing.

Python's json module recurses once per level: a document nested 200,000 levels deep ends in
RecursionError (or, a little under the interpreter's limit, in a crash of whatever walks the
parsed value), and an integer of more than 4300 digits raises a ValueError that is not a
JSONDecodeError. Readers call `too_deep` first and catch `PARSE_ERRORS`, so both end as bad input
naming the file and line."""

from __future__ import annotations

import re

MAX_DEPTH = 64
"""Nesting levels allowed in an input document: the formats nest at most about 8 (a chat
completion: choices -> message -> tool_calls -> function), so 64 refuses only hostile input."""

PARSE_ERRORS = (ValueError, RecursionError)
"""What json.loads raises for input it cannot take: JSONDecodeError and UnicodeDecodeError
(ValueError subclasses), an integer over the digit limit (ValueError), nesting past the
interpreter's recursion limit (RecursionError)."""

_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKET = re.compile(rb"[^\[\]{}]+")
_OPEN = frozenset(b"[{")


def too_deep(data: bytes | str, limit: int = MAX_DEPTH) -> bool:
    """Whether the arrays and objects of a JSON text nest more than `limit` levels (brackets
    inside strings do not count). Linear in the text; a text with at most `limit` brackets is
    answered without a scan."""
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if raw.count(b"[") + raw.count(b"{") <= limit:
        return False
    depth = 0
    for byte in _NOT_BRACKET.sub(b"", _STRING.sub(b"", raw)):
        if byte in _OPEN:
            depth += 1
            if depth > limit:
                return True
        else:
            depth -= 1
    return False


def parse_problem(exc: BaseException) -> str:
    """The words for a PARSE_ERRORS exception of json.loads (no traceback, no Python advice)."""
    if isinstance(exc, RecursionError):
        return "nested too deeply"
    text = str(exc)
    if "integer string conversion" in text:
        return "an integer with more than 4300 digits"
    return getattr(exc, "msg", None) or text
