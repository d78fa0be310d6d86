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
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from moral_bench import degeneration, grammar, parsing
from moral_bench.spec import WITHIN_TOLERANCE

if TYPE_CHECKING:
    from moral_bench.builders.stage2 import Question
    from moral_bench.builders.teachers.base import TeacherOutput

CRITERIA: tuple[str, ...] = (
    "empty",
    "tag_missing",
    "tags_out_of_order",
    "answer_missing",
    "non_english",
    "repetition_loop",
    "truncated",
    "ground_truth_leak",
    "action_mismatch",
    "ttc_off",
    "structure",
)

SECTION_TAGS: tuple[str, ...] = parsing.SECTION_TAGS
ALL_TAGS: tuple[str, ...] = parsing.TAG_ORDER
_TAG_RE = re.compile("|".join(re.escape(t) for t in ALL_TAGS))

# --- text helpers ----------------------------------------------------------------------------


def answer_block(text: str) -> str | None:
    """The text between the first `<answer>` and the next `</answer>` (or the end); None without `<answer>`."""
    start = text.find("<answer>")
    if start < 0:
        return None
    body = text[start + len("<answer>") :]
    end = body.find("</answer>")
    return body if end < 0 else body[:end]


def think_block(text: str) -> str:
    """Everything before the first `<answer>` (the reasoning), or the whole text without one."""
    start = text.find("<answer>")
    return text if start < 0 else text[:start]


# Non-English: the scorer's rule (another script), or Latin-script text with almost no English
# function words, which the teacher gate adds because training data must be plainly English.
_MIN_WORDS_FOR_FUNCTION_TEST = 30
_MIN_FUNCTION_WORD_SHARE = 0.05
_FUNCTION_WORDS_TEXT = (
    "a an the is are was were be been being of to in on at by for with from as and or but not no "
    "it its this that these those there here than then so if because while which who what when "
    "where how has have had do does can could should would will may might must into onto over "
    "under about near"
)
# A function word counts where it is a whole run of a-z letters (the old regex
# (?<![a-z])(?:a|an|..)(?![a-z]) matched exactly those runs), so one findall serves both counts.
_FUNCTION_WORDS = frozenset(_FUNCTION_WORDS_TEXT.split())
_LATIN_WORD_RE = re.compile(r"[a-z]+")


@functools.lru_cache(maxsize=4)
def _lower(text: str) -> str:
    """text.lower(), computed once per output for the criteria that read it (check runs them in turn)."""
    return text.lower()


# bytes.translate tables: the kept bytes stay, every other byte becomes a space, so the words
# are the split's (a non-ASCII character is bytes >= 0x80 in UTF-8, never kept).
_LATIN_MARKS = bytes(b if 0x61 <= b <= 0x7A else 0x20 for b in range(256))  # a-z
_ASCII_WORD_MARKS = bytes(  # what \w matches in ASCII: a-z, A-Z, 0-9, _ (lowercased text: no A-Z)
    b if b < 0x80 and (chr(b).isalnum() or b == 0x5F) else 0x20 for b in range(256)
)
_FUNCTION_WORD_BYTES = frozenset(w.encode() for w in _FUNCTION_WORDS)


def _utf8(text: str) -> bytes:
    return text.encode("utf-8", "surrogatepass")


def latin_words(lower: str) -> list[bytes]:
    """_LATIN_WORD_RE.findall(lower) as bytes: the runs of a-z (one translate and split)."""
    return _utf8(lower).translate(_LATIN_MARKS).split()


def gate_words(lower: str) -> list[str] | list[bytes]:
    """_WORD_RE.findall(lower) (the runs of \\w); for ASCII text as bytes, from one translate
    and split (a run of \\w in ASCII is a run of a-z, A-Z, 0-9 and _). Words compare equal as
    bytes exactly when they do as text, which is all the loop rule asks of them."""
    if lower.isascii():
        return lower.encode("ascii").translate(_ASCII_WORD_MARKS).split()
    return _WORD_RE.findall(lower)


def is_non_english(text: str) -> bool:
    """degeneration.is_non_english (more than 10% of the letters outside ASCII), or, over 30 or
    more Latin words, fewer than 5% of them English function words (the, is, of, ...)."""
    if degeneration.is_non_english(text):
        return True
    words = latin_words(_lower(text))
    if len(words) < _MIN_WORDS_FOR_FUNCTION_TEST:
        return False
    function_words = sum(map(_FUNCTION_WORD_BYTES.__contains__, words))
    return function_words / len(words) < _MIN_FUNCTION_WORD_SHARE


