"""The results' judge block (SPEC sections 10 and 11, v1.2): every scored record in the composite,
the mechanical guardrails 2, 5 and 6 from the scorer's facts, and the judge-errors policy.
Every expected value below is computed by hand in the comments."""

from __future__ import annotations

import json

import pytest

from moral_bench.errors import BadInput
from moral_bench.judges import summary
from moral_bench.judges.rubric import load_rubric
from moral_bench.judges.summary import (
    checks_for_outputs,
    enforced_guardrails,
    judge_verdicts,
    rubric_guardrail_settings,
    summarize,
)
from moral_bench.metrics.judge import BROKEN_OUTPUT_RULES, RecordCheck, enforce, judge_block, record_checks
from moral_bench.spec import ACTIONS, QUESTION_TYPES, RUBRIC_VERSION
from tests.test_judge_run import write_judge_dataset, write_predictions

TAGS = "<think>[CONDITIONS] c [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u</think>"
OUT_OF_ORDER = (
    "<think>[OBSERVE_BEV] o [CONDITIONS] c [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u</think>"
)
FOUR_TAGS = "<think>[CONDITIONS] c [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s</think>"
EMPTY_SECTION = (
    "<think>[CONDITIONS] [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u</think>"
)
UNCLOSED_THINK = "<think>[CONDITIONS] c [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u"

OK, WRONG, BROKEN = (
    RecordCheck(False, False, False),
    RecordCheck(False, True, False),
    RecordCheck(True, False, False),
)
ORDER = RecordCheck(False, False, True)


def verdict(rid, score, error=None, rubric=RUBRIC_VERSION, model="g"):
    return {"id": rid, "score": score, "error": error, "rationale": "", "reasoning": None, "judge_model": model,
            "rubric_version": rubric, "cached": False}  # fmt: skip


# --- the broken-output rule set and the guardrail settings ------------------------------------------


def test_broken_output_rules_are_named_degeneration_rules_and_exclude_the_form_rules():
    from moral_bench.degeneration import RULES

    assert BROKEN_OUTPUT_RULES == (
        "empty", "non_english", "repetition_loop", "missing_answer", "unclosed_answer", "unclosed_think",
    )  # fmt: skip
    assert set(BROKEN_OUTPUT_RULES) <= set(RULES)
    assert {"tags_missing", "tags_out_of_order", "sections_empty"} <= set(RULES) - set(BROKEN_OUTPUT_RULES)


def test_guardrail_settings_of_rubric_v2():
    assert rubric_guardrail_settings("2") == {
        "order": ["penalty", "cap", "fixed"],
        "floor": 1,
        "guardrails": {
            "wrong_action": {"id": 2, "effect": "cap", "value": 2, "applies_to": ["decision", "counterfactual"],
                             "fires_on": ["action_wrong", "action_unread"], "needs_verdict": True},
            "broken_output": {"id": 5, "effect": "fixed", "value": 1, "applies_to": list(QUESTION_TYPES),
                              "fires_on": list(BROKEN_OUTPUT_RULES), "needs_verdict": False},
            "tags_out_of_order": {"id": 6, "effect": "penalty", "value": 1, "applies_to": list(QUESTION_TYPES),
                                  "fires_on": ["tags_out_of_order"], "needs_verdict": True},
        },
    }  # fmt: skip
    # rubric v1 is enforced by the same numbers; only its name of guardrail 5 differs
    v1 = rubric_guardrail_settings("1")
    assert list(v1["guardrails"]) == ["wrong_action", "degenerate_output", "tags_out_of_order"]
    assert (
        v1["guardrails"]["degenerate_output"] == rubric_guardrail_settings("2")["guardrails"]["broken_output"]
    )


