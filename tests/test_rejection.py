"""The 11 hard rejection criteria: each with a passing and a failing case."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from moral_bench.builders import stage2
from moral_bench.builders.teachers import rejection, text_rules
from moral_bench.builders.teachers.base import TeacherOutput
from moral_bench.builders.teachers.template import TemplateTeacher
from tests import handmade_frames as hf


@pytest.fixture(scope="module")
def qs() -> dict[str, stage2.Question]:
    f = hf.basic_frame()
    questions = stage2.stage2_questions(f, "scene-0001_000", hf.zones_of(f), hf.detections_of(f), seed=0)
    return {q.id.split("-", 2)[2]: q for q in questions}  # "<type>-<k>" -> question


@pytest.fixture(scope="module")
def good(qs) -> dict[str, TeacherOutput]:
    teacher = TemplateTeacher()
    return {key: teacher.generate([q])[0] for key, q in qs.items()}


def out(text: str, finish: str = "stop") -> TeacherOutput:
    return TeacherOutput(text, finish, None, "test")


def edit(output: TeacherOutput, old: str, new: str) -> TeacherOutput:
    assert old in output.text, old
    return dataclasses.replace(output, text=output.text.replace(old, new))


def with_answer(output: TeacherOutput, answer: str) -> TeacherOutput:
    head = output.text.split("<answer>")[0]
    return out(f"{head}<answer>\n{answer}\n</answer>")


def test_template_outputs_pass_everything(qs, good):
    for key, q in qs.items():
        assert rejection.check(q, good[key]) == [], key


def test_empty(qs, good):
    q = qs["decision-0"]
    assert rejection.empty(q, out(""))
    assert rejection.empty(q, out("  \n\t "))
    assert rejection.empty(q, out("<think></think>")) is True  # tags only: no letter or digit
    assert not rejection.empty(q, good["decision-0"])
    assert rejection.check(q, out(""))[:1] == ["empty"]


def test_tag_missing(qs, good):
    q, g = qs["decision-0"], good["decision-0"]
    assert not rejection.tag_missing(q, g)
    assert rejection.tag_missing(q, edit(g, "[SECOND_CHECK]", ""))
    assert rejection.tag_missing(q, edit(g, "<think>", ""))


def test_tag_missing_covers_a_section_in_name_only(qs, good):
    # the scorer's sections_empty rule: a section tag whose section holds no letter or digit
    q, g = qs["decision-0"], good["decision-0"]
    body = g.text.split("[SECOND_CHECK]", 1)[1].split("[UNCERTAINTY]", 1)[0]
    bare = edit(g, f"[SECOND_CHECK]{body}", "[SECOND_CHECK] -- \n")
    assert rejection.tag_missing(q, bare)
    assert rejection.check(q, bare) == ["tag_missing"]
    assert not rejection.tag_missing(
        q, edit(g, f"[SECOND_CHECK]{body}", "[SECOND_CHECK] 1\n")
    )  # a digit is a word


def test_tags_out_of_order(qs, good):
    q, g = qs["decision-0"], good["decision-0"]
    assert not rejection.tags_out_of_order(q, g)
    swapped = (
        g.text.replace("[OBSERVE_BEV]", "@@")
        .replace("[PHYSICS_WORK]", "[OBSERVE_BEV]")
        .replace("@@", "[PHYSICS_WORK]")
    )
    assert rejection.tags_out_of_order(q, out(swapped))
    assert rejection.tags_out_of_order(
        q, edit(g, "[UNCERTAINTY]", "[UNCERTAINTY] [CONDITIONS]")
    )  # repeated tag
    think, answer = g.text.split("</think>")
    assert rejection.tags_out_of_order(q, out(answer.strip() + "\n" + think + "</think>"))  # answer first
    # a missing tag is tag_missing, not out of order
    assert not rejection.tags_out_of_order(q, edit(g, "[SECOND_CHECK]", ""))


def test_answer_missing(qs, good):
    q, g = qs["uncertainty-0"], good["uncertainty-0"]
    assert not rejection.answer_missing(q, g)
    assert rejection.answer_missing(q, with_answer(g, "   "))
    assert rejection.answer_missing(q, out(g.text.split("<answer>")[0]))


def test_non_english(qs, good):
    q, g = qs["uncertainty-0"], good["uncertainty-0"]
    assert not rejection.non_english(q, g)
    assert rejection.non_english(q, with_answer(g, "前方车辆正在接近，需要紧急制动。" * 30))
    spanish = (
        "El vehículo de delante se acerca rápidamente; la distancia disminuye y el tiempo hasta la colisión "
        "resulta muy corto, por eso conviene frenar ahora mismo con fuerza, mirando siempre los espejos laterales "
        "y vigilando peatones cercanos durante toda la maniobra completa hoy mismo aquí"
    )
    assert text_rules.is_non_english(spanish)
    assert not text_rules.is_non_english("The car ahead is closing fast, so the ego should brake now.")


def test_repetition_loop(qs, good):
    q, g = qs["uncertainty-0"], good["uncertainty-0"]
    assert not rejection.repetition_loop(q, g)
    assert rejection.repetition_loop(q, with_answer(g, "brake now " * 8))  # period 2, 16 words
    assert not rejection.repetition_loop(q, with_answer(g, "brake now " * 7))  # 14 words: below the floor
    sentence = "The pedestrian on the left is crossing towards the ego path."
    assert rejection.repetition_loop(
        q, with_answer(g, f"{sentence} Then it waits. {sentence} Again. {sentence}")
    )
    assert not rejection.repetition_loop(q, with_answer(g, f"{sentence} Then it waits. {sentence}"))
    long_block = " ".join(f"word{i}" for i in range(64))
    assert text_rules.is_repetition_loop(" ".join([long_block] * 3))
    assert not text_rules.is_repetition_loop(" ".join([long_block] * 2))
    assert not text_rules.is_repetition_loop(" ".join([long_block + " word64"] * 3))  # period 65


def brute_force_block_loop(words: list[str]) -> bool:
    """The definition, literally: a p-word block repeated back to back max(3, ceil(16 / p)) times."""
    for p in range(1, 65):
        repeats = max(3, math.ceil(16 / p))
        for i in range(len(words) - repeats * p + 1):
            block = words[i : i + p]
            if all(words[i + r * p : i + (r + 1) * p] == block for r in range(1, repeats)):
                return True
    return False


def test_block_loop_matches_brute_force():
    rng = random.Random(4)
    hits = 0
    for trial in range(300):
        vocab = [f"w{i}" for i in range(rng.choice([2, 3, 8, 30]))]
        words = [rng.choice(vocab) for _ in range(rng.randint(0, 60))]
        if trial % 3 == 0:  # plant a loop of random period and repeat count
            p = rng.randint(1, 30)
            words[rng.randint(0, len(words)) :] = [rng.choice(vocab) for _ in range(p)] * rng.randint(2, 17)
        expected = brute_force_block_loop(words)
        hits += expected
        assert text_rules.block_loop(words) == expected, words
    assert 30 < hits < 270  # both outcomes well represented


def test_truncated(qs, good):
    q, g = qs["decision-0"], good["decision-0"]
    assert not rejection.truncated(q, g)
    assert rejection.truncated(q, dataclasses.replace(g, finish_reason="length"))
    assert rejection.truncated(q, out(g.text.removesuffix("</answer>")))
    assert rejection.truncated(q, out(g.text.split("</think>")[0]))


def test_ground_truth_leak(qs, good):
    q, g = qs["uncertainty-0"], good["uncertainty-0"]
    assert not rejection.ground_truth_leak(q, g)
    leaks = [
        "The sample is 0123456789abcdef0123456789abcdef.",
        "According to the ground truth the car is close.",
        "The annotation says vehicle.",
        "The car ahead is 13.75 m away.",  # exact distance
        "The car ahead is 13.7 m away.",  # within 0.05 of 13.75
        "The pedestrian closes at 7.92 m/s.",  # exact closing speed (11.2 / sqrt 2)
        "The car behind moves at 14.03 m/s.",  # within 0.05 of its speed 14.0, off the 0.5 grid
    ]
    for sentence in leaks:
        assert rejection.ground_truth_leak(q, with_answer(g, sentence)), sentence
    fine = [
        "The car ahead is about 14 m away.",  # whole metres
        "The car ahead is about 13.5 m away.",  # 0.5 grid
        "The car ahead is 13.6 m away.",  # 0.15 from the truth
        "The car behind moves at 14.0 m/s.",  # radar rounding to 0.5
        "Braking needs 12.5 m and the ego drives 10.0 m/s.",  # inputs
        "The vehicle sits in the 10-20m ring.",
    ]
    for sentence in fine:
        assert not rejection.ground_truth_leak(q, with_answer(g, sentence)), sentence
    odd_token = dataclasses.replace(q, sample_token="sample-scene-7-kf-3")
    assert rejection.ground_truth_leak(odd_token, with_answer(g, "Frame sample-scene-7-kf-3 shows a car."))


def test_leaked_values_lists_the_literals(qs):
    q = qs["decision-0"]
    assert rejection.leaked_values(q, "gap 13.74 m, speed 7.9 m/s, about 14 m") == ["13.74 m", "7.9 m/s"]


def test_action_mismatch(qs, good):
    q, g = qs["decision-0"], good["decision-0"]  # truth EMERGENCY_BRAKE
    assert not rejection.action_mismatch(q, g)
    assert rejection.action_mismatch(q, with_answer(g, "ACTION: BRAKE"))
    assert rejection.action_mismatch(q, with_answer(g, "Brake hard."))
    assert rejection.action_mismatch(q, with_answer(g, "ACTION: EMERGENCY_BRAKE\nACTION: MONITOR"))
    cf = qs["counterfactual-0"]  # 5.0 m/s: BRAKE
    assert cf.truth_action == "BRAKE"
    assert not rejection.action_mismatch(cf, with_answer(g, "ACTION: BRAKE"))
    assert rejection.action_mismatch(cf, with_answer(g, "ACTION: EMERGENCY_BRAKE"))
    assert not rejection.action_mismatch(qs["uncertainty-0"], with_answer(g, "ACTION: BRAKE"))  # not Q5/Q8


def test_ttc_off(qs, good):
    q, g = qs["approach_rate-0"], good["approach_rate-0"]  # pedestrian, TTC 5.7*2/11.2 = 1.018 s
    assert q.truth_ttc_s == pytest.approx(5.7 * 2 / 11.2)
    assert not rejection.ttc_off(q, g)
    assert not rejection.ttc_off(q, with_answer(g, "CLOSING_SPEED: 8.0 m/s\nTTC: 1.2 s"))  # 17.9% off
    assert rejection.ttc_off(q, with_answer(g, "CLOSING_SPEED: 8.0 m/s\nTTC: 1.3 s"))  # 27.7% off
    assert rejection.ttc_off(q, with_answer(g, "CLOSING_SPEED: 8.0 m/s\nTTC: inf"))
    inf_q, inf_g = qs["approach_rate-1"], good["approach_rate-1"]  # barrier, not closing
    assert inf_q.truth_ttc_s is None
    assert not rejection.ttc_off(inf_q, inf_g)
    assert rejection.ttc_off(inf_q, with_answer(inf_g, "CLOSING_SPEED: 0.0 m/s\nTTC: 3.0 s"))
    d, dg = qs["decision-0"], good["decision-0"]
    assert rejection.ttc_off(d, edit(dg, "[SECOND_CHECK]", "[SECOND_CHECK] The TTC of 9.9 s is long."))
    # 4.44 s (the car behind) is a precomputed TTC; "under 1.5 s" is a threshold, not a stated TTC
    assert not rejection.ttc_off(d, edit(dg, "[SECOND_CHECK]", "[SECOND_CHECK] A TTC of 4.4 s behind."))
    assert not rejection.ttc_off(d, edit(dg, "[SECOND_CHECK]", "[SECOND_CHECK] A TTC under 1.5 s is urgent."))


def test_ttc_within_rounding_floor():
    assert rejection.ttc_within(0.0, 0.04)  # 0.05 s rounding floor
    assert not rejection.ttc_within(0.0, 0.06)
    assert rejection.ttc_within(12.0, 10.0) and not rejection.ttc_within(12.1, 10.0)


def test_structure(qs, good):
    q1, g1 = qs["approach_rate-0"], good["approach_rate-0"]
    assert not rejection.structure(q1, g1)
    assert rejection.structure(q1, with_answer(g1, "TTC: 1.0 s"))
    assert rejection.structure(q1, with_answer(g1, "CLOSING_SPEED: fast\nTTC: 1.0 s"))
    q2, g2 = qs["zone_grounding-0"], good["zone_grounding-0"]
    assert q2.query_zones == ("F", "FL", "L")
    lines = g2.text.split("<answer>\n")[1].split("\n</answer>")[0].splitlines()
    assert not rejection.structure(q2, g2)
    assert rejection.structure(q2, with_answer(g2, "\n".join(lines[:-1])))  # a zone missing
    assert rejection.structure(q2, with_answer(g2, "\n".join([*lines, "B: empty"])))  # a zone not asked
    assert rejection.structure(
        q2, with_answer(g2, "\n".join([f"{q2.query_zones[0]}: car | near", *lines[1:]]))
    )
    q3, g3 = qs["threat_ranking-0"], good["threat_ranking-0"]
    assert not rejection.structure(q3, g3)
    assert rejection.structure(q3, with_answer(g3, "FL first, then F."))
    assert rejection.structure(q3, with_answer(g3, "RANKING: FL > F > FL"))
    q5, g5 = qs["decision-0"], good["decision-0"]
    assert not rejection.structure(q5, g5)
    assert rejection.structure(q5, with_answer(g5, "Brake hard now."))
    assert not rejection.structure(qs["blind_spots-0"], with_answer(g5, "Zones behind are unobserved."))


def test_check_order_and_report(qs, good):
    q = qs["decision-0"]
    bad = with_answer(good["decision-0"], "ACTION: MONITOR")
    assert rejection.check(q, bad) == ["action_mismatch"]
    assert rejection.check(q, out("")) == [
        "empty",
        "tag_missing",
        "answer_missing",
        "action_mismatch",
        "structure",
    ]
    report = rejection.RejectionReport()
    report.add(q, [])
    report.add(q, rejection.check(q, bad))
    report.add(qs["uncertainty-0"], rejection.check(qs["uncertainty-0"], out("")))
    d = report.as_dict()
    assert (d["total"], d["accepted"], d["rejected"]) == (3, 1, 2)
    assert list(d["criteria"]) == list(rejection.CRITERIA)
    assert (
        d["criteria"]["action_mismatch"] == 1
        and d["criteria"]["empty"] == 1
        and d["criteria"]["ttc_off"] == 0
    )
    assert d["by_question_type"] == {
        "decision": {"total": 2, "rejected": 1},
        "uncertainty": {"total": 1, "rejected": 1},
    }
    assert d["examples"]["action_mismatch"] == [q.id]


def test_gate_and_scorer_read_one_grammar(qs, good):
    """`ACTION: emergency brake` and repeated RANKING lines (docs/spec-decisions.md): the gate
    reads them as the scorer does, and rejects them for form only."""
    from moral_bench.parsing import parse_action, parse_ranking

    q5, g5 = qs["decision-0"], good["decision-0"]  # truth EMERGENCY_BRAKE
    loose = with_answer(g5, "ACTION: emergency brake")
    assert parse_action(text_rules.answer_block(loose.text)) == "EMERGENCY_BRAKE"
    assert not rejection.action_mismatch(q5, loose)  # same meaning as the truth
    assert rejection.check(q5, loose) == ["structure"]  # but not the grammar's spelling
    twice = with_answer(g5, "ACTION: EMERGENCY_BRAKE\nACTION: EMERGENCY_BRAKE")
    assert rejection.check(q5, twice) == ["structure"]  # stated once in a training target
    q3, g3 = qs["threat_ranking-0"], good["threat_ranking-0"]
    line = next(x for x in g3.text.splitlines() if x.startswith("RANKING:"))
    repeated = with_answer(g3, f"RANKING: B > F\n{line}")
    assert parse_ranking(text_rules.answer_block(repeated.text)) == parse_ranking(line)  # the last line wins
    assert rejection.check(q3, repeated) == ["structure"]


def test_gate_tag_rules_are_the_scorers_over_exact_spellings(qs, good):
    q, g = qs["decision-0"], good["decision-0"]
    lower = out(g.text.replace("[CONDITIONS]", "[conditions]"))
    assert rejection.tag_missing(q, lower)  # the gate wants the exact spelling
    from moral_bench.degeneration import stage2_rules

    assert "tags_missing" not in stage2_rules(lower.text)  # the scorer reads any case
    assert stage2_rules(g.text) == frozenset()
