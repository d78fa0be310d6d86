"""Reading side of the answer grammar (SPEC sections 6, 7 and 10; docs/grammar.md).

Pure functions from raw model text to typed readings, shared by the scorer
(moral_bench/metrics/) and the teacher's rejection gate (builders/teachers/rejection.py,
which adds strictness of form on top). Tolerant of case, spacing, Markdown emphasis and
backticks, trailing punctuation, list bullets, surrounding prose and CR, LF or CRLF line ends;
strict on meaning: a line whose value is not the grammar is not read, nor is a value with a
non-ASCII letter or digit (a homoglyph) or one naming alternatives (`BRAKE or
EMERGENCY_BRAKE`). Where a key is stated on several matching lines, the last one wins (SPEC
section 10, v1.1 and v1.2): a line naming alternatives matches and leaves the key unread, a
line that is not the grammar at all is skipped. Nothing here raises on any input string.
moral_bench/grammar.py writes the grammar."""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Callable
from typing import NamedTuple

from moral_bench.spec import ACTIONS, BANDS, CLASSES, WEDGES, ZONES

# The tag structure lives in moral_bench/tags.py; its readers are part of the reading side's API.
from moral_bench.tags import (  # noqa: F401 - re-exported
    SECTION_TAGS,
    TAG_ORDER,
    TaggedReading,
    answer_pieces,
    answer_text,
    parse_tags,
    section_spans,
    strip_think,
    tag_sequence,
    tag_spans,
    tags_missing,
    tags_out_of_order,
)

_ZONE_ALT = "FL|FR|RL|RR|F|L|B|R"  # two-letter zones first, so `FL` is not read as `F`
# List bullets, quote marks, Markdown emphasis (`*`, `_`), backticks and list numbering (`1.`,
# `2)`) before a line. No two adjacent repeats may match the same character (no quadratic
# backtracking).
_BULLET = r"[ \t>*_`\-+•#]*(?:\d{1,2}[.)][ \t]+[*_`]*)?"
# Emphasis or backticks between a key and its colon (`**ACTION**:`, `__F__:`).
_KEY_END = r"[ \t*_`]*:"
# re.ASCII everywhere: case-blind matching folds ASCII letters only (the Kelvin sign is no `k`,
# a dotless `ı` no `i`), and \d is 0-9 only (float() would read Arabic-Indic digits).
_FLAGS = re.IGNORECASE | re.ASCII
# Answer lines are read line by line (re.MULTILINE); CR and CRLF line ends are made LF first
# (_lf), so `^` and `$` only need to know LF.
_LINE_FLAGS = _FLAGS | re.MULTILINE
# A zone line: optional bullet/emphasis, optional word `zone`, the zone, a colon, the value.
_ZONE_LINE = re.compile(rf"^{_BULLET}(?:zone[ \t]+)?({_ZONE_ALT}){_KEY_END}(.*)$", _LINE_FLAGS)
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)"
_DISTANCE = re.compile(rf"({_NUMBER})[ \t]*(?:m|meters|metres)?", _FLAGS)
_SPEED = re.compile(rf"({_NUMBER})(?:[ \t]*(?:m/s|mps))?", _FLAGS)
_TTC_VALUE = re.compile(rf"(inf|infinite|infinity|∞)|({_NUMBER})(?:[ \t]*(?:s|sec|seconds))?", _FLAGS)
_TRAILING = " \t\r`*_.,;:!"
_LEADING = " \t\r`*_"


def _clean(value: str) -> str:
    """A value without surrounding spaces, emphasis (`*`, `_`) and backticks, and without
    trailing punctuation `. , ; : !` (`.5` keeps its point; `?` is kept: a question is not
    an answer)."""
    return value.strip().lstrip(_LEADING).rstrip(_TRAILING)


def _foreign(value: str) -> bool:
    """True when the value holds a letter or digit outside ASCII (`BRАKE` with a Cyrillic А,
    a fullwidth `Ｆ`, an Arabic-Indic digit): such a value is not read. `∞` is no letter."""
    return not value.isascii() and any(ch.isalnum() and not ch.isascii() for ch in value)