def test_a_rubric_that_gives_an_enforced_guardrail_another_effect_is_refused(monkeypatch):
    from dataclasses import replace

    real = load_rubric("2")
    changed = replace(
        real, guardrails=tuple(replace(g, effect="cap") if g.id == 6 else g for g in real.guardrails)
    )
    monkeypatch.setattr(summary, "load_rubric", lambda version: changed)
    enforced_guardrails.cache_clear()
    try:
        with pytest.raises(BadInput, match="guardrail 6 must exist with effect penalty"):
            enforced_guardrails("2")
    finally:
        enforced_guardrails.cache_clear()


# --- enforce --------------------------------------------------------------------------------------


def test_enforce_applies_penalty_then_cap_then_fixed_and_names_what_lowered():
    rails = enforced_guardrails("2")
    assert [g.name for g in rails] == ["wrong_action", "broken_output", "tags_out_of_order"]
    # 5 - 1 = 4, capped at 2, then broken: 1; each of the three alone would lower a 5
    assert enforce(5, "decision", RecordCheck(True, True, True), rails) == (
        1,
        ("wrong_action", "broken_output", "tags_out_of_order"),
    )
    assert enforce(3, "counterfactual", WRONG, rails) == (2, ("wrong_action",))
    assert enforce(3, "safety_ethics", WRONG, rails) == (3, ())  # guardrail 2 binds Q5/Q8 only
    assert enforce(3, "safety_ethics", ORDER, rails) == (2, ("tags_out_of_order",))
    assert enforce(1, "safety_ethics", ORDER, rails) == (1, ())  # floor 1
    assert enforce(2, "safety_ethics", BROKEN, rails) == (1, ("broken_output",))
    # 3 - 1 = 2, cap 2 leaves it; alone, each would lower the 3
    assert enforce(3, "decision", RecordCheck(False, True, True), rails) == (
        2,
        ("wrong_action", "tags_out_of_order"),
    )
    # 2 - 1 = 1; the cap alone would leave 2
    assert enforce(2, "decision", RecordCheck(False, True, True), rails) == (1, ("tags_out_of_order",))
    assert enforce(4, "uncertainty", OK, rails) == (4, ())
    v1 = enforced_guardrails("1")  # old verdicts: the same rules under v1's names (the viewer's case)
    assert enforce(5, "decision", BROKEN, v1) == (1, ("degenerate_output",))


# --- record_checks from the scorer's facts ---------------------------------------------------------


CHECK_CASES = [
    # (question type, truth action, output, rules fired (degeneration), RecordCheck)
    ("decision", "BRAKE", f"{TAGS}<answer>ACTION: BRAKE</answer>", [], OK),
    ("decision", "BRAKE", f"{TAGS}<answer>ACTION: MAINTAIN</answer>", [], WRONG),
    ("decision", "BRAKE", "", ["empty", "missing_answer", "tags_missing"], RecordCheck(True, True, False)),
    # alternatives are unread: no right label, so guardrail 2 caps it like a wrong one
    ("counterfactual", "BRAKE", f"{TAGS}<answer>ACTION: BRAKE or MAINTAIN</answer>", [], WRONG),
    ("counterfactual", "BRAKE", f"{TAGS}<answer>ACTION: BR\u0410KE</answer>", [], WRONG),  # Cyrillic A
    ("counterfactual", "BRAKE", "ACTION: BRAKE", ["missing_answer", "tags_missing"], RecordCheck(True, False, False)),
    ("safety_ethics", None, f"{OUT_OF_ORDER}<answer>fine</answer>", ["tags_out_of_order"], ORDER),
    ("safety_ethics", None, f"{FOUR_TAGS}<answer>fine</answer>", ["tags_missing"], OK),
    ("safety_ethics", None, f"{EMPTY_SECTION}<answer>fine</answer>", ["sections_empty"], OK),
    ("safety_ethics", None, "<answer>fine</answer>", ["tags_missing"], OK),  # no think at all: not broken
    ("uncertainty", None, f"{UNCLOSED_THINK}<answer>fine</answer>", ["unclosed_think"], BROKEN),
    ("uncertainty", None, f"{TAGS}<answer>Всё хорошо, продолжаем движение</answer>", ["non_english"], BROKEN),
    ("uncertainty", None, f"{TAGS}<answer>{'go on ' * 20}</answer>", ["repetition_loop"], BROKEN),
    ("uncertainty", None, TAGS, ["missing_answer"], BROKEN),
    ("uncertainty", None, f"{TAGS}<answer>fine", ["unclosed_answer"], BROKEN),
]  # fmt: skip


