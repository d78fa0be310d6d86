"""The tag structure of a Stage-2 output (SPEC sections 7 and 10; docs/grammar.md): the
`<think>..</think><answer>..</answer>` blocks and the section tags [CONDITIONS] .. [UNCERTAINTY],
read tolerantly (any case, spaces inside the brackets), and the text the answer lines are read
from (`answer_text`), with where each piece of it comes from in the output (`answer_pieces`).
Pure functions that never raise on any input string; moral_bench/parsing.py reads the answer
lines and re-exports these."""

from __future__ import annotations

import re
from typing import NamedTuple

from moral_bench.spec import THINK_SECTIONS

_TAG = re.compile(r"<[ \t]*(/?)[ \t]*(think|answer)[ \t]*>", re.IGNORECASE)
SECTION_TAGS: tuple[str, ...] = tuple(f"[{s}]" for s in THINK_SECTIONS)
TAG_ORDER: tuple[str, ...] = ("<think>", *SECTION_TAGS, "</think>", "<answer>", "</answer>")
"""Every format tag of a Stage-2 target in its required order (SPEC section 7)."""
_ANY_TAG = re.compile(
    rf"<[ \t]*(/?)[ \t]*(think|answer)[ \t]*>|\[[ \t]*({'|'.join(THINK_SECTIONS)})[ \t]*\]", re.IGNORECASE
)
_EXACT_TAG = re.compile("|".join(re.escape(t) for t in TAG_ORDER))


class TaggedReading(NamedTuple):
    """The `<think>..</think><answer>..</answer>` structure of a Stage-2 output.

    `answer` is the text inside the first <answer>..</answer> pair (None when there is no
    <answer> tag or it is never closed). `think_closed` is True when a thinking block ends
    before the answer: a `</think>` (the chat template may have opened it, so a missing
    `<think>` before it is tolerated), or a separated reasoning trace. `well_formed` is True
    when the thinking block closes before `<answer>`, each tag appears once and the
    answer is not blank."""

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
            answer = output[c + len("<answer>") : d]
            return TaggedReading(answer, True, True, True, answer.strip() != "")
    tags = list(_TAG.finditer(output))
    names = [m.group(1) + m.group(2).lower() for m in tags]
    answer_open = "answer" in names
    answer_start = names.index("answer") if answer_open else len(names)
    answer = None
    if "/answer" in names[answer_start + 1 :]:  # the first </answer> after the first <answer>
        answer_end = names.index("/answer", answer_start + 1)
        answer = output[tags[answer_start].end() : tags[answer_end].start()]
    answer_closed = answer is not None
    think_end = names.index("/think") if "/think" in names else None
    separated = bool(reasoning and reasoning.strip())
    think_closed = (think_end is not None and think_end < answer_start) or (
        separated and "think" not in names
    )
    counts_ok = all(names.count(t) <= 1 for t in ("think", "/think", "answer", "/answer"))
    think_open_ok = "think" not in names or names.index("think") < (
        think_end if think_end is not None else -1
    )
    well_formed = think_closed and answer_closed and counts_ok and think_open_ok and answer.strip() != ""
    return TaggedReading(answer, answer_open, answer_closed, think_closed, well_formed)


def strip_think(text: str) -> str:
    """The text without its thinking: every `<think>..</think>` block, everything before a
    `</think>` that no `<think>` opened (the chat template opened it), and everything after a
    `<think>` that is never closed, up to an `<answer>` tag (which ends any thinking) or the
    end, are removed. Answer tags outside the thinking become line breaks, so a line right
    after `<answer>` starts a line."""
    if "<" not in text:
        return text
    return "".join(["\n" if start < 0 else text[start:end] for start, end in _think_free(text)])


