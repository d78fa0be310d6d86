"""Degeneration rules (SPEC section 10): each named, each firing alone on its own case."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from moral_bench.degeneration import (
    LOOP_MIN_REPEATS,
    LOOP_MIN_TOKENS,
    RULES,
    is_empty,
    is_non_english,
    is_repetition_loop,
    sections_empty,
    stage2_rules,
    text_rules,
    think_unclosed,
)
from moral_bench.parsing import section_spans, tag_sequence

GOOD = (
    "<think>[CONDITIONS] Dry road, ego at 8.3 m/s. [OBSERVE_BEV] A vehicle ahead in F at 14 m. "
    "[PHYSICS_WORK] Closing at 4 m/s gives a TTC of 3.5 s. [SECOND_CHECK] Consistent. "
    "[UNCERTAINTY] Radar is sparse.</think><answer>ACTION: MONITOR</answer>"
)


def test_rules_are_named_in_order():
    assert RULES == (
        "empty",
        "non_english",
        "repetition_loop",
        "missing_answer",
        "unclosed_answer",
        "unclosed_think",
        "tags_missing",
        "tags_out_of_order",
        "sections_empty",
    )


def test_good_output_fires_nothing():
    assert stage2_rules(GOOD) == frozenset()


SECTIONS = "[CONDITIONS] a [OBSERVE_BEV] b [PHYSICS_WORK] c [SECOND_CHECK] d [UNCERTAINTY] e"
NO_TAGS = {"tags_missing"}


@pytest.mark.parametrize(
    ("output", "fired"),
    [
        ("", {"empty", "missing_answer", *NO_TAGS}),  # no think tag: not unclosed_think (v1.2)
        ("   \n\t", {"empty", "missing_answer", *NO_TAGS}),
        (f"<think>{SECTIONS}</think>", {"missing_answer"}),
        (f"<think>{SECTIONS}</think><answer> \n </answer>", {"missing_answer"}),
        (f"<think>{SECTIONS}</think><answer>ACTION: BRAKE", {"unclosed_answer"}),
        (f"{SECTIONS}<answer>ACTION: BRAKE</answer>", set()),  # no <think> at all (v1.2)
        (f"<think>{SECTIONS}<answer>ACTION: BRAKE</answer>", {"unclosed_think"}),
        (f"<think>{SECTIONS}", {"unclosed_think", "missing_answer"}),
        (f"<think>{SECTIONS}<answer>ACTION: BRAKE</answer></think>", {"tags_out_of_order"}),  # closed late
        (f"<think>a</think><think>{SECTIONS}<answer>ACTION: BRAKE</answer>", {"unclosed_think", "tags_out_of_order"}),
        (f"{SECTIONS}</think><answer>ACTION: BRAKE</answer>", set()),  # the chat template opened the think
        ("<think>[CONDITIONS][OBSERVE_BEV][PHYSICS_WORK][SECOND_CHECK][UNCERTAINTY]</think>"
         "<answer>ACTION: BRAKE</answer>", {"sections_empty"}),  # five bare tags
        (GOOD.replace("Consistent.", "** -- ... `_`"), {"sections_empty"}),  # no letter or digit
        (GOOD.replace("Radar is sparse.", " \n "), {"sections_empty"}),  # the last section, before </think>
        (GOOD.replace("[UNCERTAINTY] Radar is sparse.", "[ uncertainty ] "), {"sections_empty"}),  # tolerant tags
        (GOOD.replace("Consistent.", "2"), set()),  # one digit is a word
        (GOOD.replace("Consistent.", "好"), set()),  # a letter of any script is a word (1 of 150 letters)
        (GOOD.replace("[SECOND_CHECK] Consistent.", "[SECOND_CHECK]"), {"sections_empty"}),
        (GOOD.replace("[SECOND_CHECK] Consistent.", ""), {"tags_missing"}),  # a tag missing: not this rule
        (GOOD.replace("Radar is sparse.</think>", "</think>Radar is sparse."), {"sections_empty"}),  # after </think>
        ("<think>x</think><answer>ACTION: BRAKE</answer>", {"tags_missing"}),
        (GOOD.replace("[SECOND_CHECK]", ""), {"tags_missing"}),
        (GOOD.replace("[CONDITIONS]", "[X]").replace("[UNCERTAINTY]", "[CONDITIONS]"), NO_TAGS | {"tags_out_of_order"}),
        (GOOD.replace("[OBSERVE_BEV]", "@").replace("[PHYSICS_WORK]", "[OBSERVE_BEV]").replace("@", "[PHYSICS_WORK]"),
         {"tags_out_of_order"}),
        (GOOD.replace("</answer>", "</answer>[UNCERTAINTY]"), {"tags_out_of_order"}),  # a tag twice
        (GOOD.replace("[PHYSICS_WORK]", "[ physics_work ]"), set()),  # tolerant of case and spaces
        (f"<think>{SECTIONS.replace('a', '前方有车辆，需要刹车。')}</think><answer>刹车</answer>", {"non_english"}),
    ],
)  # fmt: skip
def test_each_rule_fires_on_its_case(output, fired):
    assert stage2_rules(output) == fired


def test_unclosed_think_needs_an_opened_think():
    assert not think_unclosed([])
    assert not think_unclosed(["[CONDITIONS]", "<answer>", "</answer>"])  # no think tag at all
    assert not think_unclosed(["</think>", "<answer>", "</answer>"])  # opened by the chat template
    assert think_unclosed(["<think>", "<answer>", "</answer>"])
    assert not think_unclosed(["<think>", "<answer>", "</think>"])  # closed late: tags_out_of_order's case
    assert think_unclosed(["<think>", "</think>", "<think>"])  # the last one never closed
    assert not think_unclosed(["<think>", "<think>", "</think>"])
    assert think_unclosed(tag_sequence("<THINK>a< answer >b"))  # tags read tolerantly


def test_a_separated_trace_is_closed_thinking():
    # a trace is what the server split off at the end of thinking: its own <think> needs no </think>
    assert stage2_rules("<answer>ACTION: BRAKE</answer>", reasoning=f"<think>{SECTIONS}") == frozenset()
    # the output's own unclosed <think> still counts (and follows the trace's sections: out of order)
    assert stage2_rules("<think><answer>ACTION: BRAKE</answer>", reasoning=SECTIONS) == {
        "unclosed_think",
        "tags_out_of_order",
    }


def test_section_spans_end_at_the_next_tag():
    text = "<think>[CONDITIONS] a [OBSERVE_BEV]</think>[ uncertainty ] c<answer>x</answer>"
    assert [(tag, text[start:end]) for tag, start, end in section_spans(text)] == [
        ("[CONDITIONS]", " a "),
        ("[OBSERVE_BEV]", ""),
        ("[UNCERTAINTY]", " c"),
    ]
    assert [(tag, GOOD[a:b]) for tag, a, b in section_spans(GOOD)] == [  # the exact-tags fast path
        ("[CONDITIONS]", " Dry road, ego at 8.3 m/s. "),
        ("[OBSERVE_BEV]", " A vehicle ahead in F at 14 m. "),
        ("[PHYSICS_WORK]", " Closing at 4 m/s gives a TTC of 3.5 s. "),
        ("[SECOND_CHECK]", " Consistent. "),
        ("[UNCERTAINTY]", " Radar is sparse."),
    ]
    assert section_spans("[UNCERTAINTY]") == [("[UNCERTAINTY]", 13, 13)] and section_spans("no tags") == []


@pytest.mark.parametrize(
    ("output", "reasoning", "fired"),
    [
        ("<answer>ACTION: BRAKE</answer>", SECTIONS.replace(" e", ""), True),  # the trace's last section bare
        ("Radar is sparse.<answer>ACTION: BRAKE</answer>", SECTIONS.replace(" e", ""), True),  # ends with the trace
        ("[UNCERTAINTY] e<answer>ACTION: BRAKE</answer>", SECTIONS.split(" [UNCERTAINTY]")[0], False),  # split
        (GOOD.replace("Consistent.", "[SECOND_CHECK]"), None, False),  # a tag twice: tags_out_of_order only
        (GOOD.replace("[CONDITIONS] Dry road, ego at 8.3 m/s.", "[OBSERVE_BEV] [CONDITIONS]", 1)
         .replace("[OBSERVE_BEV] A", "A", 1), None, False),  # out of order, a bare section
        (GOOD.replace("[SECOND_CHECK] Consistent. ", ""), None, False),  # four tags
        ("[CONDITIONS]a[OBSERVE_BEV]b[PHYSICS_WORK]c[SECOND_CHECK]d[UNCERTAINTY]_", None, True),  # `_` is no word
    ],
)  # fmt: skip
def test_sections_empty_needs_the_five_tags_in_order(output, reasoning, fired):
    assert sections_empty(output, reasoning) is fired


def test_tags_missing_and_out_of_order_are_counted_apart():
    # SECOND_CHECK missing and UNCERTAINTY before CONDITIONS: both rules, each named
    text = (
        GOOD.replace("[SECOND_CHECK]", "")
        .replace("[CONDITIONS]", "@")
        .replace("[UNCERTAINTY]", "[CONDITIONS]")
    )
    text = text.replace("@", "[UNCERTAINTY]")
    assert stage2_rules(text) == {"tags_missing", "tags_out_of_order"}


def test_repetition_loop_in_an_otherwise_good_output():
    loop = "the car is close " * 10
    assert stage2_rules(GOOD.replace("Consistent.", loop)) == {"repetition_loop"}


def test_separated_reasoning_counts_as_the_think_block():
    assert stage2_rules("<answer>ACTION: BRAKE</answer>", reasoning=SECTIONS) == frozenset()
    assert stage2_rules("<answer>ACTION: BRAKE</answer>", reasoning="The car ahead is braking.") == NO_TAGS
    assert "repetition_loop" in stage2_rules("<answer>ACTION: BRAKE</answer>", reasoning="brake now " * 20)


def test_empty():
    assert is_empty("") and is_empty(" \n") and not is_empty(".")


def test_non_english_threshold():
    english = "a" * 90
    assert not is_non_english(english + "é" * 9)  # 9 of 99 letters: 9.1% <= 10%
    assert is_non_english(english + "é" * 11)  # 11 of 101 letters: 10.9% > 10%
    assert not is_non_english("12345 !!! ---")  # no letters at all
    assert is_non_english("Задний ход")


def test_repetition_loop_edges():
    # period 1: the same token LOOP_MIN_TOKENS times loops, one fewer does not
    assert is_repetition_loop("go " * LOOP_MIN_TOKENS)
    assert not is_repetition_loop("go " * (LOOP_MIN_TOKENS - 1))
    # period 8: four repeats over 32 tokens loop; three repeats (24 tokens) do not
    phrase = "the vehicle ahead is closing fast on us "
    assert len(phrase.split()) == 8
    assert is_repetition_loop("First. " + phrase * LOOP_MIN_REPEATS + "Then stop.")
    assert not is_repetition_loop("First. " + phrase * (LOOP_MIN_REPEATS - 1) + "Then stop.")
    # natural text with repeated words does not loop
    text = " ".join(f"object {i} is in zone F at {i}.5 m and it is static" for i in range(12))
    assert not is_repetition_loop(text)
    # a scan answer repeats `empty` without looping
    assert not is_repetition_loop(
        "\n".join(f"{z}: empty" for z in ("F", "FL", "L", "RL", "B", "RR", "R", "FR")) * 2
    )


def test_character_loop_without_spaces():
    assert is_repetition_loop("哈" * 150)
    assert is_repetition_loop("ab" * 80)
    assert not is_repetition_loop("x" * 5 + "y" * 5)


def test_text_rules_for_stage1():
    assert text_rules("") == {"empty"}
    assert text_rules("F: empty") == frozenset()


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=400), st.one_of(st.none(), st.text(max_size=100)))
def test_rules_never_raise(output, reasoning):
    assert stage2_rules(output, reasoning) <= set(RULES)


def test_long_inputs_are_windowed_and_loops_are_still_found():
    words = [f"w{i}" for i in range(30_000)]  # 30,000 distinct tokens: no loop
    assert not is_repetition_loop(" ".join(words))
    looped = words[:10_000] + ["stop the car now"] * 8 + words[10_000:]  # a loop deep inside
    assert is_repetition_loop(" ".join(looped))
    # straddling a window edge (4096 - 256 = 3840 tokens per step)
    edge = words[:3_830] + ["brake"] * 30 + words[3_830:8_000]
    assert is_repetition_loop(" ".join(edge))
    token = "".join(chr(0x4E00 + i % 2000) for i in range(50_000))  # a 50,000-char token, no loop
    assert not is_repetition_loop(token)
    assert is_repetition_loop(token[:20_000] + "好的" * 20 + token[20_000:])


def test_template_teacher_outputs_fire_no_rule():
    # the training targets the default teacher writes are never degenerate, sections_empty included
    import numpy as np

    from moral_bench.builders import stage2
    from moral_bench.builders.teachers.template import TemplateTeacher
    from tests import handmade_frames as hf

    rng = np.random.default_rng(23)
    frames = [hf.basic_frame(), *(hf.random_frame(rng, f"d{i}") for i in range(30))]
    outputs = []
    for i, f in enumerate(frames):
        questions = stage2.stage2_questions(f, f"scene-0001_{i:03d}", hf.zones_of(f), hf.detections_of(f), i)
        outputs.extend(TemplateTeacher(seed=i).generate(questions))
    assert len(outputs) > 300
    assert [o.text for o in outputs if stage2_rules(o.text)] == []