def _key_line(key: str) -> re.Pattern:
    """`KEY: value` at the start of a line (after bullets/emphasis); group 1 is the raw value."""
    return re.compile(rf"^{_BULLET}{key}{_KEY_END}(.*)$", _LINE_FLAGS)


def _lf(text: str) -> str:
    """The text with CR and CRLF line ends made LF (a text without CR, as a rule, unchanged)."""
    return text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text


_KEY_LINES: dict[str, re.Pattern] = {
    "closer": _key_line("closer"),
    "action": _key_line("action"),
    "ranking": _key_line("ranking"),
    "closing_speed": _key_line("closing[ _]speed"),
    "ttc": _key_line("ttc"),
    "zone_then": _key_line("zone[ _]then"),
}
"""The answer-line keys besides zone lines (SPEC sections 6, 7 and 14)."""


class ZoneReading(NamedTuple):
    """One occupied-zone scan line as read: `class | band | distance m | wedge`."""

    cls: str
    band: str
    distance_m: float
    wedge: str


class ScanReading(NamedTuple):
    """The zone lines found in a text.

    `zones` maps each zone with a readable line to the reading of its last readable line,
    or to None for `ZONE: empty`. A zone absent from `zones` was not stated, none of its
    lines read as the grammar, or a line naming alternatives followed its last readable line;
    `invalid` lists the zones that had at least one line that did not read as the grammar."""

    zones: dict[str, ZoneReading | None]
    invalid: frozenset[str]

    def complete(self, query: tuple[str, ...] | list[str] = ZONES) -> bool:
        """True if every queried zone was read."""
        return all(z in self.zones for z in query)


NOT_READ = object()
"""The reading of a line whose value is not the grammar (zone_lines)."""


_CANONICAL = re.compile(
    rf"({'|'.join(CLASSES)}) \| ({'|'.join(BANDS)}) \| (\d+\.\d)m \| ({'|'.join(WEDGES)})", re.ASCII
)
"""The exact form grammar.scan_line writes: matched first, so most lines skip the tolerant path."""


def zone_value(text: str) -> ZoneReading | None | object:
    """The value of a zone line: a ZoneReading, None for `empty`, or NOT_READ."""
    if text == " empty":  # `Z: empty` exactly as grammar writes it, the commonest value
        return None
    # `Z: <value>` as grammar writes it leaves _clean nothing to strip
    exact = _CANONICAL.fullmatch(text, 1) if text[:1] == " " else None
    if exact is None:
        value = _clean(text)
        if value == "empty":
            return None
        exact = _CANONICAL.fullmatch(value)
    if exact is not None:
        cls, band, distance, wedge = exact.groups()
        return ZoneReading(cls, band, float(distance), wedge)
    return _tolerant_zone_value(value)


def _tolerant_zone_value(value: str) -> ZoneReading | None | object:
    """zone_value of a cleaned value that is not in the exact form: fields read one by one."""
    if _foreign(value):
        return NOT_READ
    if value.lower() == "empty":
        return None
    parts = value.split("|")
    if len(parts) != 4:
        return NOT_READ
    fields = [read(part) for read, part in zip(_FIELD_READERS, parts, strict=True)]
    if None in fields:
        return NOT_READ
    return ZoneReading(*fields)


def _cls_field(text: str) -> str | None:
    cls = _clean(text).lower()
    return cls if cls in CLASSES else None


def _band_field(text: str) -> str | None:
    band = _clean("".join(text.split())).lower()
    if band and not band.endswith("m"):
        band += "m"
    return band if band in BANDS else None


def _distance_field(text: str) -> float | None:
    dist = _DISTANCE.fullmatch(_clean(text))
    if dist is None:
        return None
    distance = float(dist.group(1))
    return distance if math.isfinite(distance) and distance >= 0 else None


def _wedge_field(text: str) -> str | None:
    wedge = _clean(text).lower()
    return wedge if wedge in WEDGES else None


_FIELD_READERS = (_cls_field, _band_field, _distance_field, _wedge_field)
"""The four fields of an occupied zone value, in order; each gives its reading or None."""


