"""The rejection gate's faster text paths (kept fast because they once took a fifth of a build's CPU time), pinned against the definitions they replace:
the same words, sentences, TTC mentions, leaked values and loop verdicts on random texts built to
hit every edge (ASCII and not, Unicode digits and spaces, runs of . ! ?, numbers glued to words)."""

from __future__ import annotations

import random
import re
from collections import Counter
from types import SimpleNamespace

from moral_bench import parsing, tags
from moral_bench.builders.teachers import rejection, text_rules

# --- the definitions as they were -------------------------------------------------------------


def _words_by_regex(lower: str) -> list[str]:
    return re.findall(r"\w+", lower)


def _sentences_by_regex(lower: str) -> list[str]:
    return [" ".join(s.split()) for s in re.split(r"[.!?]+(?=\s|$)|\n", lower)]


def _periodic_span_by_sets(words, span, anchors) -> bool:
    words = list(words)
    n = len(words)
    grams = list(zip(*(words[k:] for k in range(6)), strict=False))
    frequent = {g for g, count in Counter(grams).items() if count >= anchors}
    positions = {g: [i for i, h in enumerate(grams) if h == g] for g in frequent}
    for found in positions.values():
        starts = set(found)
        for j, a in enumerate(found):
            for b in found[j + 1 :]:
                p = b - a
                if p > 64:
                    break
                end = a + span(p)
                if (
                    end <= n
                    and all(a + k * p in starts for k in range(2, anchors))
                    and words[a : end - p] == words[a + p : end]
                ):
                    return True
    return False


def _leaked_by_finditer(question, text: str) -> list[str]:
    allowed = question.input_numbers()
    out = []
    for regex, references in (
        (rejection._DISTANCE_RE, question.exact_distances()),
        (rejection._SPEED_RE, question.exact_speeds()),
    ):
        for match in regex.finditer(text):
            literal = match.group(1)
            value = float(literal)
            if (
                rejection._precise(literal)
                and rejection._near(value, references)
                and not rejection._near(value, allowed)
            ):
                out.append(match.group(0))
    return out


def _ttcs_by_finditer(text: str) -> list[float]:
    return [
        float(m.group(2))
        for m in rejection._TTC_MENTION_RE.finditer(text)
        if not rejection._THRESHOLD_WORDS_RE.search(m.group(1))
    ]


# --- random texts ----------------------------------------------------------------------------

_NUMBERS = ["12", "12.5", "12.25", "0.3", "1.2.3", "7.", ".5", "3.75", "\u0661\u0662.\u0665", "\uff13.25"]
_UNITS = ["m", "M", "m/s", "M/S", "mps", "metres", "meters", "metre", "meter", "metres per second",
          "meters per second", "m/", "ms", "s", "sec", "seconds", "secs"]  # fmt: skip
_WORDS = ["the", "The", "a", "TTC", "ttc", "Ttc", "time to collision", "Time-to collision", "time  to",
          "x12", "_", "under", "below", "of", "near", "car", "w\u00e9", "\u0130s", "\u212a", "\u017fo"]  # fmt: skip
_GLUE = [" ", " ", " ", "", "  ", "\t", "\n", ". ", "! ", "?", "... ", ".\n", "?!", "\x1c", "\u00a0", ";", ",", "\x00"]  # fmt: skip


def _text(rng: random.Random, ascii_only: bool) -> str:
    parts = []
    for _ in range(rng.randint(0, 40)):
        kind = rng.random()
        if kind < 0.35:
            parts.append(rng.choice(_NUMBERS[:8] if ascii_only else _NUMBERS))
            parts.append(rng.choice(["", " ", "  ", "\n"]) + rng.choice(_UNITS))
        else:
            parts.append(rng.choice(_WORDS[:17] if ascii_only else _WORDS))
        parts.append(rng.choice(_GLUE[:15] if ascii_only else _GLUE))
    text = "".join(parts)
    if rng.random() < 0.3:  # a repeated sentence or a loop
        sentence = " ".join(rng.choice(_WORDS[:12]) for _ in range(rng.randint(5, 8)))
        text += (sentence + rng.choice([". ", "! ", ".\n", "? "])) * rng.randint(2, 4)
    return text


def test_gate_words_are_the_regex():
    rng = random.Random(161)
    for trial in range(4000):
        lower = _text(rng, ascii_only=trial % 2 == 0).lower()
        got = [w.decode() if isinstance(w, bytes) else w for w in text_rules.gate_words(lower)]
        assert got == _words_by_regex(lower), repr(lower)


