"""Degeneration rules of SPEC section 10, each a named pure predicate (docs/metrics.md).

A Stage-2 output is degenerate when any rule fires; the scorer counts every rule
separately, so one output can count under several rules. Stage-1 outputs are checked
with the text rules only (they have no tags)."""

from __future__ import annotations

import re
from collections import Counter

import numpy as np

from moral_bench.parsing import (
    SECTION_TAGS,
    TAG_ORDER,
    TaggedReading,
    parse_tags,
    section_spans,
    tag_spans,
    tags_missing,
    tags_out_of_order,
)

TEXT_RULES: tuple[str, ...] = ("empty", "non_english", "repetition_loop")
RULES: tuple[str, ...] = (
    *TEXT_RULES,
    "missing_answer",
    "unclosed_answer",
    "unclosed_think",
    "tags_missing",
    "tags_out_of_order",
    "sections_empty",
)
"""Every rule, in the order results list them (docs/metrics.md)."""

NON_ENGLISH_MAX_FRACTION = 0.10
"""An output is non-English when more than 10% of its letters are not ASCII letters."""
LOOP_MIN_REPEATS = 4
LOOP_MIN_TOKENS = 24
LOOP_MAX_PERIOD = 64
"""A repetition loop: a run of whitespace-separated tokens that repeats with a period of at
most 64 tokens, at least 4 times in a row and over at least 24 tokens."""
_CHAR_LOOP_TOKEN_CHARS = 100
_CHAR_LOOP = re.compile(r"(.{1,20}?)\1{9,}", re.DOTALL)
"""A token of 100+ characters (no spaces, e.g. CJK or `hahaha..`) loops when a unit of at
most 20 characters repeats 10 times in a row."""
_CHAR_LOOP_SPAN = 20 * 10
# Long inputs are checked in overlapping windows, so time and memory stay linear. Every loop
# contains a minimal one (span <= LOOP_MIN_REPEATS x LOOP_MAX_PERIOD tokens, or 200
# characters) that lies wholly inside some window, since windows overlap by that much.
_WINDOW_TOKENS = 4096
_WINDOW_CHARS = 8192


def is_empty(text: str) -> bool:
    """Nothing but whitespace."""
    return not text.strip()


def is_non_english(text: str) -> bool:
    """More than NON_ENGLISH_MAX_FRACTION of the letters are outside ASCII a-z, A-Z."""
    if text.isascii():
        return False
    letters = [ch for ch in text if ch.isalpha()]
    foreign = sum(not ch.isascii() for ch in letters)
    return bool(letters) and foreign > NON_ENGLISH_MAX_FRACTION * len(letters)