def _zone_part(text: str) -> ZoneReading | None | object:
    """zone_value of one part of an alternatives value (None is `empty`, a reading)."""
    value = _clean(text)
    return None if value.lower() == "empty" else _tolerant_zone_value(value)


def _zone_alternatives(raw: str) -> bool:
    """A zone value naming alternatives: two values of the scan grammar joined by `or` or `/`
    (`empty or vehicle | 10-20m | 14.2m | none`), or a value of four fields each read or naming
    alternatives of its own kind, one at least (`vehicle or cyclist | 10-20m | 14.2m | none`,
    `vehicle | 10-20m | 14m/15m | none`). Asked only of a value that is not read."""
    if _ALT_HINT_FIELD.search(raw) is None:
        return False
    if _alternatives(raw, _zone_part, NOT_READ):
        return True
    parts = _clean(raw).split("|")
    if len(parts) != 4:
        return False
    named = 0
    for read, part in zip(_FIELD_READERS, parts, strict=True):
        if _alternatives(part, read, None):
            named += 1
        elif read(part) is None:
            return False
    return named > 0


def zone_lines(text: str) -> list[tuple[str, str, ZoneReading | None | object]]:
    """Every zone line of a text in order: (zone, raw line, zone_value of it)."""
    return [(m.group(1).upper(), m.group(0), zone_value(m.group(2))) for m in _ZONE_LINE.finditer(_lf(text))]


def parse_scan(text: str) -> ScanReading:
    """Read every zone line of a text (scan, verify, or a Q2 answer); the last matching
    line of a zone wins: a line naming alternatives leaves the zone unread (until a later
    readable line), a line that is not the grammar is skipped."""
    zones: dict[str, ZoneReading | None] = {}
    invalid: set[str] = set()
    for zone, raw in _ZONE_LINE.findall(_lf(text)):  # zone_lines without the raw lines
        value = zone_value(raw)
        zone = zone.upper()
        if value is NOT_READ:
            invalid.add(zone)
            if zone in zones and _zone_alternatives(raw):
                del zones[zone]
        else:
            zones[zone] = value
    return ScanReading(zones, frozenset(invalid))


# --- alternatives (SPEC section 10, v1.2) ----------------------------------------------------

# The connectors of alternatives: the word `or`, a slash that is not the one of `m/s`, and (in
# keyed lines, whose values have no fields) a bar. Linear: each alternative is a fixed string
# with a one-character look-around, and the spaces around `or` are taken by the parts' cleaning.
_ALT_SPLIT_KEY = re.compile(r"\bor\b|(?<![mM])/|/(?![sS])|\|", _FLAGS)
_ALT_SPLIT_FIELD = re.compile(r"\bor\b|(?<![mM])/|/(?![sS])", _FLAGS)
_ALT_HINT_KEY = re.compile(r"\bor\b|/|\|", _FLAGS)
_ALT_HINT_FIELD = re.compile(r"\bor\b|/", _FLAGS)
"""Cheap necessary conditions: no connector, no alternatives."""
_EITHER = re.compile(r"[ \t(\[`*_]*either[ \t]+", _FLAGS)


def _alternatives(value: str, read: Callable[[str], object], unread: object) -> bool:
    """True when `value` names alternatives: its parts, split at the connectors (`or`, `/`
    outside `m/s`, and `|` where the reader takes no fields), after an optional `either` and
    with parentheses and brackets around each part removed, give two or more distinct
    readings (`BRAKE or EMERGENCY_BRAKE`, `F/FL`, `either 2.0 s or 3.0 s`, `BRAKE (or
    EMERGENCY_BRAKE)`). `unread` is what `read` returns for a part that is not the grammar."""
    split = _ALT_SPLIT_FIELD if read in _FIELD_READERS or read is _zone_part else _ALT_SPLIT_KEY
    either = _EITHER.match(value)
    if either is not None:
        value = value[either.end() :]
    readings = set()
    for part in split.split(value):
        part = part.strip(" \t()[]")
        if part:
            reading = read(part)
            if reading is not unread:
                readings.add(reading)
    return len(readings) >= 2