def test_sentences_are_the_regex_split():
    """Same non-empty pieces, in order (empty pieces never count: fewer than six words)."""
    rng = random.Random(162)
    for trial in range(4000):
        lower = _text(rng, ascii_only=trial % 3 == 0).lower()
        got = [s for s in text_rules.sentences(lower) if s]
        assert got == [s for s in _sentences_by_regex(lower) if s], repr(lower)
    for lower in ("a.. b", "a . .. b", "a.\nb", "a\n. b", "x.", "...", "a.b. c", "a?! b!. c", "\n\n", ""):
        assert [s for s in text_rules.sentences(lower) if s] == [s for s in _sentences_by_regex(lower) if s]


def test_ttc_mentions_are_finditer():
    rng = random.Random(163)
    hits = 0
    for trial in range(4000):
        text = _text(rng, ascii_only=trial % 4 != 0)
        expected = _ttcs_by_finditer(text)
        hits += bool(expected)
        assert rejection.stated_ttcs(text) == expected, repr(text)
    assert hits > 300
    assert rejection.stated_ttcs("TTC 2.5 s, time to collision near 3.1 s; TTC under 1.5 s") == [2.5, 3.1]
    assert rejection.stated_ttcs("attc 2.5 s") == []  # \bTTC\b reads the character before


def test_leaked_values_are_finditer():
    rng = random.Random(164)
    hits = 0
    for trial in range(4000):
        text = _text(rng, ascii_only=trial % 4 != 0)
        numbers = [12.25, 0.3, 3.75, 12.5, 1.25, 3.0]
        question = SimpleNamespace(
            input_numbers=lambda n=numbers: rng.sample(n, 2),
            exact_distances=lambda n=numbers: n[:3],
            exact_speeds=lambda n=numbers: n[2:5],
        )
        state = rng.getstate()
        expected = _leaked_by_finditer(question, text)
        rng.setstate(state)  # the same "allowed" numbers for both
        got = rejection.leaked_values(question, text)
        hits += bool(expected)
        assert got == expected, repr(text)
    assert hits > 300
    q = SimpleNamespace(
        input_numbers=lambda: [1.0], exact_distances=lambda: [12.25], exact_speeds=lambda: [3.75]
    )
    assert rejection.leaked_values(q, "at 12.25 m, closing 3.75 m/s; x12.25 m, 12.25m/s") == [
        "12.25 m",
        "3.75 m/s",
    ]


def test_periodic_span_is_the_set_version():
    rng = random.Random(165)
    hits = 0
    for trial in range(3000):
        vocab = [f"w{i}" for i in range(rng.choice([2, 3, 6, 20]))]
        words = [rng.choice(vocab) for _ in range(rng.randint(0, 150))]
        if trial % 2 == 0:
            p = rng.randint(1, 70)
            words[rng.randint(0, len(words)) :] = [rng.choice(vocab) for _ in range(p)] * rng.randint(2, 5)
        for span, anchors in ((text_rules._gate_span, 3), (text_rules._scorer_span, 4)):
            expected = _periodic_span_by_sets(words, span, anchors)
            hits += expected
            assert text_rules.periodic_span(words, span, anchors) == expected, (words, anchors)
    assert 300 < hits < 5700


def _loop_by_regex(text: str) -> bool:
    """The gate's repetition rule over the regex words and sentences (the definitions before)."""
    if text_rules.scorer_loop(text):
        return True
    lower = text.lower()
    if _periodic_span_by_sets(_words_by_regex(lower), text_rules._gate_span, 3):
        return True
    counts = Counter(s for s in _sentences_by_regex(lower) if s.count(" ") + 1 >= 6)
    return any(n > 2 for n in counts.values())


def test_repetition_and_non_english_on_mixed_texts():
    """is_repetition_loop / is_non_english over bytes words equal the regex words' verdicts."""
    rng = random.Random(166)
    hits = 0
    for trial in range(2000):
        text = _text(rng, ascii_only=trial % 2 == 0)
        expected = _loop_by_regex(text)
        hits += expected
        assert text_rules.is_repetition_loop(text) == expected, repr(text)
    assert 100 < hits < 1900


# --- tags: the empty rule and the exact tag sequence ------------------------------------------


def _empty_by_sub(text: str) -> bool:
    return re.search(r"\w", rejection._TAG_RE.sub("", text)) is None


_TAG_PIECES = [*rejection.ALL_TAGS, "<thi", "nk>", "<", "[", "]", ">", "<answer", "[CONDITIONS", "< think>",
               "[conditions]", "x", "7", "_", "\u00e9", "\u0661", " ", "\n", ".", "-", "\u00a0"]  # fmt: skip