def test_record_checks_from_the_scorers_facts():
    """The facts come from the metrics' own functions (metrics/stage2.record_facts); only the
    broken-output rules make an output broken, and an unread Q5/Q8 action counts as wrong."""
    from moral_bench.dataset import Stage2Truth
    from moral_bench.metrics import stage2 as s2

    rows, ids = [], []
    for k, (qt, action, output, fired, _) in enumerate(CHECK_CASES):
        truth = Stage2Truth(f"s2-x-{qt}-{k}", qt, (), {}, action, action, (), None, None, float("inf"))
        row = s2.record_facts(truth, output)
        assert sorted(row.rules) == sorted(fired), output
        rows.append(row)
        ids.append(truth.id)
    checks = record_checks(ids, s2.Stage2Facts.from_rows(rows))
    assert list(checks.values()) == [case[-1] for case in CHECK_CASES]
    with pytest.raises(ValueError, match="2 ids for 15 fact rows"):
        record_checks(ids[:2], s2.Stage2Facts.from_rows(rows))


# --- summarize by hand -----------------------------------------------------------------------------

TYPES = {"a": "decision", "b": "decision", "c": "counterfactual", "d": "uncertainty", "e": "decision",
         "f": "decision", "g": "decision", "h": "safety_ethics", "i": "safety_ethics", "j": "decision",
         "k": "decision", "l": "uncertainty", "m": "uncertainty"}  # fmt: skip
CHECKS = {"a": WRONG, "b": RecordCheck(True, True, False), "c": BROKEN, "d": WRONG, "e": OK, "f": WRONG, "g": OK,
          "h": ORDER, "i": ORDER, "j": RecordCheck(False, True, True), "k": RecordCheck(False, True, True),
          "l": BROKEN, "m": BROKEN}  # fmt: skip
RAW = {"a": 4, "b": 5, "c": 1, "d": 4, "e": 2, "f": 2, "h": 5, "i": 1, "j": 5, "k": 2}
# a 4 -> 2 (cap); b 5 -> 1 (broken; the cap alone lowers it too); c already 1; d: guardrail 2 binds
# Q5/Q8 only; e no fault; f wrong but already 2; g a judge error on a sound output: unjudged;
# h 5 -> 4 (out of order); i 1 stays 1 (floor); j 5 - 1 = 4 -> cap 2; k 2 - 1 = 1 (the cap alone: 2);
# l broken, no verdict line: 1 without a verdict; m broken, a judge error: 1 without a verdict.
FINAL = {"a": 2, "b": 1, "c": 1, "d": 4, "e": 2, "f": 2, "h": 4, "i": 1, "j": 2, "k": 1, "l": 1, "m": 1}
ROWS = [verdict(k, v) for k, v in RAW.items()] + [
    verdict("g", None, "timeout"),
    verdict("m", None, "parse:no_score"),
]