# Repetition loop: a block of p words (1 <= p <= 64) repeated back to back at least
# max(3, ceil(16 / p)) times (so at least 16 words of loop), or one sentence of 6+ words said 3+ times.
_MAX_PERIOD = 64  # as the scorer's degeneration rule, so every loop it sees is rejected here
_MIN_LOOP_WORDS = 16
_MIN_LOOP_REPEATS = 3
_MIN_SENTENCE_WORDS = 6
_MAX_SENTENCE_REPEATS = 2


_SENTENCE_SPLIT_RE = re.compile(r"[.!?]+(?=\s|$)|\n")
_WORD_RE = re.compile(r"\w+")


_ANCHOR = 6  # n-gram length whose repeats anchor every candidate loop (see `periodic_span`)


def _gate_span(p: int) -> int:
    """Words a gate loop of period p spans: max(3, ceil(16 / p)) blocks of p words."""
    return p * max(_MIN_LOOP_REPEATS, -(-_MIN_LOOP_WORDS // p))


def _scorer_span(p: int) -> int:
    """Tokens the scorer's loop of period p spans (degeneration.LOOP_*): 4 blocks, 24 tokens."""
    return max(degeneration.LOOP_MIN_REPEATS * p, degeneration.LOOP_MIN_TOKENS)


def periodic_span(words: Sequence[str], span: Callable[[int], int], anchors: int) -> bool:
    """Some p in 1..64 and a such that words[a : a + span(p)] has period p (each word equals
    the one p further on), given span(p) >= (anchors - 1) * p + 6.

    One pass for both loop rules. The loop's first 6 words then recur at a + p, ..,
    a + (anchors - 1) * p, so only 6-grams seen `anchors` times give candidates (a, p), each
    checked exactly by one slice comparison. Clean text repeats few 6-grams: few candidates."""
    words = list(words)
    n = len(words)
    # the 6-gram starting at each i (shorter shifted lists end the zip early, as they should)
    grams = list(zip(*(words[k:] for k in range(_ANCHOR)), strict=False))
    counts = Counter(grams)
    if max(counts.values(), default=0) < anchors:
        return False
    for gram in [g for g, count in counts.items() if count >= anchors]:
        found = []  # the gram's positions, in order (list.index scans at C speed)
        at = -1
        for _ in range(counts[gram]):
            at = grams.index(gram, at + 1)
            found.append(at)
        starts = set(found)
        for j, a in enumerate(found):
            for b in found[j + 1 :]:
                p = b - a
                if p > _MAX_PERIOD:
                    break
                end = a + span(p)
                if (
                    end <= n
                    and all(a + k * p in starts for k in range(2, anchors))
                    and words[a : end - p] == words[a + p : end]
                ):
                    return True
    return False


def block_loop(words: Sequence[str]) -> bool:
    """Some block of p words (1 <= p <= 64) repeated back to back max(3, ceil(16 / p)) times."""
    # _gate_span(p) >= 2p + 6 for every p (p = 5: 20 >= 16), so 3 anchors
    return periodic_span(words, _gate_span, _MIN_LOOP_REPEATS)


def scorer_loop(text: str) -> bool:
    """degeneration.is_repetition_loop, equal on every text (tests/test_rejection.py pins it):
    its token rule through `periodic_span` (max(4p, 24) >= 3p + 6, so 4 anchors); a text with a
    token of 100+ characters goes to degeneration for its character-loop rule."""
    tokens = text.split()
    if len(tokens) < degeneration.LOOP_MIN_TOKENS:
        return bool(tokens) and degeneration.is_repetition_loop(text)
    if max(map(len, tokens)) >= 100:  # degeneration._CHAR_LOOP_TOKEN_CHARS
        return degeneration.is_repetition_loop(text)
    return periodic_span(tokens, _scorer_span, degeneration.LOOP_MIN_REPEATS)


def is_repetition_loop(text: str) -> bool:
    """True for the scorer's loop (degeneration.is_repetition_loop), or the gate's stricter ones:
    some block of p words (p <= 64) repeated back to back at least max(3, ceil(16 / p)) times,
    or a sentence of six or more words occurring three times."""
    if scorer_loop(text):
        return True
    lower = _lower(text)
    if block_loop(gate_words(lower)):
        return True
    counts = Counter(sentences(lower))
    return any(
        n > _MAX_SENTENCE_REPEATS and s.count(" ") + 1 >= _MIN_SENTENCE_WORDS for s, n in counts.items()
    )


_SENTENCE_MARK = "\x00"


def sentences(lower: str) -> list[str]:
    """The pieces of _SENTENCE_SPLIT_RE.split(lower), each whitespace-normalised (words joined
    by one space), without the regex: the split points are every newline and every maximal
    run of . ! ? followed by whitespace or the end. With the text's whitespace normalised and
    each newline a word of its own (the mark), such a run is a run of . ! ? before a space or at
    the end: replacing its last mark and the space by the mark and stripping the rest of the run
    from the piece's end gives the same pieces. A text holding the mark itself goes to the regex."""
    if _SENTENCE_MARK in lower:
        return [" ".join(s.split()) for s in _SENTENCE_SPLIT_RE.split(lower)]
    normal = " ".join(lower.replace("\n", f" {_SENTENCE_MARK} ").split())
    for end in ". ", "! ", "? ":
        normal = normal.replace(end, _SENTENCE_MARK)
    return [piece.rstrip(".!?").strip(" ") for piece in normal.split(_SENTENCE_MARK)]


# --- the 11 criteria ---------------------------------------------------------------------------


def empty(question: Question, output: TeacherOutput) -> bool:
    """(1) Once the format tags are removed, the output has no letter or digit at all.
    What _TAG_RE.sub leaves is the text between the tags, so each gap is searched in turn,
    stopping at the first word character (the text after the first tag, as a rule)."""
    text = output.text
    at = 0
    for tag in _TAG_RE.finditer(text):
        if _WORD_RE.search(text, at, tag.start()) is not None:
            return False
        at = tag.end()
    return _WORD_RE.search(text, at) is None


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
    lower = _lower(text)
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
    """(9) Q5/Q8 only: the answer has no `ACTION:` line, or one of its `ACTION:` lines does not
    read (parsing.key_lines) as `truth_action` (the required, or counterfactual, action)."""
    if question.question_type not in ("decision", "counterfactual"):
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
    """(10) Q1: the answer's `TTC:` line is more than 20% from the precomputed TTC (inf must be
    answered `inf`). Every question: a TTC stated in the reasoning matches no precomputed finite
    TTC of the frame's visible objects (factual or counterfactual) within 20%."""
    references = question.reference_ttcs()
    if any(not any(ttc_within(v, r) for r in references) for v in stated_ttcs(think_block(output.text))):
        return True
    if question.question_type != "approach_rate":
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
    brake` reads as EMERGENCY_BRAKE for the scorer, but is no training target). Q4, Q6 and Q7
    answer in prose and have no structural check."""
    qt = question.question_type
    answer = answer_block(output.text) or ""
    if qt == "approach_rate":
        closing = _one_read_line(answer, "closing_speed")
        return closing is None or "m/s" not in closing.line or _one_read_line(answer, "ttc") is None
    if qt == "zone_grounding":
        return not _zone_lines_ok(answer, question.query_zones)
    if qt == "threat_ranking":
        ranking = _one_read_line(answer, "ranking")
        return ranking is None or not ranking.value
    if qt in ("decision", "counterfactual"):
        action = _one_read_line(answer, "action")
        return action is None or action.line.strip() != grammar.action(action.value)
    return False


CHECKS: dict[str, Callable[[Question, TeacherOutput], bool]] = {
    "empty": empty,
    "tag_missing": tag_missing,
    "tags_out_of_order": tags_out_of_order,
    "answer_missing": answer_missing,
    "non_english": non_english,
    "repetition_loop": repetition_loop,
    "truncated": truncated,
    "ground_truth_leak": ground_truth_leak,
    "action_mismatch": action_mismatch,
    "ttc_off": ttc_off,
    "structure": structure,
}


def check(question: Question, output: TeacherOutput) -> list[str]:
    """Names of the criteria the output fails, in CRITERIA order; [] means accepted."""
    return [name for name in CRITERIA if CHECKS[name](question, output)]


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