def _tagged_text(rng: random.Random) -> str:
    kind = rng.random()
    if kind < 0.4:  # the nine tags in order, with text or nothing between them
        parts = []
        for tag in rejection.ALL_TAGS:
            parts.append(tag)
            parts.append(rng.choice(["", " ", "\n", "a b", "-", "x", "<", "[", " [x] ", "\u00e9"]))
        return "".join(parts)
    if kind < 0.6:  # a permutation or a part of them
        tags = list(rejection.ALL_TAGS)
        rng.shuffle(tags)
        return rng.choice(["", " ", "\n"]).join(tags[: rng.randint(0, len(tags))])
    return "".join(rng.choice(_TAG_PIECES) for _ in range(rng.randint(0, 30)))


def test_empty_is_the_sub_rule():
    rng = random.Random(167)
    hits = 0
    for _ in range(6000):
        text = _tagged_text(rng)
        expected = _empty_by_sub(text)
        hits += expected
        out = SimpleNamespace(text=text)
        assert rejection.empty(None, out) == expected, repr(text)
    assert 500 < hits < 5500
    for text in (
        "",
        "<think></think>",
        "<thi<think>nk>",
        "<think>x",
        "x<think>",
        "<think>\u00e9</think>",
        " \n ",
    ):
        assert rejection.empty(None, SimpleNamespace(text=text)) == _empty_by_sub(text), text


def test_exact_tag_sequence_is_the_exact_regex():
    """parsing.tag_sequence(exact=True), which the gate reads (rejection._exact_tags), with its
    nine-tags-in-order shortcut, against the regex findall it stands for."""
    rng = random.Random(168)
    fast = 0
    for _ in range(6000):
        text = _tagged_text(rng)
        expected = tags._EXACT_TAG.findall(text)
        fast += expected == list(rejection.ALL_TAGS)
        assert parsing.tag_sequence(text, exact=True) == expected, repr(text)
        assert rejection._exact_tags(text) == expected, repr(text)
    assert fast > 1000


# --- real inputs: template outputs on random and synthetic frames -------------------------------


def _real_pairs(synth_root):
    """(question, template output) of the synthetic source's keyframes and of random frames."""
    import numpy as np

    from moral_bench import detections, render, truth
    from moral_bench.builders import select, stage2
    from moral_bench.builders.extract import open_source
    from moral_bench.builders.teachers.template import TemplateTeacher
    from tests import handmade_frames as hf

    questions = []
    source = open_source(synth_root.dataroot, synth_root.version)
    for frame in source.frames():
        scene, k = source.frame_index(frame.sample_token)
        zones = truth.zone_truth(frame, render.drawn_wedges(frame))
        fid = select.frame_id(scene, k)
        questions.extend(stage2.stage2_questions(frame, fid, zones, detections.detections(frame), 0))
    rng = np.random.default_rng(169)
    for i in range(60):
        f = hf.random_frame(rng, f"r{i}")
        questions.extend(
            stage2.stage2_questions(f, f"scene-0002_{i:03d}", hf.zones_of(f), hf.detections_of(f), i)
        )
    return list(zip(questions, TemplateTeacher().generate(questions), strict=True))


def test_gate_on_template_outputs(synth_root):
    """Each changed rule equals its old definition on real outputs, and on outputs with exact
    truth values written in (the leak rule's positive side) or a sentence said three times."""
    rng = random.Random(170)
    leaks = loops = 0
    for q, o in _real_pairs(synth_root):
        texts = [o.text]
        exact = [*q.exact_distances(), *q.exact_speeds()]
        if exact:
            v = rng.choice(exact)
            texts.append(
                o.text.replace(" m ", f" {v:.2f} m ", 1) + f" It is {v:.3f} m/s or {v + 0.01:.2f} m."
            )
        sentence = " ".join(o.text.split()[3:11]) + ". "
        texts.append(o.text.replace("[UNCERTAINTY] ", "[UNCERTAINTY] " + sentence * 3, 1))
        for text in texts:
            assert rejection.empty(q, SimpleNamespace(text=text)) == _empty_by_sub(text)
            assert rejection._exact_tags(text) == tags._EXACT_TAG.findall(text)
            expected = _leaked_by_finditer(q, text)
            assert rejection.leaked_values(q, text) == expected, text
            loop = _loop_by_regex(text)
            assert text_rules.is_repetition_loop(text) == loop, text
            leaks += bool(expected)
            loops += loop
        assert rejection.check(q, o) == []
    assert leaks > 50 and loops > 100