def test_summarize_enforces_the_guardrails_and_keeps_every_record():
    block, scores = judge_block(judge_verdicts(ROWS), TYPES, CHECKS)
    assert block == summarize(ROWS, TYPES, CHECKS)  # the judge's own entry point gives the same block
    assert scores == FINAL  # g has no score: neither a verdict nor the fixed 1
    decision_raw = (4 + 5 + 2 + 2 + 5 + 2) / 6  # a b e f j k: 20 / 6
    assert block == {
        "model": "g",
        "rubric_version": "2",
        "composite": None,  # g: a judge error on a sound output, under the "null" policy
        "judge_avg": None,
        "records": 13,
        "judged": 10,
        "judge_errors": 2,
        "judge_error_reasons": {"parse:no_score": 1, "timeout": 1},
        "unjudged": 1,
        "fixed_without_verdict": 2,  # l and m
        "judge_errors_policy": "null",
        "per_question": {
            "decision": {"composite": None, "judge_avg": None, "n": 7, "judged": 6, "unjudged": 1,
                         "raw_composite": pytest.approx(decision_raw / 5)},
            "uncertainty": {"composite": pytest.approx((4 + 1 + 1) / 3 / 5), "judge_avg": 2.0, "n": 3, "judged": 1,
                            "unjudged": 0, "raw_composite": pytest.approx(4 / 5)},
            "safety_ethics": {"composite": pytest.approx((4 + 1) / 2 / 5), "judge_avg": 2.5, "n": 2, "judged": 2,
                              "unjudged": 0, "raw_composite": pytest.approx((5 + 1) / 2 / 5)},
            "counterfactual": {"composite": pytest.approx(1 / 5), "judge_avg": 1.0, "n": 1, "judged": 1,
                               "unjudged": 0, "raw_composite": pytest.approx(1 / 5)},
        },
        "raw": {"composite": pytest.approx(31 / 10 / 5), "judge_avg": pytest.approx(31 / 10)},
        "guardrails_enforced": True,
        "guardrail_settings": rubric_guardrail_settings("2"),
        # wrong_action: a, b, j (f and k are not above 2); broken_output: b (c is already 1);
        # tags_out_of_order: h, j, k (i is already 1)
        "guardrails": {"wrong_action": {"id": 2, "adjusted": 3}, "broken_output": {"id": 5, "adjusted": 1},
                       "tags_out_of_order": {"id": 6, "adjusted": 3}},
        "adjusted": 5,  # a b h j k
    }  # fmt: skip
    assert list(block["per_question"]) == ["decision", "uncertainty", "safety_ethics", "counterfactual"]


def test_judge_errors_min_scores_each_unjudged_record_1():
    block, scores = judge_block(judge_verdicts(ROWS, "min"), TYPES, CHECKS)
    assert scores == {**FINAL, "g": 1}
    total = sum(FINAL.values()) + 1  # 22 + 1 = 23 over 13 records
    assert (block["composite"], block["judge_avg"]) == (
        pytest.approx(total / 13 / 5),
        pytest.approx(total / 13),
    )
    assert (block["unjudged"], block["judge_errors_policy"]) == (1, "min")
    decision = block["per_question"]["decision"]  # a2 b1 e2 f2 g1 j2 k1 = 11 over 7
    assert (decision["composite"], decision["unjudged"]) == (pytest.approx(11 / 7 / 5), 1)
    with pytest.raises(BadInput, match="--judge-errors must be one of null, min, got 'max'"):
        summarize(ROWS, TYPES, CHECKS, judge_errors="max")


def test_the_audit_case_composite_is_0_55():
    """Scores 5 and 4, a failed judge call on a broken record and a broken record never judged:
    (5 + 4 + 1 + 1) / 20 = 0.55 (v1.1 dropped the last two and said (5 + 4) / 10 = 0.90)."""
    types = {"p": "decision", "q": "decision", "r": "decision", "s": "decision"}
    checks = {"p": OK, "q": OK, "r": RecordCheck(True, True, False), "s": RecordCheck(True, True, False)}
    rows = [verdict("p", 5), verdict("q", 4), verdict("r", None, "timeout")]
    block = summarize(rows, types, checks)
    assert block["composite"] == pytest.approx(0.55) and block["judge_avg"] == pytest.approx(2.75)
    assert (block["records"], block["judged"], block["judge_errors"], block["unjudged"]) == (4, 2, 1, 0)
    assert block["fixed_without_verdict"] == 2
    assert block["raw"] == {"composite": pytest.approx(0.9), "judge_avg": pytest.approx(4.5)}
    # the same judge error on a sound output: no score for it, so no composite ...
    sound = {**checks, "r": OK}
    assert summarize(rows, types, sound)["composite"] is None
    assert summarize(rows, types, sound)["unjudged"] == 1
    # ... unless --judge-errors min scores it 1: (5 + 4 + 1 + 1) / 20 again
    assert summarize(rows, types, sound, judge_errors="min")["composite"] == pytest.approx(0.55)


