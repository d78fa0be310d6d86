"""The text rules of the stage-2 rejection gate: answer and reasoning blocks, non-English text,
repetition loops and sentences. Stricter than the scorer's (moral_bench/degeneration.py), as a
training target must not teach a loop or another language (docs/records.md).
"""

from __future__ import annotations

import functools
import re
from collections import Counter
from collections.abc import Callable, Sequence

from moral_bench import degeneration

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
def lowercase(text: str) -> str:
    """text.lower(), computed once per output for the criteria that read it (check runs them in turn)."""
    return text.lower()


# bytes.translate tables: the kept bytes stay, every other byte becomes a space, so the words
# are the split's (a non-ASCII character is bytes >= 0x80 in UTF-8, never kept).
_LATIN_MARKS = bytes(b if 0x61 <= b <= 0x7A else 0x20 for b in range(256))  # a-z
_ASCII_WORD_MARKS = bytes(  # what \w matches in ASCII: a-z, A-Z, 0-9, _ (lowercased text: no A-Z)
    b if b < 0x80 and (chr(b).isalnum() or b == 0x5F) else 0x20 for b in range(256)
)
_FUNCTION_WORD_BYTES = frozenset(w.encode() for w in _FUNCTION_WORDS)


def latin_words(lower: str) -> list[bytes]:
    """_LATIN_WORD_RE.findall(lower) as bytes: the runs of a-z (one translate and split)."""
    return lower.encode("utf-8", "surrogatepass").translate(_LATIN_MARKS).split()


def gate_words(lower: str) -> list[str] | list[bytes]:
    """WORD_RE.findall(lower) (the runs of \\w); for ASCII text as bytes, from one translate
    and split (a run of \\w in ASCII is a run of a-z, A-Z, 0-9 and _). Words compare equal as
    bytes exactly when they do as text, which is all the loop rule asks of them."""
    if lower.isascii():
        return lower.encode("ascii").translate(_ASCII_WORD_MARKS).split()
    return WORD_RE.findall(lower)


def is_non_english(text: str) -> bool:
    """degeneration.is_non_english (more than 10% of the letters outside ASCII), or, over 30 or
    more Latin words, fewer than 5% of them English function words (the, is, of, ...)."""
    if degeneration.is_non_english(text):
        return True
    words = latin_words(lowercase(text))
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
WORD_RE = re.compile(r"\w+")


_ANCHOR = 6  # n-gram length whose repeats anchor every candidate loop (see `periodic_span`)


def _gate_span(p: int) -> int:
    """Words a gate loop of period p spans: max(3, ceil(16 / p)) blocks of p words."""
    return p * max(_MIN_LOOP_REPEATS, -(-_MIN_LOOP_WORDS // p))


def _scorer_span(p: int) -> int:
    """Tokens the scorer's loop of period p spans (degeneration.LOOP_*): 4 blocks, 24 tokens."""
    return max(degeneration.LOOP_MIN_REPEATS * p, degeneration.LOOP_MIN_TOKENS)


def periodic_span(words: Sequence[str], span: Callable[[int], int], anchors: int) -> bool:
    """Some p in 1..64 and a with words[a : a + span(p)] of period p, given span(p) >= (anchors - 1)
    * p + 6 (both loop rules): the loop's first 6 words recur `anchors` times, so only 6-grams seen
    that often give candidates, each checked by one slice comparison."""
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
    lower = lowercase(text)
    if block_loop(gate_words(lower)):
        return True
    counts = Counter(sentences(lower))
    return any(
        n > _MAX_SENTENCE_REPEATS and s.count(" ") + 1 >= _MIN_SENTENCE_WORDS for s, n in counts.items()
    )


_SENTENCE_MARK = "\x00"


def sentences(lower: str) -> list[str]:
    """The pieces of _SENTENCE_SPLIT_RE.split(lower), whitespace-normalised, without the regex:
    with each newline a word of its own (the mark), a run of . ! ? before a space or the end is
    replaced by the mark and stripped from the piece. A text holding the mark goes to the regex."""
    if _SENTENCE_MARK in lower:
        return [" ".join(s.split()) for s in _SENTENCE_SPLIT_RE.split(lower)]
    normal = " ".join(lower.replace("\n", f" {_SENTENCE_MARK} ").split())
    for end in ". ", "! ", "? ":
        normal = normal.replace(end, _SENTENCE_MARK)
    return [piece.rstrip(".!?").strip(" ") for piece in normal.split(_SENTENCE_MARK)]
