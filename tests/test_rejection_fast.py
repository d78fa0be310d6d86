"""The gate's one-pass loop detector and its one-findall non-English count, pinned against the
definitions they replace (the rejection checks were once a fifth of a build's CPU time)."""

from __future__ import annotations

import random
import re

from moral_bench import degeneration
from moral_bench.builders.teachers import rejection, text_rules


def test_scorer_loop_is_the_scorers_rule():
    """text_rules.scorer_loop == degeneration.is_repetition_loop, loops planted at every period."""
    rng = random.Random(16)
    hits = 0
    for trial in range(3000):
        # case-sensitive tokens with punctuation, and tokens without any word character
        vocab = [f"w{i}" for i in range(rng.choice([2, 3, 8, 30]))] + ["W0", "w0.", "-", "\u2014"]
        tokens = [rng.choice(vocab) for _ in range(rng.randint(0, 120))]
        if trial % 2 == 0:
            p = rng.randint(1, 70)
            tokens[rng.randint(0, len(tokens)) :] = [rng.choice(vocab) for _ in range(p)] * rng.randint(2, 6)
        text = " ".join(tokens)
        expected = degeneration.is_repetition_loop(text)
        hits += expected
        assert text_rules.scorer_loop(text) == expected, text
    assert 300 < hits < 2700  # both outcomes well represented


def test_scorer_loop_edges():
    assert text_rules.scorer_loop("go " * 24)  # period 1, 24 tokens
    assert not text_rules.scorer_loop("go " * 23)
    block = " ".join(f"t{i}" for i in range(64))
    assert text_rules.scorer_loop(" ".join([block] * 4))  # period 64, 4 repeats
    assert not text_rules.scorer_loop(" ".join([block] * 3))
    assert not text_rules.scorer_loop(" ".join([block + " t64"] * 4))  # period 65
    assert text_rules.scorer_loop("ab" * 80)  # one long token: degeneration's character rule
    assert not text_rules.scorer_loop("")


def test_block_loop_edges():
    """max(3, ceil(16 / p)) repeats: p = 5 needs 4 (20 words), p = 6 needs 3 (18 words)."""
    five = [f"v{i}" for i in range(5)]
    six = [f"v{i}" for i in range(6)]
    assert text_rules.block_loop(five * 4)
    assert not text_rules.block_loop(five * 3)
    assert text_rules.block_loop(["x"] + six * 3 + ["y"])
    assert not text_rules.block_loop(six * 2 + six[:5])


_FUNCTION_WORD_RE = re.compile(
    r"(?<![a-z])(?:" + "|".join(text_rules._FUNCTION_WORDS_TEXT.split()) + r")(?![a-z])"
)


def _non_english_by_regex(text: str) -> bool:
    """The rule as first written: two regexes over the lowercased text."""
    if degeneration.is_non_english(text):
        return True
    lower = text.lower()
    n_words = len(re.findall(r"[a-z]+", lower))
    return n_words >= 30 and len(_FUNCTION_WORD_RE.findall(lower)) / n_words < 0.05


def test_non_english_counts_whole_letter_runs():
    rng = random.Random(5)
    function_words = text_rules._FUNCTION_WORDS_TEXT.split()
    hits = 0
    for _ in range(3000):
        vocab = function_words[: rng.randint(1, len(function_words))]
        vocab += ["an", "thea", "Xthe", "the1", "the_x", "v\u00e9hicule", "\u212a", "\u0130s"]
        words = [
            rng.choice(vocab) + rng.choice(["", "", ".", "-", "\u00e9"]) for _ in range(rng.randint(0, 60))
        ]
        words += [rng.choice(["lorem", "ipsum", "dolor", "sit", "amet"]) for _ in range(rng.randint(0, 200))]
        rng.shuffle(words)
        text = rng.choice([" ", "", "\n"]).join(words)
        expected = _non_english_by_regex(text)
        hits += expected
        assert text_rules.is_non_english(text) == expected, text
    assert 100 < hits < 2900
    # 30 Latin words, 1 function word ("the1" holds the run "the"): 1/30 < 5%
    assert text_rules.is_non_english("the1 " + "lorem " * 29)
    # 2 of 30 ("the" twice): 6.7% >= 5%
    assert not text_rules.is_non_english("the the " + "lorem " * 28)


def test_hex_token_is_the_regex():
    """has_hex_token == _HEX_TOKEN_RE.search: hex runs of 30..34 digits among letters, non-ASCII
    characters and lone surrogates."""
    rng = random.Random(8)
    pieces = ["0123456789abcdefABCDEF", "ghxyz .-_", "\u00e9\u0660\uff10\ud800"]
    hits = 0
    for _ in range(4000):
        parts = []
        for _ in range(rng.randint(0, 6)):
            if rng.random() < 0.5:
                parts.append("".join(rng.choice(pieces[0]) for _ in range(rng.randint(30, 34))))
            else:
                parts.append("".join(rng.choice(rng.choice(pieces[1:])) for _ in range(rng.randint(0, 3))))
        text = "".join(parts)
        expected = rejection._HEX_TOKEN_RE.search(text) is not None
        hits += expected
        assert rejection.has_hex_token(text) == expected, repr(text)
    assert 200 < hits < 3800
    assert rejection.has_hex_token("token " + "a" * 32 + ".")
    assert not rejection.has_hex_token("a" * 33)  # one digit too many
    assert not rejection.has_hex_token("g" + "a" * 31)  # 31 hex digits after a non-hex letter


def test_leak_words_are_the_regex():
    rng = random.Random(9)
    words = [
        "ground truth",
        "Ground-Truth",
        "GROUND_truth",
        "groundtruth",
        "ground  truths",
        "annotation",
        "Annotations",
        "annotated",
        "ANNOTATOR",
        "annotators",
        "annotate",
        "reannotated",
        "background",
    ]
    hits = 0
    for _ in range(2000):
        text = " ".join(
            rng.choice(words + ["the", "car", "\u0131", "\u017f"]) for _ in range(rng.randint(0, 5))
        )
        expected = rejection._LEAK_WORDS_RE.search(text) is not None
        hits += expected
        assert rejection.has_leak_words(text) == expected, text
    assert 200 < hits < 1800