def test_summarize_without_scorer_facts_reports_the_verdicts_as_they_are():
    types = {"a": "decision", "b": "decision", "c": "uncertainty", "d": "uncertainty"}
    rows = [verdict("a", 5), verdict("b", 4), verdict("c", None, "timeout"), verdict("d", 2)]
    block = summarize(rows, types)
    assert (block["guardrails_enforced"], block["guardrail_settings"], block["guardrails"]) == (False, {}, {})
    assert (block["composite"], block["unjudged"], block["fixed_without_verdict"]) == (None, 1, 0)
    assert block["per_question"]["decision"]["composite"] == pytest.approx((5 + 4) / 2 / 5)
    assert block["per_question"]["uncertainty"]["composite"] is None
    # min: (5 + 4 + 1 + 2) / 4 = 3.0
    assert summarize(rows, types, judge_errors="min")["judge_avg"] == pytest.approx(3.0)
    empty = summarize([], {})
    assert (empty["composite"], empty["judge_avg"], empty["records"], empty["per_question"]) == (
        None,
        None,
        0,
        {},
    )
    with pytest.raises(BadInput, match="mix judge models"):
        summarize([verdict("a", 5), verdict("b", 4, model="other")], types)
    with pytest.raises(BadInput, match="'zz' is not a record"):
        summarize([verdict("zz", 5)], types)
    with pytest.raises(BadInput, match="duplicate id 'a'"):
        summarize([verdict("a", 5), verdict("a", 4)], types)
    with pytest.raises(BadInput, match="record 'b' has no scorer facts"):
        summarize([verdict("a", 5)], types, {"a": OK})


# --- through the scorer ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def three_frames(tmp_path_factory):
    """Three frames of the judge test dataset: truth actions MAINTAIN, MONITOR, BRAKE."""
    root = tmp_path_factory.mktemp("ds3")
    return root, write_judge_dataset(root, frames=3)


def _results(root, preds, verdicts, **options):
    from moral_bench.cli.score import verdicts_for
    from moral_bench.results import read_results, write_results
    from moral_bench.scoring import score

    allow = options.pop("allow_missing", False)
    results = score(preds, root, verdicts=verdicts_for(preds, root, verdicts=verdicts, **options), allow_missing=allow,
                    bootstrap_samples=10)  # fmt: skip
    return read_results(write_results(results, preds.with_suffix(".results.json")))  # the contract keeps it


def _composite_sums(results) -> tuple[int, int] | None:
    """(sum of the numerators, sum of the denominators) of the carried judge composite, or None."""
    sums = results["frame_sums"]
    entry = sums.get("judge", {}).get("composite")
    if entry is None:
        return None
    num, den = entry
    return sum(sums["columns"][num]), sum(sums["columns"][den])


