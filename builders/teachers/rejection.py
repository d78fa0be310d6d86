"""The 11 hard rejection criteria of SPEC section 7 for Stage-2 teacher outputs.

Each criterion `criterion(question, output) -> bool` is True when the output FAILS it; `check`
names the failed ones ([] = accepted), `RejectionReport` counts them. docs/records.md
("Rejection criteria") writes the exact rules. The scorer's grammar reads the answer
(moral_bench/parsing.py, degeneration.py), and the gate is stricter on top, because a training
target must teach the grammar exactly (docs/spec-decisions.md).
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

ALL_TAGS: tuple[str, ...] = parsing.TAG_ORDER
_TAG_RE = re.compile("|".join(re.escape(t) for t in ALL_TAGS))

# --- the 11 criteria ---------------------------------------------------------------------------


def empty(question: Question, output: TeacherOutput) -> bool:
    """(1) Once the format tags are removed, the output has no letter or digit at all (each gap
    between tags searched in turn, stopping at the first word character)."""
    text = output.text
    at = 0
    for tag in _TAG_RE.finditer(text):
        if WORD_RE.search(text, at, tag.start()) is not None:
            return False
        at = tag.end()
    return WORD_RE.search(text, at) is None


@functools.lru_cache(maxsize=4)
def _exact_tags(text: str) -> list[str]:
    """parsing.tag_sequence(text, exact=True), read once per output for criteria 2 and 3."""
    return parsing.tag_sequence(text, exact=True)


def tag_missing(question: Question, output: TeacherOutput) -> bool:
    """(2) `<think>` or one of the five section tags is absent (exact spelling), or a section is
    there in name only (the scorer's sections_empty rule)."""
    sequence = _exact_tags(output.text)
    return (
        "<think>" not in sequence
        or bool(parsing.tags_missing(sequence))
        or degeneration.sections_empty(output.text)
    )


def tags_out_of_order(question: Question, output: TeacherOutput) -> bool:
    """(3) The tags present are not the canonical sequence restricted to them, each once
    (parsing.tags_out_of_order, the scorer's rule, over the exact spellings)."""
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
LEAK_MATCH_M = 0.05
"""A stated value within this of an exact truth value matches it (SPEC: 'to <= 0.05')."""


def _precise(literal: str) -> bool:
    """Written with decimals and off the 0.5 grid: more precise than the image or radar shows.
    Whole numbers and halves (14 m, 14.5 m, 4.0 m/s) are the coarse readings teachers may give."""
    return "." in literal and (float(literal) * 2) % 1 != 0


def _near(value: float, references: Iterable[float]) -> bool:
    return any(abs(value - r) <= LEAK_MATCH_M + 1e-9 for r in references)


def leaked_values(question: Question, text: str) -> list[str]:
    """Distance and speed literals of `text` that leak an exact truth value: `_precise`, within
    0.05 of an exact object distance (`m`) or speed or closing speed (`m/s`, sign ignored), and
    not within 0.05 of a number the student is given or can derive (`input_numbers`)."""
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
            if match is None or not _precise(match.group(1)):
                continue
            value = float(match.group(1))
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
    """Where the matches of the two `_NUMBER`-led regexes with a `_precise` number can start, in
    order (the caller matches there, which gives finditer's precise matches); None for
    non-ASCII text (Unicode digits), which the caller reads with finditer. In ASCII text a
    number with decimals starts at the digit run before a "d.d", and its literal is that run,
    the dot and the digits after it."""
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
    """_TTC_MENTION_RE.finditer(text), in ASCII text tried only where the lowercased text holds
    `ttc` or `time` (where a mention must start), each after the last match as finditer goes on."""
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
    """(10) Q1 and T1: the answer's `TTC:` line is more than 20% from the precomputed (track) TTC
    (inf must be answered `inf`). Every question: a TTC stated in the reasoning is within 20% of
    none of the question's `reference_ttcs`."""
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


def _one_read_line(answer: str, key: str) -> parsing.KeyLine | None:
    """The answer's single `key` line if there is exactly one and it reads, else None."""
    lines = parsing.key_lines(answer, key)
    return lines[0] if len(lines) == 1 and lines[0].value is not None else None


def structure(question: Question, output: TeacherOutput) -> bool:
    """(11) The answer lines of the question type, read with the scorer's grammar and stated
    exactly once: Q1/T1 `CLOSING_SPEED: x m/s` (unit written) and `TTC: y s` (or `inf`); Q2 one
    line per query zone and no other; Q3 a `RANKING:` line of at least one zone; Q5/Q8/T3 an
    `ACTION:` line as moral_bench.grammar.action writes it; T2 one `ZONE_THEN:` line as
    grammar.zone_then writes it, of the truth's zone. Q4, Q6 and Q7 answer in prose: no check."""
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
    if qt == "zone_grounding":  # every zone line read, and the query zones each stated once
        lines = parsing.zone_lines(answer)
        unread = any(value is parsing.NOT_READ for _, _, value in lines)
        return unread or sorted(zone for zone, _, _ in lines) != sorted(question.query_zones)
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
    """Counts of failed criteria over a run (every criterion, zeros included): an output counts
    once under each criterion it fails, `rejected` counts outputs, `examples` keeps the first
    few rejected ids per criterion."""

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