# --- keyed answer lines ------------------------------------------------------------------


_CLOSER_ZONE = re.compile(rf"({_ZONE_ALT})", _FLAGS)


def _closer_zone(value: str) -> str | None:
    """The zone a `closer:` value starts with (`closer: F, the car` reads F), followed by the
    end or by a character that is no letter, digit or `_` of any script."""
    value = _clean(value)
    match = _CLOSER_ZONE.match(value)
    if match is None:
        return None
    after = value[match.end() : match.end() + 1]
    if after and (after.isalnum() or after == "_"):
        return None
    return match.group(1).upper()


def _closer_value(value: str) -> str | None:
    """_closer_zone, unless the value names alternatives (`closer: F or FL`): text after the
    zone is otherwise ignored, so a second zone must not be."""
    zone = _closer_zone(value)
    return None if zone is not None and _key_alternatives("closer", value) else zone


def _action_value(value: str) -> str | None:
    value = _clean(value)
    if _foreign(value):
        return None
    label = re.sub(r"[\s\-]+", "_", value.upper())
    return label if label in ACTIONS else None


def _ranking_value(value: str) -> tuple[str, ...] | None:
    value = _clean(value)
    if _foreign(value):  # `ﬂ`.upper() is `FL`
        return None
    if value.lower() in ("", "none"):
        return ()
    zones = tuple(_clean(part).upper() for part in value.split(">"))
    if any(z not in ZONES for z in zones) or len(set(zones)) != len(zones):
        return None
    return zones


def _speed_value(value: str) -> float | None:
    match = _SPEED.fullmatch(_clean(value))
    return float(match.group(1)) if match is not None else None


def _ttc_value(value: str) -> float | None:
    match = _TTC_VALUE.fullmatch(_clean(value))
    if match is None:
        return None
    if match.group(1) is not None:
        return math.inf
    ttc = float(match.group(2))
    return ttc if ttc >= 0 else None


_VALUE_READERS: dict[str, Callable[[str], object]] = {
    "closer": _closer_value,
    "action": _action_value,
    "ranking": _ranking_value,
    "closing_speed": _speed_value,
    "ttc": _ttc_value,
    "zone_then": _closer_value,  # a zone, read as the closer: value is
}
_PART_READERS: dict[str, Callable[[str], object]] = {
    **_VALUE_READERS,
    "closer": _closer_zone,
    "zone_then": _closer_zone,
}
"""What one part of an alternatives value reads as, per key."""


def names_alternatives(key: str, value: str) -> bool:
    """True when the raw value of a `key` line (a key of key_lines, or `zone` for a zone
    line) names alternatives (`BRAKE or EMERGENCY_BRAKE`, `F/FL`): such a line is not read,
    and as the last matching line of its key it leaves the key unread."""
    if key == "zone":
        return zone_value(value) is NOT_READ and _zone_alternatives(value)
    if key not in _ZONE_KEYS and _VALUE_READERS[key](value) is not None:
        return False
    return _key_alternatives(key, value)


_ZONE_KEYS = frozenset({"closer", "zone_then"})
"""Keys whose value is one zone: their reader ignores text after the zone, so a second zone
(`F or FL`) is checked for even when the value reads."""


def _key_alternatives(key: str, value: str) -> bool:
    """names_alternatives of a keyed value that its reader did not read (or a closer value)."""
    return _ALT_HINT_KEY.search(value) is not None and _alternatives(value, _PART_READERS[key], None)


class KeyLine(NamedTuple):
    """One `KEY: value` answer line: the raw line (as written) and its reading (None = not
    the grammar)."""

    line: str
    value: object


def key_lines(text: str, key: str) -> list[KeyLine]:
    """Every line of a text stating `key` (closer, action, ranking, closing_speed, ttc, zone_then), in
    order, each with its reading; the gate checks these, the parse_* functions take the last
    readable one."""
    read = _VALUE_READERS[key]
    return [KeyLine(m.group(0), read(m.group(1))) for m in _KEY_LINES[key].finditer(_lf(text))]


