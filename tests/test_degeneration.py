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
    stage2_rules,
    text_rules,
)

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
    )


def test_good_output_fires_nothing():
    assert stage2_rules(GOOD) == frozenset()


SECTIONS = "[CONDITIONS] a [OBSERVE_BEV] b [PHYSICS_WORK] c [SECOND_CHECK] d [UNCERTAINTY] e"
NO_TAGS = {"tags_missing"}


@pytest.mark.parametrize(
    ("output", "fired"),
    [
        ("", {"empty", "missing_answer", "unclosed_think", *NO_TAGS}),
        ("   \n\t", {"empty", "missing_answer", "unclosed_think", *NO_TAGS}),
        (f"<think>{SECTIONS}</think>", {"missing_answer"}),
        (f"<think>{SECTIONS}</think><answer> \n </answer>", {"missing_answer"}),
        (f"<think>{SECTIONS}</think><answer>ACTION: BRAKE", {"unclosed_answer"}),
        (f"{SECTIONS}<answer>ACTION: BRAKE</answer>", {"unclosed_think"}),
        (f"<think>{SECTIONS}<answer>ACTION: BRAKE</answer>", {"unclosed_think"}),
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