def _periodic_run(ids: np.ndarray) -> bool:
    n = ids.size
    max_period = min(LOOP_MAX_PERIOD, n // LOOP_MIN_REPEATS)
    if max_period < 1:
        return False
    # eq[i, p - 1] is True when token i equals token i + p; a run of L such rows in column p
    # is a span of L + p tokens with period p.
    padded = np.concatenate([ids, np.full(max_period, -1, dtype=ids.dtype)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, max_period + 1)[:n]
    eq = windows[:, 1:] == windows[:, :1]
    framed = np.zeros((n + 2, max_period), dtype=bool)
    framed[1:-1] = eq
    flat = framed.T.ravel()  # column by column, each framed by False rows
    falses = np.flatnonzero(~flat)
    runs = np.diff(falses) - 1
    starts = falses[:-1]
    periods = starts // (n + 2) + 1
    span = runs + periods
    hit = (runs > 0) & (span >= LOOP_MIN_REPEATS * periods) & (span >= LOOP_MIN_TOKENS)
    return bool(hit.any())


def is_repetition_loop(text: str) -> bool:
    """A token sequence repeating with a short period (see LOOP_*), or a long token that
    repeats a short unit ten times."""
    tokens = text.split()
    if not tokens:
        return False
    if len(text) >= _CHAR_LOOP_TOKEN_CHARS and max(map(len, tokens)) >= _CHAR_LOOP_TOKEN_CHARS:
        for token in tokens:
            if len(token) >= _CHAR_LOOP_TOKEN_CHARS and any(
                _CHAR_LOOP.search(token, start, start + _WINDOW_CHARS)
                for start in range(0, len(token), _WINDOW_CHARS - _CHAR_LOOP_SPAN)
            ):
                return True
    if len(tokens) < LOOP_MIN_TOKENS:
        return False
    # A loop spanning S tokens with period p repeats S - p >= 3/4 S >= 18 tokens.
    if len(tokens) - len(set(tokens)) < LOOP_MIN_TOKENS * (LOOP_MIN_REPEATS - 1) // LOOP_MIN_REPEATS:
        return False
    # Cheap necessary conditions first: in a loop of period p >= 1 repeated LOOP_MIN_REPEATS
    # times over >= LOOP_MIN_TOKENS tokens, some token trigram occurs >= LOOP_MIN_REPEATS times,
    # so at least LOOP_MIN_REPEATS - 1 trigrams are repeats.
    trigrams = list(zip(tokens, tokens[1:], tokens[2:], strict=False))
    if len(trigrams) - len(set(trigrams)) < LOOP_MIN_REPEATS - 1:
        return False
    if Counter(trigrams).most_common(1)[0][1] < LOOP_MIN_REPEATS:
        return False
    vocab: dict[str, int] = {}
    ids = np.fromiter((vocab.setdefault(t, len(vocab)) for t in tokens), dtype=np.int64, count=len(tokens))
    step = _WINDOW_TOKENS - LOOP_MIN_REPEATS * LOOP_MAX_PERIOD
    return any(_periodic_run(ids[start : start + _WINDOW_TOKENS]) for start in range(0, ids.size, step))


_WORD = re.compile(r"[^\W_]")
"""A word is a run of letters or digits (of any script: str.isalnum), so a section holds a word
when it holds one letter or digit. Spaces, punctuation, emphasis, `_` and symbols are no word."""
_SECTION_TAGS = list(SECTION_TAGS)
_TAG_ORDER = list(TAG_ORDER)
_SECTION_INDEXES = range(_TAG_ORDER.index(SECTION_TAGS[0]), _TAG_ORDER.index(SECTION_TAGS[-1]) + 1)


def think_unclosed(sequence: list[str]) -> bool:
    """A `<think>` opened and never closed: the last `<think>` of a tag sequence
    (parsing.tag_sequence) has no `</think>` after it. A sequence without `<think>` (no
    thinking tag at all, or only the `</think>` of a think the chat template opened) is not."""
    if "<think>" not in sequence:
        return False
    last = len(sequence) - 1 - sequence[::-1].index("<think>")
    return "</think>" not in sequence[last + 1 :]


def sections_empty(output: str, reasoning: str | None = None) -> bool:
    """The five section tags each occur once and in order (over the reasoning trace, then the
    output), and one section holds no word (_WORD): its text, from its tag to the next format
    tag of TAG_ORDER or the end of its trace or output, has no letter or digit. Five bare tags
    are no reasoning. Missing or disordered section tags are tags_missing / tags_out_of_order,
    not this rule."""
    return _sections_empty(output, tag_spans(output), reasoning, tag_spans(reasoning) if reasoning else [])


def _sections_empty(output: str, output_tags: list, reasoning: str | None, reasoning_tags: list) -> bool:
    """sections_empty from the texts' tag_spans."""
    spans = [(reasoning, span) for span in section_spans(reasoning, reasoning_tags)] if reasoning_tags else []
    spans += [(output, span) for span in section_spans(output, output_tags)]
    if [tag for _, (tag, _, _) in spans] != _SECTION_TAGS:
        return False
    return any(_WORD.search(text, start, end) is None for text, (_, start, end) in spans)


def text_rules(output: str, reasoning: str | None = None) -> frozenset[str]:
    """The TEXT_RULES that fire: empty looks at the output; the others at output and reasoning."""
    fired = set()
    if is_empty(output):
        fired.add("empty")
    full = output if not reasoning else f"{reasoning}\n{output}"
    if is_non_english(full):
        fired.add("non_english")
    if is_repetition_loop(output) or (reasoning and is_repetition_loop(reasoning)):
        fired.add("repetition_loop")
    return frozenset(fired)


def stage2_rules(
    output: str, reasoning: str | None = None, tags: TaggedReading | None = None
) -> frozenset[str]:
    """Every rule of RULES that fires for a Stage-2 output (SPEC section 10; each rule is defined
    in docs/metrics.md). unclosed_think reads the output's own tags only: a separated reasoning
    trace is thinking the server saw end; the tag rules read the reasoning's tags, then the output's."""
    tags = tags if tags is not None else parse_tags(output, reasoning)
    fired = set(text_rules(output, reasoning))
    if not tags.has_answer_open or (tags.answer_closed and not (tags.answer or "").strip()):
        fired.add("missing_answer")
    if tags.has_answer_open and not tags.answer_closed:
        fired.add("unclosed_answer")
    output_tags = tag_spans(output)  # tag_sequence with positions, read once for four rules
    sequence = [tag for tag, _, _ in output_tags]
    if not reasoning and sequence == _TAG_ORDER:  # the common case: every tag once, in order
        for k in _SECTION_INDEXES:
            start, end = output_tags[k][2], output_tags[k + 1][1]
            # a section starts `[TAG] word` as a rule: one look at its second character first
            if (
                not (start + 1 < end and output[start + 1].isalnum())
                and _WORD.search(output, start, end) is None
            ):
                fired.add("sections_empty")
                break
        return frozenset(fired)
    if think_unclosed(sequence):  # the output's own tags: a separated trace ended its thinking
        fired.add("unclosed_think")
    reasoning_tags = tag_spans(reasoning) if reasoning else []
    if reasoning_tags:
        sequence = [tag for tag, _, _ in reasoning_tags] + sequence
    if tags_missing(sequence):
        fired.add("tags_missing")
    if tags_out_of_order(sequence):
        fired.add("tags_out_of_order")
    if _sections_empty(output, output_tags, reasoning, reasoning_tags):
        fired.add("sections_empty")
    return frozenset(fired)