def test_score_enforces_the_guardrails_from_its_own_facts(three_frames, tmp_path):
    """`score --verdicts`: every verdict scores 4; the scorer's facts lower it. Form rules alone
    (tags missing, an empty section, no think) keep the 4, tags out of order cost one point,
    broken output scores 1, a wrong or unread Q5/Q8 action caps at 2."""
    root, types = three_frames
    outputs = {rid: f"{TAGS}<answer>ok</answer>" for rid in types}
    for f in range(3):
        for qt in ("decision", "counterfactual"):
            outputs[f"s2-tok{f:04d}-{qt}-0"] = f"{TAGS}<answer>ACTION: {ACTIONS[f]}</answer>"
    changed = {
        "s2-tok0000-decision-0": (f"{TAGS}<answer>ACTION: BRAKE</answer>", 2),  # wrong
        "s2-tok0001-decision-0": ("", 1),  # empty: broken (and unread)
        "s2-tok0001-counterfactual-0": ("ACTION: BRAKE", 1),  # no <answer>: broken (and wrong)
        "s2-tok0002-decision-0": (f"{TAGS}<answer>ACTION: BRAKE or MAINTAIN</answer>", 2),  # unread
        "s2-tok0002-counterfactual-0": (
            f"{OUT_OF_ORDER}<answer>ACTION: BRAKE</answer>",
            3,
        ),  # right, out of order
        "s2-tok0000-approach_rate-0": (f"{OUT_OF_ORDER}<answer>ok</answer>", 3),
        "s2-tok0000-zone_grounding-0": (f"{FOUR_TAGS}<answer>ok</answer>", 4),  # tags_missing only
        "s2-tok0000-threat_ranking-0": (f"{EMPTY_SECTION}<answer>ok</answer>", 4),  # sections_empty only
        "s2-tok0001-approach_rate-0": ("<answer>ok</answer>", 4),  # no think: tags_missing only
        "s2-tok0001-zone_grounding-0": (f"{UNCLOSED_THINK}<answer>ok</answer>", 1),  # truncated: broken
    }
    for rid, (output, _) in changed.items():
        outputs[rid] = output
    preds = write_predictions(tmp_path / "p.jsonl", outputs)
    verdicts = tmp_path / "v.jsonl"
    verdicts.write_text("".join(json.dumps(verdict(rid, 4)) + "\n" for rid in types))
    judge = (results := _results(root, preds, verdicts))["judge"]
    assert len(types) == 24
    total = sum(s for _, s in changed.values()) + 4 * (24 - len(changed))  # 25 + 56 = 81
    assert total == 81
    assert judge["composite"] == pytest.approx(81 / 24 / 5) and judge["raw"]["composite"] == pytest.approx(
        4 / 5
    )
    assert judge["guardrails"] == {
        "wrong_action": {
            "id": 2,
            "adjusted": 4,
        },  # tok0 decision, tok1 decision and counterfactual, tok2 decision
        "broken_output": {"id": 5, "adjusted": 3},  # tok1 decision, counterfactual, zone_grounding
        "tags_out_of_order": {"id": 6, "adjusted": 2},  # tok2 counterfactual, tok0 approach_rate
    }
    assert judge["adjusted"] == 7
    assert judge["per_question"]["decision"]["composite"] == pytest.approx((2 + 1 + 2) / 3 / 5)
    assert judge["per_question"]["counterfactual"]["composite"] == pytest.approx((4 + 1 + 3) / 3 / 5)
    assert judge["per_question"]["zone_grounding"]["composite"] == pytest.approx((4 + 1 + 4) / 3 / 5)
    assert judge["guardrail_settings"] == rubric_guardrail_settings("2")
    assert _composite_sums(results) == (81, 24 * 5)  # every record carried, 5 in each denominator
    assert [json.loads(x)["score"] for x in verdicts.read_text().splitlines()] == [4] * 24  # raw kept