def _last_match(lf: str, key: str):
    """(reading, match) of the last readable `key` line of `lf` (text through _lf), unless a later
    line names alternatives; None then or when no line reads."""
    read = _VALUE_READERS[key]
    for m in reversed(list(_KEY_LINES[key].finditer(lf))):
        value = read(m.group(1))
        if value is not None:
            return value, m
        if _key_alternatives(key, m.group(1)):
            break
    return None


def _last_read(text: str, key: str):
    """The reading `locate` gives, without where it was read: the scorer's path, which never pays
    for mapping the line back to the text's offsets."""
    found = _last_match(_lf(text), key)
    return None if found is None else found[0]


def parse_closer(text: str) -> str | None:
    """Zone of the last `closer: ZONE` line (compare records), or None."""
    return _last_read(text, "closer")


def parse_action(text: str) -> str | None:
    """Label of the last readable `ACTION: LABEL` line (Q5, Q8); `emergency brake` and
    `Emergency-Brake` read as EMERGENCY_BRAKE. None when no line reads, or when a line naming
    alternatives (`ACTION: BRAKE or EMERGENCY_BRAKE`) follows the last readable one."""
    return _last_read(text, "action")


def parse_zone_then(text: str) -> str | None:
    """Zone of the last readable `ZONE_THEN: ZONE` line (T2 zone_history, SPEC section 14), read as
    a `closer:` zone is; None when unread or when the last line names alternatives (`L or FL`)."""
    return _last_read(text, "zone_then")


def parse_ranking(text: str) -> tuple[str, ...] | None:
    """Zones of the last readable `RANKING: Z1 > Z2 > ..` line (Q3), most threatening first.

    `RANKING:` or `RANKING: none` reads as the empty ranking (); a line with an unknown or
    repeated zone is not read."""
    return _last_read(text, "ranking")


class ApproachReading(NamedTuple):
    """Q1 answer lines: closing speed (m/s) and TTC (s, math.inf for `inf`); None = not read."""

    closing_speed_mps: float | None
    ttc_s: float | None

    @property
    def complete(self) -> bool:
        return self.closing_speed_mps is not None and self.ttc_s is not None


def parse_approach(text: str) -> ApproachReading:
    """Read the last readable `CLOSING_SPEED: x m/s` and `TTC: y s` (or `TTC: inf`) lines;
    a negative TTC is not read."""
    return ApproachReading(_last_read(text, "closing_speed"), _last_read(text, "ttc"))


# --- where each value was read ----------------------------------------------------------


class Located(NamedTuple):
    """A reading with where it was read: [start, end) of its line in the text (line end excluded)."""

    value: object
    start: int
    end: int


def locate(text: str, key: str) -> Located | None:
    """The reading parse_closer / parse_action / parse_ranking / parse_approach give for `key`
    (closer, action, ranking, closing_speed, ttc), with the line it was read from; None when
    the key is unread."""
    found = _last_match(_lf(text), key)
    return None if found is None else Located(found[0], *_origin(text, found[1].span()))


def locate_zones(text: str) -> dict[str, Located]:
    """parse_scan(text).zones with the line each zone was read from (the value None is `empty`)."""
    found: dict[str, Located] = {}
    for m in _ZONE_LINE.finditer(_lf(text)):
        zone, value = m.group(1).upper(), zone_value(m.group(2))
        if value is not NOT_READ:
            found[zone] = Located(value, *_origin(text, m.span()))
        elif zone in found and _zone_alternatives(m.group(2)):
            del found[zone]
    return found


def _origin(text: str, span: tuple[int, int]) -> tuple[int, int]:
    """A span of _lf(text) as the span of the same characters in the text (a CRLF is one
    character in _lf(text), a lone CR stays one)."""
    if "\r\n" not in text:
        return span
    crlf = [m.start() - k for k, m in enumerate(re.finditer("\r\n", text))]  # their places in _lf(text)
    return span[0] + bisect.bisect_left(crlf, span[0]), span[1] + bisect.bisect_left(crlf, span[1])
