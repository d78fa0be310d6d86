"""Reading side of the answer grammar (SPEC sections 6, 7 and 10; docs/grammar.md).

Pure functions from raw model text to typed readings, shared by the scorer
(moral_bench/metrics/) and the teacher's rejection gate (builders/teachers/rejection.py,
which adds strictness of form on top). Tolerant of case, spacing, markdown emphasis, list
bullets and surrounding prose; strict on meaning: a line whose value is not the grammar is
not read. Where a key is stated on several readable lines, the last one wins (SPEC section
10, v1.1). Nothing here raises on any input string. moral_bench/grammar.py writes the grammar.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import NamedTuple

from moral_bench.spec import ACTIONS, BANDS, CLASSES, THINK_SECTIONS, WEDGES, ZONES

_ZONE_ALT = "FL|FR|RL|RR|F|L|B|R"  # two-letter zones first, so `FL` is not read as `F`
# List bullets, quote marks, markdown emphasis and list numbering (`1.`, `2)`) before a line.
# No two adjacent repeats may match the same character (no quadratic backtracking).
_BULLET = r"[ \t>*\-+•#]*(?:\d{1,2}[.)][ \t]+\**)?"
# A zone line: optional bullet/emphasis, optional word `zone`, the zone, a colon, the value.
_ZONE_LINE = re.compile(
    rf"^{_BULLET}(?:zone[ \t]+)?({_ZONE_ALT})[ \t*]*:(.*)$",
    re.IGNORECASE | re.MULTILINE,
)
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)"
_DISTANCE = re.compile(rf"({_NUMBER})[ \t]*(?:m|meters|metres)?", re.IGNORECASE)
_SPEED = re.compile(rf"({_NUMBER})(?:[ \t]*(?:m/s|mps))?", re.IGNORECASE)
_TTC_VALUE = re.compile(rf"(inf|infinite|infinity|∞)|({_NUMBER})(?:[ \t]*(?:s|sec|seconds))?", re.IGNORECASE)
_TRAILING = " \t\r`*.,;"
_LEADING = " \t\r`*"


def _clean(value: str) -> str:
    """A value without surrounding spaces, emphasis and trailing punctuation (`.5` keeps its point)."""
    return value.strip().lstrip(_LEADING).rstrip(_TRAILING)


def _key_line(key: str) -> re.Pattern:
    """`KEY: value` at the start of a line (after bullets/emphasis); group 1 is the raw value."""
    return re.compile(rf"^{_BULLET}{key}[ \t*]*:(.*)$", re.IGNORECASE | re.MULTILINE)


_KEY_LINES: dict[str, re.Pattern] = {
    "closer": _key_line("closer"),
    "action": _key_line("action"),
    "ranking": _key_line("ranking"),
    "closing_speed": _key_line("closing[ _]speed"),
    "ttc": _key_line("ttc"),
}
"""The answer-line keys besides zone lines (SPEC sections 6 and 7)."""

_CANONICAL_TAGS = ("<think>", "</think>", "<answer>", "</answer>")
_TAG = re.compile(r"<[ \t]*(/?)[ \t]*(think|answer)[ \t]*>", re.IGNORECASE)
SECTION_TAGS: tuple[str, ...] = tuple(f"[{s}]" for s in THINK_SECTIONS)
TAG_ORDER: tuple[str, ...] = ("<think>", *SECTION_TAGS, "</think>", "<answer>", "</answer>")
"""Every format tag of a Stage-2 target in its required order (SPEC section 7)."""
_ANY_TAG = re.compile(
    rf"<[ \t]*(/?)[ \t]*(think|answer)[ \t]*>|\[[ \t]*({'|'.join(THINK_SECTIONS)})[ \t]*\]", re.IGNORECASE
)
_EXACT_TAG = re.compile("|".join(re.escape(t) for t in TAG_ORDER))
_CLASSES = frozenset(CLASSES)
_BANDS = frozenset(BANDS)
_WEDGES = frozenset(WEDGES)
_ZONE_SET = frozenset(ZONES)
_ACTION_SET = frozenset(ACTIONS)


class ZoneReading(NamedTuple):
    """One occupied-zone scan line as read: `class | band | distance m | wedge`."""

    cls: str
    band: str
    distance_m: float
    wedge: str


class ScanReading(NamedTuple):
    """The zone lines found in a text.

    `zones` maps each zone with a readable line to the reading of its last readable line,
    or to None for `ZONE: empty`. A zone absent from `zones` was not stated, or none of its
    lines read as the grammar; `invalid` lists the zones that had at least one line that did
    not read as the grammar.
    """

    zones: dict[str, ZoneReading | None]
    invalid: frozenset[str]

    def complete(self, query: tuple[str, ...] | list[str] = ZONES) -> bool:
        """True if every queried zone was read."""
        return all(z in self.zones for z in query)


NOT_READ = object()
"""The reading of a line whose value is not the grammar (zone_lines)."""


_CANONICAL = re.compile(
    rf"({'|'.join(CLASSES)}) \| ({'|'.join(BANDS)}) \| (\d+\.\d)m \| ({'|'.join(WEDGES)})"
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
    if value.lower() == "empty":
        return None
    parts = value.split("|")
    if len(parts) != 4:
        return NOT_READ
    cls = _clean(parts[0]).lower()
    band = _clean("".join(parts[1].split())).lower()
    if band and not band.endswith("m"):
        band += "m"
    dist = _DISTANCE.fullmatch(_clean(parts[2]))
    wedge = _clean(parts[3]).lower()
    if cls not in _CLASSES or band not in _BANDS or dist is None or wedge not in _WEDGES:
        return NOT_READ
    distance = float(dist.group(1))
    if not math.isfinite(distance) or distance < 0:
        return NOT_READ
    return ZoneReading(cls, band, distance, wedge)


def zone_lines(text: str) -> list[tuple[str, str, ZoneReading | None | object]]:
    """Every zone line of a text in order: (zone, raw line, zone_value of it)."""
    return [(m.group(1).upper(), m.group(0), zone_value(m.group(2))) for m in _ZONE_LINE.finditer(text)]


def parse_scan(text: str) -> ScanReading:
    """Read every zone line of a text (scan, verify, or a Q2 answer); the last readable
    line of a zone wins."""
    zones: dict[str, ZoneReading | None] = {}
    invalid: set[str] = set()
    for zone, raw in _ZONE_LINE.findall(text):  # zone_lines without the raw lines
        value = zone_value(raw)
        if value is NOT_READ:
            invalid.add(zone.upper())
        else:
            zones[zone.upper()] = value
    return ScanReading(zones, frozenset(invalid))


# --- keyed answer lines ------------------------------------------------------------------


_CLOSER_ZONE = re.compile(rf"({_ZONE_ALT})\b", re.IGNORECASE)


def _closer_value(value: str) -> str | None:
    """The zone a `closer:` value starts with (`closer: F, the car` reads F)."""
    match = _CLOSER_ZONE.match(_clean(value))
    return match.group(1).upper() if match is not None else None


def _action_value(value: str) -> str | None:
    label = re.sub(r"[\s\-]+", "_", _clean(value).upper())
    return label if label in _ACTION_SET else None


def _ranking_value(value: str) -> tuple[str, ...] | None:
    value = _clean(value)
    if value.lower() in ("", "none"):
        return ()
    zones = tuple(_clean(part).upper() for part in value.split(">"))
    if any(z not in _ZONE_SET for z in zones) or len(set(zones)) != len(zones):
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
}


class KeyLine(NamedTuple):
    """One `KEY: value` answer line: the raw line (as written) and its reading (None = not
    the grammar)."""

    line: str
    value: object


def key_lines(text: str, key: str) -> list[KeyLine]:
    """Every line of a text stating `key` (closer, action, ranking, closing_speed, ttc), in
    order, each with its reading; the gate checks these, the parse_* functions take the last
    readable one."""
    read = _VALUE_READERS[key]
    return [KeyLine(m.group(0), read(m.group(1))) for m in _KEY_LINES[key].finditer(text)]


def _last_read(text: str, key: str):
    """The reading of the last readable `key` line (key_lines' values, last first, without the lines)."""
    read = _VALUE_READERS[key]
    for raw in reversed(_KEY_LINES[key].findall(text)):
        value = read(raw)
        if value is not None:
            return value
    return None


def parse_closer(text: str) -> str | None:
    """Zone of the last `closer: ZONE` line (compare records), or None."""
    return _last_read(text, "closer")


def parse_action(text: str) -> str | None:
    """Label of the last readable `ACTION: LABEL` line (Q5, Q8); `emergency brake` and
    `Emergency-Brake` read as EMERGENCY_BRAKE."""
    return _last_read(text, "action")


def parse_ranking(text: str) -> tuple[str, ...] | None:
    """Zones of the last readable `RANKING: Z1 > Z2 > ..` line (Q3), most threatening first.

    `RANKING:` or `RANKING: none` reads as the empty ranking (); a line with an unknown or
    repeated zone is not read.
    """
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


# --- tags ----------------------------------------------------------------------------------


class TaggedReading(NamedTuple):
    """The `<think>..</think><answer>..</answer>` structure of a Stage-2 output.

    `answer` is the text inside the first <answer>..</answer> pair (None when there is no
    <answer> tag or it is never closed). `think_closed` is True when a thinking block ends
    before the answer: a `</think>` (the chat template may have opened it, so a missing
    `<think>` before it is tolerated), or a separated reasoning trace. `well_formed` is True
    when the thinking block closes before `<answer>`, each tag appears once and the
    answer is not blank.
    """

    answer: str | None
    has_answer_open: bool
    answer_closed: bool
    think_closed: bool
    well_formed: bool


def parse_tags(output: str, reasoning: str | None = None) -> TaggedReading:
    """Read the tag structure of a Stage-2 output (reasoning: a separated thinking trace)."""
    if output.count("<") == 4:  # the common case: exactly the four tags, as grammar writes them
        a, b = output.find("<think>"), output.find("</think>")
        c, d = output.find("<answer>"), output.find("</answer>")
        if 0 <= a < b < c < d:
            answer = output[c + len(_CANONICAL_TAGS[2]) : d]
            return TaggedReading(answer, True, True, True, answer.strip() != "")
    tags = list(_TAG.finditer(output))
    names = [m.group(1) + m.group(2).lower() for m in tags]
    answer = None
    answer_open = "answer" in names
    answer_closed = False
    if answer_open:
        i = names.index("answer")
        rest = names[i + 1 :]
        if "/answer" in rest:
            j = i + 1 + rest.index("/answer")
            answer = output[tags[i].end() : tags[j].start()]
            answer_closed = True
    think_end = names.index("/think") if "/think" in names else None
    answer_start = names.index("answer") if answer_open else len(names)
    separated = bool(reasoning and reasoning.strip())
    think_closed = (think_end is not None and think_end < answer_start) or (
        separated and "think" not in names
    )
    counts_ok = all(names.count(t) <= 1 for t in ("think", "/think", "answer", "/answer"))
    think_open_ok = "think" not in names or names.index("think") < (
        think_end if think_end is not None else -1
    )
    well_formed = (
        think_closed
        and answer_closed
        and counts_ok
        and think_open_ok
        and answer is not None
        and answer.strip() != ""
    )
    return TaggedReading(answer, answer_open, answer_closed, think_closed, well_formed)


def strip_think(text: str) -> str:
    """The text without its thinking: every `<think>..</think>` block, everything before a
    `</think>` that no `<think>` opened (the chat template opened it), and everything after a
    `<think>` that is never closed, up to an `<answer>` tag (which ends any thinking) or the
    end, are removed. Answer tags outside the thinking become line breaks, so a line right
    after `<answer>` starts a line."""
    if "<" not in text:
        return text
    pieces: list[str] = []
    pos = 0
    in_think = False
    for m in _TAG.finditer(text):
        closing, name = m.group(1) == "/", m.group(2).lower()
        if name == "think":
            if in_think:
                if closing:
                    in_think = False
                    pos = m.end()
            elif closing:  # `</think>` with no opening: everything so far was thought
                pieces = []
                pos = m.end()
            else:
                pieces.append(text[pos : m.start()])
                in_think = True
        elif in_think and closing:  # `</answer>` inside the thinking is still thought
            continue
        else:
            if in_think:  # an `<answer>` ends a thinking block that was never closed
                in_think = False
            else:
                pieces.append(text[pos : m.start()])
            pieces.append("\n")
            pos = m.end()
    if not in_think:
        pieces.append(text[pos:])
    return "".join(pieces)


def answer_text(output: str, reasoning: str | None = None, tags: TaggedReading | None = None) -> str:
    """The text answer lines are read from (SPEC section 10, v1.1): the <answer> block of a
    well-formed output, else the whole output with its thinking removed (strip_think), so an
    action is read from a degenerate output too. A separated reasoning trace is never read."""
    if "<" not in output:  # no tag at all: not well formed, and nothing to strip
        return output
    tags = tags if tags is not None else parse_tags(output, reasoning)
    if tags.well_formed:
        return tags.answer or ""
    return strip_think(output)


def tag_sequence(text: str, *, exact: bool = False) -> list[str]:
    """The format tags of a text (TAG_ORDER) in the order they occur, each in its canonical
    spelling. The scorer reads them tolerantly (any case, spaces inside the brackets:
    `< /Answer >`, `[ conditions ]`); `exact=True` (the teacher gate) counts only the exact
    spellings of TAG_ORDER."""
    openers = text.count("<") + text.count("[")
    if openers == 0:
        return []
    if openers == len(TAG_ORDER):  # perhaps exactly the tags of TAG_ORDER, as written: find them
        pos = 0
        for tag in TAG_ORDER:
            pos = text.find(tag, pos)
            if pos < 0:
                break
            pos += len(tag)
        else:  # every `<` and `[` opens one of them, so there is no other tag, exact or not
            return list(TAG_ORDER)
    if exact:
        return _EXACT_TAG.findall(text)
    # findall's groups of a tag as written in TAG_ORDER map straight to it; other spellings
    # (case, spaces) are spelled out one by one
    return [_CANONICAL_SPELLING.get(g) or _spelling(g) for g in _ANY_TAG.findall(text)]


def _spelling(groups: tuple[str, str, str]) -> str:
    """The canonical spelling of one _ANY_TAG match from its groups (slash, tag name, section)."""
    slash, name, section = groups
    return f"[{section.upper()}]" if section else f"<{slash}{name.lower()}>"


_CANONICAL_SPELLING: dict[tuple[str, str, str], str] = {
    **{("", "", s): f"[{s}]" for s in THINK_SECTIONS},
    **{(slash, name, ""): f"<{slash}{name}>" for slash in ("", "/") for name in ("think", "answer")},
}


def tags_missing(sequence: list[str]) -> list[str]:
    """The section tags [CONDITIONS] .. [UNCERTAINTY] absent from a tag sequence."""
    if sequence == _TAG_ORDER_LIST:  # the common case: every tag once, in order
        return []
    present = set(sequence)
    return [t for t in SECTION_TAGS if t not in present]


def tags_out_of_order(sequence: list[str]) -> bool:
    """The tags present are not TAG_ORDER restricted to them, each once (a repeated tag is
    out of order; a missing one is not)."""
    if sequence == _TAG_ORDER_LIST:
        return False
    present = set(sequence)
    return sequence != [t for t in TAG_ORDER if t in present]


_TAG_ORDER_LIST = list(TAG_ORDER)