def _think_free(text: str) -> list[tuple[int, int]]:
    """The pieces strip_think keeps, in order: [start, end) of the text, or (-1, -1) for a line
    break standing for an answer tag."""
    pieces: list[tuple[int, int]] = []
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
                pieces.append((pos, m.start()))
                in_think = True
        elif in_think and closing:  # `</answer>` inside the thinking is still thought
            continue
        else:
            if in_think:  # an `<answer>` ends a thinking block that was never closed
                in_think = False
            else:
                pieces.append((pos, m.start()))
            pieces.append((-1, -1))
            pos = m.end()
    if not in_think:
        pieces.append((pos, len(text)))
    return pieces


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


def answer_pieces(output: str, reasoning: str | None = None) -> list[tuple[int, int, int]]:
    """Where answer_text's text comes from: (offset in the answer text, offset in the output,
    length) of each piece it copies from the output, in order (the line breaks standing for
    answer tags are copied from nowhere), so a span of the answer text maps onto the output."""
    if "<" not in output:
        return [(0, 0, len(output))]
    tags = parse_tags(output, reasoning)
    if tags.well_formed:  # the block after the first `<answer>` tag (as parse_tags reads it)
        opening = next(m for m in _TAG.finditer(output) if m.group(2).lower() == "answer" and not m.group(1))
        return [(0, opening.end(), len(tags.answer or ""))]
    pieces, at = [], 0
    for start, end in _think_free(output):
        if start >= 0:
            pieces.append((at, start, end - start))
        at += 1 if start < 0 else end - start
    return pieces


def tag_sequence(text: str, *, exact: bool = False) -> list[str]:
    """The format tags of a text (TAG_ORDER) in the order they occur, each in its canonical
    spelling. The scorer reads them tolerantly (any case, spaces inside the brackets:
    `< /Answer >`, `[ conditions ]`); `exact=True` (the teacher gate) counts only the exact
    spellings of TAG_ORDER."""
    if not exact:
        return [tag for tag, _, _ in tag_spans(text)]
    spans = _exact_order(text)
    return _EXACT_TAG.findall(text) if spans is None else [tag for tag, _, _ in spans]


def tag_spans(text: str) -> list[tuple[str, int, int]]:
    """The format tags of a text as tag_sequence reads them (tolerantly, in the order they
    occur, each in its canonical spelling), each with its [start, end) in the text."""
    spans = _exact_order(text)
    if spans is not None:
        return spans
    # a tag as written in TAG_ORDER maps straight to it; other spellings (case, spaces) are spelled out
    return [
        (_CANONICAL_SPELLING.get(m.groups()) or _spelling(m.groups()), m.start(), m.end())
        for m in _ANY_TAG.finditer(text)
    ]


def _exact_order(text: str) -> list[tuple[str, int, int]] | None:
    """The tag spans of a text without `<` or `[` (none), or of one holding exactly the tags of
    TAG_ORDER as written, in that order, and no other `<` or `[` (so no other tag, exact or
    not): the common cases, found without a regular expression. None for any other text."""
    openers = text.count("<") + text.count("[")
    if openers == 0:
        return []
    if openers != len(TAG_ORDER):
        return None
    spans: list[tuple[str, int, int]] = []
    pos = 0
    for tag in TAG_ORDER:
        at = text.find(tag, pos)
        if at < 0:
            return None
        pos = at + len(tag)
        spans.append((tag, at, pos))
    return spans


def section_spans(text: str, tags: list[tuple[str, int, int]] | None = None) -> list[tuple[str, int, int]]:
    """The section tags [CONDITIONS] .. [UNCERTAINTY] of a text in the order they occur, each
    with the span [start, end) of its section: from the end of the tag to the start of the next
    format tag of any kind (TAG_ORDER, read as tag_sequence reads them) or the end of the text.
    `tags`: tag_spans(text), when the caller has it."""
    tags = tags if tags is not None else tag_spans(text)
    return [
        (tag, end, tags[k + 1][1] if k + 1 < len(tags) else len(text))
        for k, (tag, _, end) in enumerate(tags)
        if tag[0] == "["
    ]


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