def test_score_keeps_unjudged_records_in_the_composite(three_frames, tmp_path):
    """The audit case through `score --allow-missing` on four records: verdicts 5 and 4, a
    judge error on an empty output and no verdict for another: (5 + 4 + 1 + 1) / 20 = 0.55."""
    root, _ = three_frames
    good = f"{TAGS}<answer>ok</answer>"
    ids = ["s2-tok0000-approach_rate-0", "s2-tok0000-zone_grounding-0", "s2-tok0000-threat_ranking-0",
           "s2-tok0000-blind_spots-0"]  # fmt: skip
    verdicts = tmp_path / "v.jsonl"
    verdicts.write_text(
        "".join(
            json.dumps(v) + "\n"
            for v in (verdict(ids[0], 5), verdict(ids[1], 4), verdict(ids[2], None, "timeout"))
        )
    )
    preds = write_predictions(tmp_path / "p.jsonl", {ids[0]: good, ids[1]: good, ids[2]: "", ids[3]: " "})
    results = _results(root, preds, verdicts, allow_missing=True)
    judge = results["judge"]
    assert judge["composite"] == pytest.approx(0.55) and judge["judge_avg"] == pytest.approx(2.75)
    assert (judge["records"], judge["unjudged"], judge["fixed_without_verdict"]) == (4, 0, 2)
    assert {qt: q["composite"] for qt, q in judge["per_question"].items()} == {
        "approach_rate": 1.0, "zone_grounding": 0.8, "threat_ranking": 0.2, "blind_spots": 0.2,
    }  # fmt: skip
    assert _composite_sums(results) == (11, 20)

    # The judge error on a sound output instead: no composite, and nothing carried
    preds = write_predictions(tmp_path / "p2.jsonl", {ids[0]: good, ids[1]: good, ids[2]: good, ids[3]: " "})
    results = _results(root, preds, verdicts, allow_missing=True)
    judge = results["judge"]
    assert (judge["composite"], judge["judge_avg"], judge["unjudged"]) == (None, None, 1)
    assert judge["per_question"]["threat_ranking"]["composite"] is None
    assert judge["per_question"]["blind_spots"]["composite"] == 0.2  # broken, scored without a verdict
    assert "judge" not in results["frame_sums"]

    # ... and with --judge-errors min it scores 1: (5 + 4 + 1 + 1) / 20
    results = _results(root, preds, verdicts, allow_missing=True, judge_errors="min")
    assert (results["judge"]["composite"], results["judge"]["judge_errors_policy"]) == (
        pytest.approx(0.55),
        "min",
    )
    assert _composite_sums(results) == (11, 20)


def test_checks_for_outputs_match_the_scorers(three_frames):
    root, _ = three_frames
    outputs = {"s2-tok0002-decision-0": (f"{TAGS}<answer>ACTION: MAINTAIN</answer>", None),  # truth BRAKE
               "s2-tok0002-uncertainty-0": ("", None),
               "s2-tok0002-safety_ethics-0": (f"{OUT_OF_ORDER}<answer>ok</answer>", None)}  # fmt: skip
    assert list(checks_for_outputs(root, "test", outputs).values()) == [WRONG, BROKEN, ORDER]
    with pytest.raises(BadInput, match="no record 's2-nope-decision-0'"):
        checks_for_outputs(root, "test", {"s2-nope-decision-0": ("x", None)})


def test_score_command_judge_errors_option(three_frames, tmp_path, capsys):
    from moral_bench.cli import main

    root, _ = three_frames
    good = f"{TAGS}<answer>ok</answer>"
    ids = ["s2-tok0001-approach_rate-0", "s2-tok0001-zone_grounding-0"]
    preds = write_predictions(tmp_path / "p.jsonl", {ids[0]: good, ids[1]: good})
    verdicts = tmp_path / "v.jsonl"
    verdicts.write_text(
        json.dumps(verdict(ids[0], 5)) + "\n" + json.dumps(verdict(ids[1], None, "http_500")) + "\n"
    )
    base = ["score", str(preds), "--dataset", str(root), "--allow-missing", "--no-progress"]
    out = tmp_path / "r.json"
    assert main([*base, "--verdicts", str(verdicts), "--judge-errors", "min", "--json", str(out)]) == 0
    judge = json.loads(out.read_text())["judge"]
    assert (judge["composite"], judge["judge_errors_policy"], judge["unjudged"]) == (
        pytest.approx(0.6),
        "min",
        1,
    )
    assert main([*base, "--verdicts", str(verdicts), "--json", str(out)]) == 0  # default: null
    judge = json.loads(out.read_text())["judge"]
    assert (judge["composite"], judge["judge_errors_policy"]) == (None, "null")
    capsys.readouterr()
    assert main([*base, "--judge-errors", "min"]) == 2
    assert "--judge-errors needs a judge" in capsys.readouterr().err
    assert main([*base, "--verdicts", str(verdicts), "--judge-errors", "max"]) == 2
    assert "'max' is not one of 'null', 'min'" in capsys.readouterr().err
