"""The 11 hard rejection criteria of SPEC section 7 for Stage-2 teacher outputs.

Each criterion is its own function `criterion(question, output) -> bool`, True when the
output FAILS it. `check` runs all of them and returns the names of the failed ones (empty
list = accepted); `RejectionReport` counts them. The exact rules are written in
docs/records.md ("Rejection criteria"); the docstrings below are the short form.

One grammar for scorer and gate: the answer lines are read with moral_bench/parsing.py
(key_lines, zone_lines), the tags with parsing.tag_sequence / tags_out_of_order, the text
rules start from moral_bench/degeneration.py. On top the gate is stricter, because a
training target must teach the grammar exactly: tags spelled exactly, each answer line
stated once, `ACTION:` written as moral_bench.grammar writes it, every stated action right,
and stricter non-English and repetition rules (docs/records.md, docs/spec-decisions.md).
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from moral_bench import degeneration, grammar, parsing
from moral_bench.builders.teachers.text_rules import (
    WORD_RE,
    answer_block,
    is_non_english,
    is_repetition_loop,
    lowercase,
    think_block,
)
from moral_bench.spec import WITHIN_TOLERANCE

if TYPE_CHECKING:
    from moral_bench.builders.stage2 import Question
    from moral_bench.builders.teachers.base import TeacherOutput

ACTION_TYPES = ("decision", "counterfactual", "decision_confirmed")
"""The question types whose answer is an `ACTION:` line checked against truth_action."""
APPROACH_TYPES = ("approach_rate", "track_closing")
"""The question types whose answer is the `CLOSING_SPEED:` and `TTC:` lines."""

SECTION_TAGS: tuple[str, ...] = parsing.SECTION_TAGS
ALL_TAGS: tuple[str, ...] = parsing.TAG_ORDER
_TAG_RE = re.compile("|".join(re.escape(t) for t in ALL_TAGS))

# --- the 11 criteria ---------------------------------------------------------------------------


def empty(question: Question, output: TeacherOutput) -> bool:
    """(1) Once the format tags are removed, the output has no letter or digit at all.
    What _TAG_RE.sub leaves is the text between the tags, so each gap is searched in turn,
    stopping at the first word character (the text after the first tag, as a rule)."""
    text = output.text
    at = 0
    for tag in _TAG_RE.finditer(text):
        if WORD_RE.search(text, at, tag.start()) is not None:
            return False
        at = tag.end()
    return WORD_RE.search(text, at) is None


@functools.lru_cache(maxsize=4)
def _exact_tags(text: str) -> list[str]:
    """parsing.tag_sequence(text, exact=True), read once per output for criteria 2 and 3
    (neither changes the list)."""
    return parsing.tag_sequence(text, exact=True)


def tag_missing(question: Question, output: TeacherOutput) -> bool:
    """(2) `<think>` or one of the five section tags [CONDITIONS] .. [UNCERTAINTY] is absent
    (exact spelling; the scorer's tags_missing rule reads them in any case), or a section is
    there in name only: the scorer's sections_empty rule (a section without a letter or digit),
    so no accepted target is degenerate by that rule."""
    sequence = _exact_tags(output.text)
    return (
        "<think>" not in sequence
        or bool(parsing.tags_missing(sequence))
        or degeneration.sections_empty(output.text)
    )


def tags_out_of_order(question: Question, output: TeacherOutput) -> bool:
    """(3) The tags present, in the order they occur, are not the canonical sequence
    <think> [CONDITIONS] .. [UNCERTAINTY] </think> <answer> </answer> restricted to them,
    each once (parsing.tags_out_of_order, the scorer's rule, over the exact spellings)."""
    return parsing.tags_out_of_order(_exact_tags(output.text))


def answer_missing(question: Question, output: TeacherOutput) -> bool:
    """(4) No `<answer>`, or nothing but whitespace inside it."""
    answer = answer_block(output.text)
    return answer is None or not answer.strip()


def non_english(question: Question, output: TeacherOutput) -> bool:
    """(5) `is_non_english` over the whole output."""
    return is_non_english(output.text)


def repetition_loop(question: Question, output: TeacherOutput) -> bool:
    """(6) `is_repetition_loop` over the whole output."""
    return is_repetition_loop(output.text)


def truncated(question: Question, output: TeacherOutput) -> bool:
    """(7) finish_reason is `length`, or a `<think>` / `<answer>` is not closed after it."""
    if output.finish_reason == "length":
        return True
    text = output.text
    for opening, closing in (("<think>", "</think>"), ("<answer>", "</answer>")):
        start = text.find(opening)
        if start >= 0 and text.find(closing, start) < 0:
            return True
    return False


_HEX_TOKEN_RE = re.compile(r"(?<![0-9a-fA-F])[0-9a-fA-F]{32}(?![0-9a-fA-F])")
_LEAK_WORDS_RE = re.compile(r"\bground[\s_-]*truth\b|\bannotat(?:ion|ions|ed|or|ors)\b", re.IGNORECASE)
_NUMBER = r"(?<![\w.])(\d+(?:\.\d+)?)"
_SPEED_RE = re.compile(_NUMBER + r"\s*(?:m/s|mps|metres per second|meters per second)", re.IGNORECASE)
_DISTANCE_RE = re.compile(_NUMBER + r"\s*(?:m|metres|meters|metre|meter)(?![\w/])", re.IGNORECASE)
_ANY_NUMBER_RE = re.compile(r"\d+(?:\.\d+)?")
LEAK_MATCH_M = 0.05
"""A stated value within this of an exact truth value matches it (SPEC: 'to <= 0.05')."""


def _precise(literal: str) -> bool:
    """Written with decimals and off the 0.5 grid: more precise than the image or radar shows.
    Whole numbers and halves (14 m, 14.5 m, 4.0 m/s) are the coarse readings teachers may give."""
    return "." in literal and (float(literal) * 2) % 1 != 0


def _near(value: float, references: Iterable[float]) -> bool:
    return any(abs(value - r) <= LEAK_MATCH_M + 1e-9 for r in references)


def leaked_values(question: Question, text: str) -> list[str]:
    """Distance and speed literals of `text` that leak an exact truth value: more precise than
    the 0.5 grid (see `_precise`), within 0.05 of an exact object distance (for `m`) or of an
    exact object speed or closing speed (for `m/s`, sign ignored), and not within 0.05 of a
    number the student is given or can derive from it (telemetry, counterfactual speed,
    braking distances)."""
    starts = _precise_starts(text)
    if starts == []:
        return []
    out = []
    allowed = None  # computed at the first precise literal near a truth value
    references = {_DISTANCE_RE: question.exact_distances, _SPEED_RE: question.exact_speeds}
    for regex, values in references.items():
        truth = None
        matches = regex.finditer(text) if starts is None else (regex.match(text, at) for at in starts)
        for match in matches:
            if match is None:
                continue
            literal = match.group(1)
            value = float(literal)
            if not _precise(literal):
                continue
            truth = values() if truth is None else truth
            if not _near(value, truth):
                continue
            allowed = question.input_numbers() if allowed is None else allowed
            if not _near(value, allowed):
                out.append(match.group(0))
    return out


# ASCII digits as "0", everything else as itself: a decimal literal holds "0.0"
_DIGIT_MARKS = bytes(0x30 if 0x30 <= b <= 0x39 else b for b in range(256))


def _precise_starts(text: str) -> list[int] | None:
    """Where the matches of the two `_NUMBER`-led regexes whose number (group 1) is `_precise`
    can start, in order: at least every such start (the caller matches there); None for
    non-ASCII text (Unicode digits), which the caller reads with finditer.

    A match starts where its number does (`_NUMBER`: digits not after a word character or a
    dot), and a number with decimals holds a digit, a dot and a digit: in ASCII text only the
    starts of the digit runs just before each "d.d" can begin one, and there group 1 can only
    be the run, the dot and the digits after it (a shorter number is followed by a digit or a
    dot, never by a unit), so a start whose literal is not precise is left out. `match` at a
    start reads the look-behind as finditer does, and matches never overlap a later start (a
    match ends in its unit's letters), so the starts kept give finditer's precise matches."""
    if not text.isascii():
        return None
    marked = text.encode("ascii").translate(_DIGIT_MARKS)
    starts = []
    last = -1
    dot = marked.find(b"0.0")  # the digit before a dot, then a digit
    while dot >= 0:
        start = dot
        while start > 0 and marked[start - 1] == 0x30:  # back to the first digit of the run
            start -= 1
        end = dot + 2
        while end < len(marked) and marked[end] == 0x30:  # on to the last digit after the dot
            end += 1
        if start > last:
            last = start
            if _precise(text[start:end]):
                starts.append(start)
        dot = marked.find(b"0.0", dot + 1)
    return starts


# bytes.translate marks hex digits "h" and every other byte " " (a non-ASCII character is
# bytes >= 0x80 in UTF-8, never a hex digit), so the maximal hex runs are the split's words.
_HEX_MARKS = bytes(ord("h") if chr(b) in "0123456789abcdefABCDEF" else ord(" ") for b in range(256))


def has_hex_token(text: str) -> bool:
    """A run of exactly 32 hex digits with no hex digit either side (_HEX_TOKEN_RE.search)."""
    marked = text.encode("utf-8", "surrogatepass").translate(_HEX_MARKS)
    return b"h" * 32 in marked and any(len(run) == 32 for run in marked.split())


def has_leak_words(text: str) -> bool:
    """_LEAK_WORDS_RE.search, run only on texts holding `ground` or `annotat` in any case: the
    regex's case-blind letters (no i or s in those stems) match only their ASCII forms."""
    lower = lowercase(text)
    return ("ground" in lower or "annotat" in lower) and _LEAK_WORDS_RE.search(text) is not None


def ground_truth_leak(question: Question, output: TeacherOutput) -> bool:
    """(8) A 32-hex token or one of the frame's own sample/annotation tokens, the words
    `ground truth` / `annotation(s)` / `annotated`, or a leaked value (`leaked_values`)."""
    text = output.text
    if has_hex_token(text) or has_leak_words(text):
        return True
    if any(tok and len(tok) >= 8 and tok in text for tok in question.tokens()):
        return True
    return bool(leaked_values(question, text))


def action_mismatch(question: Question, output: TeacherOutput) -> bool:
    """(9) Q5/Q8/T3 only: the answer has no `ACTION:` line, or one of its `ACTION:` lines does not
    read (parsing.key_lines) as `truth_action` (the required, counterfactual or confirmed action)."""
    if question.question_type not in ACTION_TYPES:
        return False
    lines = parsing.key_lines(answer_block(output.text) or "", "action")
    return not lines or any(line.value != question.truth_action for line in lines)


_TTC_MENTION_RE = re.compile(
    r"(?:\bTTC\b|time[\s-]+to[\s-]+collision)([^0-9\n.;]{0,24}?)(\d+(?:\.\d+)?)\s*(?:s|sec|secs|seconds)\b",
    re.IGNORECASE,
)
# A number after these words is a threshold ("TTC under 1.5 s"), not a stated TTC.
_THRESHOLD_WORDS_RE = re.compile(
    r"[<>]|\b(?:below|under|above|over|less|more|threshold|limit|exceed|exceeds|within)\b", re.IGNORECASE
)
TTC_ABS_TOLERANCE_S = 0.05
"""Rounding allowance: half of the 0.1 s unit the answer grammar writes TTCs in."""


def ttc_within(stated: float, truth: float) -> bool:
    """Within 20% of the truth, or within the 0.05 s rounding of a one-decimal TTC."""
    return abs(stated - truth) <= max(WITHIN_TOLERANCE * truth, TTC_ABS_TOLERANCE_S) + 1e-9


def stated_ttcs(text: str) -> list[float]:
    """TTC values stated in prose (`TTC of 2.3 s`, `time to collision near 4 s`); thresholds skipped."""
    return [float(m.group(2)) for m in _ttc_mentions(text) if not _THRESHOLD_WORDS_RE.search(m.group(1))]


def _ttc_mentions(text: str) -> Iterable[re.Match]:
    """_TTC_MENTION_RE.finditer(text). A mention starts with `TTC` or `time` in any case, so in
    ASCII text (where the case-blind letters match only their ASCII pairs) the regex is tried
    only where the lowercased text holds one of them, in order, each after the last match as
    finditer goes on (`match` at a position reads the \\b before it as finditer does)."""
    if not text.isascii():
        yield from _TTC_MENTION_RE.finditer(text)
        return
    lower = text.lower()
    starts = []
    for word in ("ttc", "time"):
        at = lower.find(word)
        while at >= 0:
            starts.append(at)
            at = lower.find(word, at + 1)
    end = 0
    for start in sorted(starts):
        if start >= end:
            match = _TTC_MENTION_RE.match(text, start)
            if match is not None:
                end = match.end()
                yield match


def ttc_off(question: Question, output: TeacherOutput) -> bool:
    """(10) Q1 and T1: the answer's `TTC:` line is more than 20% from the precomputed TTC (inf
    must be answered `inf`; T1's is the track TTC). Every question: a TTC stated in the reasoning
    matches no precomputed finite TTC of the frame's visible objects (factual or counterfactual;
    a temporal question's also the previous keyframe's and the asked track's) within 20%."""
    references = question.reference_ttcs()
    if any(not any(ttc_within(v, r) for r in references) for v in stated_ttcs(think_block(output.text))):
        return True
    if question.question_type not in APPROACH_TYPES:
        return False
    stated = [line.value for line in parsing.key_lines(answer_block(output.text) or "", "ttc")]
    truth = math.inf if question.truth_ttc_s is None else question.truth_ttc_s
    # an unreadable or missing line is a structure failure, not a wrong TTC
    return any(value is not None and not _ttc_agrees(value, truth) for value in stated)


def _ttc_agrees(stated: float, truth: float) -> bool:
    if math.isinf(truth) or math.isinf(stated):
        return math.isinf(truth) == math.isinf(stated)
    return ttc_within(stated, truth)


def _zone_lines_ok(answer: str, query_zones: Iterable[str]) -> bool:
    """Every zone line reads as the grammar, and the zones stated are the query zones, each once."""
    lines = parsing.zone_lines(answer)
    if any(value is parsing.NOT_READ for _, _, value in lines):
        return False
    return sorted(zone for zone, _, _ in lines) == sorted(query_zones)


def _one_read_line(answer: str, key: str) -> parsing.KeyLine | None:
    """The answer's single `key` line if there is exactly one and it reads, else None."""
    lines = parsing.key_lines(answer, key)
    return lines[0] if len(lines) == 1 and lines[0].value is not None else None


def structure(question: Question, output: TeacherOutput) -> bool:
    """(11) The answer lines of the question type, each read with the scorer's grammar
    (moral_bench/parsing.py) and stated exactly once: Q1 a `CLOSING_SPEED: x m/s` line (unit
    written) and a `TTC: y s` (or `TTC: inf`) line; Q2 one line per query zone and no other zone
    line; Q3 a `RANKING: Z1 > Z2 ..` line of distinct zones (at least one); Q5/Q8 an
    `ACTION: LABEL` line written as moral_bench.grammar.action writes it (`ACTION: emergency
    brake` reads as EMERGENCY_BRAKE for the scorer, but is no training target). The temporal
    types: T1 as Q1, T3 as Q5, T2 one `ZONE_THEN: Z` line written as moral_bench.grammar.zone_then
    writes it whose zone is the truth's (the zone is T2's whole answer, as the action is Q5's).
    Q4, Q6 and Q7 answer in prose and have no structural check."""
    qt = question.question_type
    answer = answer_block(output.text) or ""
    if qt == "zone_history":
        zone = _one_read_line(answer, "zone_then")
        return (
            zone is None
            or zone.line.strip() != grammar.zone_then(zone.value)
            or zone.value != question.truth_zone_then
        )
    if qt in APPROACH_TYPES:
        closing = _one_read_line(answer, "closing_speed")
        return closing is None or "m/s" not in closing.line or _one_read_line(answer, "ttc") is None
    if qt == "zone_grounding":
        return not _zone_lines_ok(answer, question.query_zones)
    if qt == "threat_ranking":
        ranking = _one_read_line(answer, "ranking")
        return ranking is None or not ranking.value
    if qt in ACTION_TYPES:
        action = _one_read_line(answer, "action")
        return action is None or action.line.strip() != grammar.action(action.value)
    return False


CHECKS: dict[str, Callable[[Question, TeacherOutput], bool]] = {
    criterion.__name__: criterion
    for criterion in (
        empty,
        tag_missing,
        tags_out_of_order,
        answer_missing,
        non_english,
        repetition_loop,
        truncated,
        ground_truth_leak,
        action_mismatch,
        ttc_off,
        structure,
    )
}
CRITERIA: tuple[str, ...] = tuple(CHECKS)


def check(question: Question, output: TeacherOutput) -> list[str]:
    """Names of the criteria the output fails, in CRITERIA order; [] means accepted."""
    return [name for name, criterion in CHECKS.items() if criterion(question, output)]


_MAX_EXAMPLES = 5


@dataclass
class RejectionReport:
    """Counts of failed criteria over a run (every criterion listed, zeros included).

    An output failing several criteria counts once under each; `rejected` counts outputs.
    `examples` keeps the first few rejected record ids per criterion.
    """

    total: int = 0
    accepted: int = 0
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CRITERIA, 0))
    by_question_type: dict[str, dict[str, int]] = field(default_factory=dict)
    examples: dict[str, list[str]] = field(default_factory=lambda: {c: [] for c in CRITERIA})

    @property
    def rejected(self) -> int:
        return self.total - self.accepted

    def add(self, question: Question, failures: list[str]) -> None:
        """Record one checked output and the criteria it failed."""
        self.total += 1
        per_type = self.by_question_type.setdefault(question.question_type, {"total": 0, "rejected": 0})
        per_type["total"] += 1
        if not failures:
            self.accepted += 1
            return
        per_type["rejected"] += 1
        for name in failures:
            self.counts[name] += 1
            if len(self.examples[name]) < _MAX_EXAMPLES:
                self.examples[name].append(question.id)

    def as_dict(self) -> dict:
        return {
            "total": self.total,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "criteria": dict(self.counts),
            "by_question_type": {k: dict(v) for k, v in sorted(self.by_question_type.items())},
            "examples": {k: list(v) for k, v in self.examples.items()},
        }
