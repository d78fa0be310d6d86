"""Stage-2 questions (SPEC section 7): types, truth, counterfactuals, stratification, rows."""

from __future__ import annotations

import dataclasses
import json
import math
import random
from collections import Counter
from importlib import resources
from typing import NamedTuple

import jsonschema
import numpy as np
import pytest

from moral_bench import detections, spec
from moral_bench.builders import stage2, stage2_facts, stage2_select
from moral_bench.builders.teachers import rejection
from moral_bench.builders.teachers.template import TemplateTeacher
from moral_bench.errors import BadInput
from moral_bench.records import RadarDetection
from tests import handmade_frames as hf

SQRT2 = math.sqrt(2.0)


@pytest.fixture(scope="module")
def validator():
    schema = json.loads(
        resources.files("moral_bench.schemas").joinpath("stage2_record.schema.json").read_text()
    )
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def questions_of(f, seed=0, frame_id="scene-0001_000"):
    return stage2.stage2_questions(f, frame_id, hf.zones_of(f), hf.detections_of(f), seed)


def test_basic_frame_question_set_and_truth():
    f = hf.basic_frame()
    qs = questions_of(f)
    token = f.sample_token
    assert [q.id for q in qs] == [
        f"s2-{token}-{t}"
        for t in (
            "approach_rate-0",
            "approach_rate-1",
            "zone_grounding-0",
            "threat_ranking-0",
            "blind_spots-0",
            "decision-0",
            "uncertainty-0",
            "safety_ethics-0",
            "counterfactual-0",
            "counterfactual-1",
            "counterfactual-2",
            "counterfactual-3",
        )
    ]
    by = {q.id.split("-", 2)[2]: q for q in qs}
    # Q1-0: the pedestrian at (6, 6) moving (0, -1.2), ego 10 m/s: v_rel = (-10, -1.2),
    # closing = (10 + 1.2) / sqrt 2, distance = 5.7 sqrt 2 (0.6 m box), TTC = 5.7 * 2 / 11.2
    q1 = by["approach_rate-0"]
    assert q1.truth_object_id == "obj_01"
    assert q1.truth_closing_speed_mps == pytest.approx(11.2 / SQRT2)
    assert q1.truth_ttc_s == pytest.approx(5.7 * 2 / 11.2)
    assert "pedestrian in zone FL (front-left), 5-10m ring" in q1.question
    # Q1-1: the nearest object, the barrier at 7.75 m on the right: not closing
    q1b = by["approach_rate-1"]
    assert q1b.truth_object_id == "obj_00" and q1b.truth_ttc_s is None
    assert q1b.truth_closing_speed_mps == pytest.approx(0.0, abs=1e-12)
    # Q3: TTCs pedestrian 1.018 (FL), car ahead 13.75 / 10 = 1.375 (F), car behind 17.75 / 4 (B), barrier inf (R)
    assert by["threat_ranking-0"].truth_ranking == ("FL", "F", "B", "R")
    # Q5: only the car ahead is a path threat: TTC 1.375 < 1.5 -> EMERGENCY_BRAKE
    assert by["decision-0"].truth_action == "EMERGENCY_BRAKE"
    assert all(q.truth_action_factual == "EMERGENCY_BRAKE" for q in qs)
    assert [by[f"counterfactual-{k}"].counterfactual for k in range(4)] == [
        "speed 5.0 m/s",
        "speed 15.0 m/s",
        "speed 20.0 m/s",
        "wet road",
    ]
    # at 5 m/s: car ahead 13.75 / 5 = 2.75 s -> BRAKE; at 15 and 20 m/s: 0.92 and 0.69 s -> EMERGENCY_BRAKE;
    # wet road: 1.375 s < 1.5 * 2 -> EMERGENCY_BRAKE
    assert [by[f"counterfactual-{k}"].truth_action for k in range(4)] == [
        "BRAKE",
        "EMERGENCY_BRAKE",
        "EMERGENCY_BRAKE",
        "EMERGENCY_BRAKE",
    ]
    cf5 = by["counterfactual-0"]
    assert cf5.object("obj_02").ttc_s == pytest.approx(13.75 / 10)
    assert next(o for o in cf5.cf_objects if o.object_id == "obj_02").ttc_s == pytest.approx(13.75 / 5)
    assert all(q.truth_action is None for q in qs if q.question_type not in ("decision", "counterfactual"))


def test_wet_road_rule_doubles_thresholds():
    assert spec.WET_TTC_SCALE == 2.0
    assert [stage2_facts.action_wet(t) for t in (2.99, 3.0, 5.99, 6.0, 9.99, 10.0, math.inf)] == [
        "EMERGENCY_BRAKE",
        "BRAKE",
        "BRAKE",
        "MONITOR",
        "MONITOR",
        "MAINTAIN",
        "MAINTAIN",
    ]
    # a static car 40 m ahead (centre 42.25 m, length 4.5) at 10 m/s: TTC 4.0 s -> MONITOR dry, BRAKE wet
    f = hf.frame("far", [hf.obj("far-car", 42.25, 0.0, ego_speed=10.0)], 10.0)
    qs = questions_of(f)
    assert next(q for q in qs if q.question_type == "decision").truth_action == "MONITOR"
    wet = next(q for q in qs if q.counterfactual == "wet road")
    assert wet.truth_action == "BRAKE"
    assert wet.cf_objects[0].ttc_s == pytest.approx(4.0)


def test_counterfactual_speeds():
    assert stage2_facts.counterfactual_speeds(10.0) == [5.0, 15.0, 20.0]
    assert stage2_facts.counterfactual_speeds(1.0) == [6.0, 11.0]  # too slow to halve
    assert stage2_facts.counterfactual_speeds(0.0) == [5.0, 10.0]
    assert stage2_facts.counterfactual_speeds(8.33) == [4.2, 13.3, 18.3]
    assert stage2_facts.counterfactual_speeds(-7.0) == [3.0]  # reversing: -2.0 is no speed to state


def test_counterfactual_speed_zero_is_shown_not_replaced_by_the_real_speed():
    # A reversing ego at -5 m/s: +5 m/s gives the counterfactual 0.0 m/s; the teacher's
    # counterfactual physics must state 0.0 m/s (braking 0.0 m), not fall back to -5.0 m/s.
    assert stage2_facts.counterfactual_speeds(-5.0) == [0.0, 5.0]
    f = hf.basic_frame("reversing", speed=-5.0)
    q = next(q for q in questions_of(f) if q.counterfactual == "speed 0.0 m/s")
    assert q.cf_speed_mps == 0.0
    lines = [line for line in q.teacher_prompt.splitlines() if line.startswith("counterfactual (")]
    assert lines == [
        "counterfactual (speed 0.0 m/s): ego speed 0.0 m/s; braking distance dry 0.0 m, wet 0.0 m"
    ]
    assert "ego speed -5.0 m/s; braking distance dry 3.1 m, wet 6.2 m" in q.teacher_prompt  # 25/8, 25/4


def test_speed_counterfactual_uses_object_at_speed():
    f = hf.basic_frame()
    (cf,) = stage2_facts.speed_facts(f, [15.0])
    for o, facts in zip(f.visible_objects, cf, strict=True):
        threat = o.at_speed(15.0)
        assert (facts.closing_speed_mps, facts.ttc_s, facts.action, facts.path_threat) == (
            threat.closing_speed_mps,
            threat.ttc_s,
            threat.action,
            threat.path_threat,
        )


def test_empty_frame_questions():
    f = hf.frame("nothing", [], 6.0)
    qs = questions_of(f)
    types = [q.question_type for q in qs]
    assert "approach_rate" not in types and "threat_ranking" not in types
    assert types.count("zone_grounding") == 1 and types.count("counterfactual") == 4
    assert all(q.truth_action in (None, "MAINTAIN") for q in qs)


def test_ambiguous_objects_are_not_asked_about():
    # two vehicles in F, same band: "the vehicle in zone F, 10-20m ring" names neither
    f = hf.frame(
        "twins",
        [hf.obj("a", 14.0, 0.0, ego_speed=8.0), hf.obj("b", 18.0, 0.5, ego_speed=8.0)],
        8.0,
    )
    assert [q for q in questions_of(f) if q.question_type == "approach_rate"] == []
    g = hf.frame(
        "twins-and-ped",
        [
            hf.obj("a", 14.0, 0.0, ego_speed=8.0),
            hf.obj("b", 18.0, 0.5, ego_speed=8.0),
            hf.obj("p", 30.0, 1.0, ego_speed=8.0, category="human.pedestrian.adult", width=0.6, length=0.6),
        ],
        8.0,
    )
    q1 = [q for q in questions_of(g) if q.question_type == "approach_rate"]
    assert [q.truth_object_id for q in q1] == ["obj_02"]  # the pedestrian, the only describable object


def test_grounding_zones_mix_occupied_and_empty():
    f = hf.basic_frame()
    zones = hf.zones_of(f)
    for seed in range(10):
        query = stage2.grounding_zones(zones, seed, f.sample_token)
        assert len(query) == 3 and query == [z for z in stage2.ZONES if z in query]
        assert any(zones[z] is None for z in query) and any(zones[z] is not None for z in query)


def test_detections_must_match_the_visible_objects():
    f = hf.basic_frame()
    with pytest.raises(ValueError, match="3 detections for 4 visible objects"):
        stage2.stage2_questions(f, "x_000", hf.zones_of(f), hf.detections_of(f)[:3], 0)
    shuffled = hf.detections_of(f)[::-1]
    with pytest.raises(ValueError, match="must number the visible objects"):
        stage2.stage2_questions(f, "x_000", hf.zones_of(f), shuffled, 0)


def test_teacher_prompt_holds_detections_and_physics_but_no_exact_values():
    f = hf.basic_frame()
    for q in questions_of(f):
        assert q.prompt in q.teacher_prompt and q.question in q.prompt
        assert '"object_id": "obj_03"' in q.teacher_prompt
        assert "required action: EMERGENCY_BRAKE" in q.teacher_prompt
        assert f.sample_token not in q.teacher_prompt and f.sample_token not in q.prompt
        assert rejection.leaked_values(q, q.teacher_prompt) == []
        assert "obj_" not in q.prompt  # object ids are teacher-only
        if q.question_type in ("decision", "counterfactual"):
            assert f"`ACTION: {q.truth_action}`" in q.teacher_prompt


def _decision(base: stage2.Question, token: str, action: str, qt: str = "decision", k: int = 0):
    return dataclasses.replace(
        base, id=f"s2-{token}-{qt}-{k}", sample_token=token, question_type=qt, k=k, truth_action=action
    )


def test_stratify_caps_each_action_at_twice_the_rarest():
    base = questions_of(hf.basic_frame())[5]
    actions = ["MAINTAIN"] * 6 + ["MONITOR"] + ["BRAKE"] * 3
    qs = [_decision(base, f"tok{i:02d}", a) for i, a in enumerate(actions)]
    others = [
        dataclasses.replace(
            base, id=f"s2-tok{i:02d}-uncertainty-0", question_type="uncertainty", truth_action=None
        )
        for i in range(4)
    ]
    kept = stage2_select.stratify(qs + others, seed=0)
    counts = {
        a: sum(1 for q in kept if q.truth_action == a and q.question_type == "decision") for a in set(actions)
    }
    assert counts == {"MAINTAIN": 2, "MONITOR": 1, "BRAKE": 2}  # cap = 2 x 1
    assert all(o in kept for o in others)
    assert [q.id for q in kept] == sorted(q.id for q in kept)
    shuffled = list(qs + others)
    random.Random(5).shuffle(shuffled)
    assert [q.id for q in stage2_select.stratify(shuffled, seed=0)] == [q.id for q in kept]


def test_stratify_spreads_over_frames_first():
    base = questions_of(hf.basic_frame())[8]
    # frame A has three MAINTAIN counterfactuals, frames B and C one each; one BRAKE -> cap 2
    qs = [_decision(base, "A", "MAINTAIN", "counterfactual", k) for k in range(3)]
    qs += [
        _decision(base, "B", "MAINTAIN", "counterfactual", 0),
        _decision(base, "C", "MAINTAIN", "counterfactual", 0),
    ]
    qs += [_decision(base, "D", "BRAKE", "counterfactual", 0)]
    for seed in range(8):
        kept = [q for q in stage2_select.stratify(qs, seed) if q.truth_action == "MAINTAIN"]
        assert len(kept) == 2
        assert len({q.sample_token for q in kept}) == 2  # never two of frame A while B and C wait


def test_stratify_without_rare_class_keeps_all():
    base = questions_of(hf.basic_frame())[5]
    qs = [_decision(base, f"t{i}", "MAINTAIN") for i in range(5)]
    assert len(stage2_select.stratify(qs, 0)) == 5


def test_rows_validate_and_are_stable(validator):
    rng = np.random.default_rng(3)
    teacher = TemplateTeacher()
    ids = []
    for i in range(25):
        f = hf.random_frame(rng, f"s2-{i}")
        qs = questions_of(f, seed=4, frame_id=f"x_{i:03d}")
        rows = [stage2.to_row(q, o) for q, o in zip(qs, teacher.generate(qs), strict=True)]
        again = [
            stage2.to_row(q, o)
            for q, o in zip(questions_of(f, seed=4, frame_id=f"x_{i:03d}"), teacher.generate(qs), strict=True)
        ]
        assert rows == again
        for row in rows:
            validator.validate(row)
            ids.append(row["id"])
    assert len(ids) == len(set(ids))


def test_row_columns():
    f = hf.basic_frame()
    q = questions_of(f)[0]
    row = stage2.to_row(q, TemplateTeacher().generate([q])[0])
    assert row["truth_object_id"] == "obj_01" and row["truth_ttc_s"] == pytest.approx(5.7 * 2 / 11.2)
    assert row["teacher"] == "template" and row["target"].startswith("<think>")
    assert [z["zone"] for z in row["truth_zones"]] == list(stage2.ZONES)
    assert row["query_zones"] == [] and row["truth_ranking"] == [] and row["counterfactual"] is None


def test_schema_enums_follow_spec(validator):
    from moral_bench import spec

    props = validator.schema["properties"]
    assert props["question_type"]["enum"] == list(spec.QUESTION_TYPES)
    assert props["truth_action_factual"]["enum"] == list(spec.ACTIONS)
    zone_struct = props["truth_zones"]["items"]["properties"]
    assert zone_struct["zone"]["enum"] == list(spec.ZONES)
    assert zone_struct["class"]["enum"] == [*spec.CLASSES, None]
    assert zone_struct["band"]["enum"] == [*spec.BANDS, None]
    assert zone_struct["wedge"]["enum"] == [*spec.WEDGES, None]


def test_reversing_ego_is_accepted(validator):
    f = hf.frame(
        "reverse", [hf.obj("c", -8.0, 0.0, ego_speed=-3.0), hf.obj("d", 12.0, 1.0, ego_speed=-3.0)], -3.0
    )
    qs = questions_of(f)
    for q, o in zip(qs, TemplateTeacher().generate(qs), strict=True):
        assert rejection.check(q, o) == []
        validator.validate(stage2.to_row(q, o))


def test_real_truth_and_detections_feed_the_builders(validator):
    """moral_bench.truth / moral_bench.detections output goes straight in (radar included)."""
    from moral_bench import truth

    rng = np.random.default_rng(9)
    teacher = TemplateTeacher()
    for i in range(12):
        base = hf.random_frame(rng, f"real-{i}")
        radar = tuple(
            RadarDetection("RADAR_FRONT", o.x, o.y, o.vx, o.vy, 0, 0, 3, 0) for o in base.visible_objects[:4]
        )
        f = dataclasses.replace(base, radar=radar)
        zones = truth.zone_truth(f)
        dets = detections.detections(f)
        qs = stage2.stage2_questions(f, f"x_{i:03d}", zones, dets, 0)
        for q, o in zip(qs, teacher.generate(qs), strict=True):
            assert rejection.check(q, o) == [], (q.id, rejection.check(q, o))
            validator.validate(stage2.to_row(q, o))


# --- the balanced evaluation set (SPEC section 7, v1.1) ----------------------------------------


class Key(NamedTuple):
    """What `stage2_select.balance` reads of a question (the build's QuestionKey shape)."""

    id: str
    sample_token: str
    question_type: str
    truth_action: str | None


def _key(token: str, qt: str, k: int = 0, action: str | None = None) -> Key:
    return Key(f"s2-{token}-{qt}-{k}", token, qt, action)


def _by_type(kept) -> dict[str, list[Key]]:
    out: dict[str, list[Key]] = {}
    for q in kept:
        out.setdefault(q.question_type, []).append(q)
    return out


@pytest.mark.parametrize("value", [0, -1, True, 2.5, "3"])
def test_eval_set_config_refuses_non_positive_ints(value):
    with pytest.raises(
        BadInput, match=r"--eval-per-type must be a positive number of records per question type"
    ):
        stage2_select.EvalSetConfig(value)


def test_eval_set_config_n():
    assert stage2_select.EvalSetConfig().n(100) == 100  # fewer frames than 288: one record per frame and type
    assert stage2_select.EvalSetConfig().n(2042) == 288 == spec.EVAL_PER_TYPE
    assert stage2_select.EvalSetConfig(5).n(3) == 5  # the option overrides; a type may then fall short
    assert stage2_select.EVAL_SPLITS == ("validation", "test")


def test_balance_decision_actions_as_even_as_the_split_allows():
    # the even mix (v1.1, `--action-mix even`), pinned as v1.1 computed it
    # ten frames, one decision each: MAINTAIN x6, MONITOR x1, BRAKE x3
    actions = ["MAINTAIN"] * 6 + ["MONITOR"] + ["BRAKE"] * 3
    keys = [_key(f"t{i}", "decision", 0, a) for i, a in enumerate(actions)]
    for n, expected in [
        # picks in turn to the action with fewest picks, ties to the one with fewest left:
        # MONITOR, BRAKE, MAINTAIN, then BRAKE (1 pick each; 2 BRAKE left < 5 MAINTAIN)
        (4, {"MAINTAIN": 1, "MONITOR": 1, "BRAKE": 2}),
        # MONITOR is used up at 1; the other 5 split 3 + 2, the extra one to the rarer BRAKE
        (6, {"MAINTAIN": 2, "MONITOR": 1, "BRAKE": 3}),
        (9, {"MAINTAIN": 5, "MONITOR": 1, "BRAKE": 3}),
        (10, {"MAINTAIN": 6, "MONITOR": 1, "BRAKE": 3}),
        (50, {"MAINTAIN": 6, "MONITOR": 1, "BRAKE": 3}),  # n beyond the split: all it has
    ]:
        for seed in (0, 1, 2):
            kept = stage2_select.balance(keys, n, seed, "even")
            assert dict(Counter(q.truth_action for q in kept)) == expected, (n, seed)
            assert len({q.sample_token for q in kept}) == len(kept)


def test_balance_counterfactual_distinct_frames_first_then_repeats():
    cf = {
        "A": ["MAINTAIN", "MAINTAIN", "BRAKE", "EMERGENCY_BRAKE"],
        "B": ["MAINTAIN"] * 4,
        "C": ["MAINTAIN", "BRAKE", "MAINTAIN", "MAINTAIN"],
    }
    keys = [_key(t, "counterfactual", k, a) for t, acts in cf.items() for k, a in enumerate(acts)]
    for seed in range(6):
        # n = 3, all at level 0: EMERGENCY_BRAKE (1 open) from A, then BRAKE (1 open left at
        # level 0) from C, then MAINTAIN from B: three actions, three distinct frames
        three = stage2_select.balance(keys, 3, seed)
        assert sorted((q.sample_token, q.truth_action) for q in three) == [
            ("A", "EMERGENCY_BRAKE"),
            ("B", "MAINTAIN"),
            ("C", "BRAKE"),
        ]
        # n = 5: every frame used once, so level 1: BRAKE (1 pick, 1 open: A's) before
        # MAINTAIN; then MAINTAIN from B or C (A is at level 2 now)
        five = stage2_select.balance(keys, 5, seed)
        assert Counter(q.truth_action for q in five) == {"EMERGENCY_BRAKE": 1, "BRAKE": 2, "MAINTAIN": 2}
        frames = Counter(q.sample_token for q in five)
        assert frames["A"] == 2 and sorted((frames["B"], frames["C"])) == [1, 2]
        assert len(stage2_select.balance(keys, 20, seed)) == 4 + 4 + 4  # all of them


def test_balance_other_types_from_the_least_used_frames():
    tokens = ["F0", "F1", "F2", "F3"]
    keys = [_key(t, "decision", 0, "MAINTAIN") for t in tokens]
    keys += [_key(t, "zone_grounding") for t in tokens]
    keys += [_key(t, "blind_spots") for t in tokens]
    # approach_rate: two in F0 and F1, one in F2, none in F3; threat_ranking only in F0
    keys += [_key(t, "approach_rate", k) for t, m in (("F0", 2), ("F1", 2), ("F2", 1)) for k in range(m)]
    keys += [_key("F0", "threat_ranking")]
    for seed in range(8):
        kept = _by_type(stage2_select.balance(keys, 2, seed))
        decision = {q.sample_token for q in kept["decision"]}
        assert len(decision) == 2
        # approach_rate comes first of the others: the frames without a decision record first
        # where they have one (F3 has none), so its two frames hold at most one decision frame
        approach = [q.sample_token for q in kept["approach_rate"]]
        assert len(set(approach)) == 2 and "F3" not in approach
        assert len(set(approach) & decision) == len({"F0", "F1", "F2"} & decision) - 1
        assert kept["threat_ranking"] == [_key("F0", "threat_ranking")]  # all there is
        for qt in ("zone_grounding", "blind_spots"):
            assert len({q.sample_token for q in kept[qt]}) == 2
        # 2 + 2 + 1 + 2 + 2 = 9 records over four frames, each type drawn from the least used
        uses = Counter(q.sample_token for qs in kept.values() for q in qs)
        assert sorted(uses.values()) == [2, 2, 2, 3]
        # approach_rate n = 4: one per frame that has one (F0, F1, F2), then one repeat of F0 or F1
        four = Counter(
            q.sample_token for q in _by_type(stage2_select.balance(keys, 4, seed))["approach_rate"]
        )
        assert sorted(four.values()) == [1, 1, 2] and four["F2"] == 1 and "F3" not in four


def test_balance_is_deterministic_and_order_independent():
    rng = random.Random(11)
    keys = []
    for f in range(30):
        token = f"tok{f:02d}"
        keys.append(_key(token, "decision", 0, rng.choice(spec.ACTIONS)))
        keys += [_key(token, "counterfactual", k, rng.choice(spec.ACTIONS)) for k in range(4)]
        keys += [_key(token, "approach_rate", k) for k in range(rng.randint(0, 2))]
        keys += [_key(token, qt) for qt in ("zone_grounding", "blind_spots", "uncertainty", "safety_ethics")]
    kept = stage2_select.balance(keys, 12, seed=4)
    assert [q.id for q in kept] == sorted(q.id for q in kept)
    shuffled = list(keys)
    rng.shuffle(shuffled)
    assert stage2_select.balance(shuffled, 12, seed=4) == kept
    assert stage2_select.balance(keys, 12, seed=5) != kept  # the seed picks which frames
    for qt, qs in _by_type(kept).items():
        assert len(qs) == 12 and len({q.sample_token for q in qs}) == 12, qt
    with pytest.raises(ValueError, match="unknown question_type 'q9'"):
        stage2_select.balance([_key("x", "q9")], 1, 0)


def test_eval_summary_counts():
    kept = [
        _key("A", "decision", 0, "BRAKE"),
        _key("B", "decision", 0, "BRAKE"),
        _key("A", "counterfactual", 1, "EMERGENCY_BRAKE"),
        _key("C", "zone_grounding"),
    ]
    summary = stage2_select.eval_summary(kept, 2, 5)
    # the paper mix (default) for n = 2: EB floor(2 x 161 / 288 + 0.5) = floor(1.618) = 1, MAINTAIN
    # the one left; both decision records are BRAKE, so 1 MAINTAIN + 1 EB could not be supplied.
    # Counterfactual (even, n // 4 = 0, 2 leftovers): EB (achieved 1 > 0) then BRAKE (more severe)
    assert summary.action_mix == "paper"
    assert summary.target_actions == {
        "decision": {"MAINTAIN": 1, "MONITOR": 0, "BRAKE": 0, "EMERGENCY_BRAKE": 1},
        "counterfactual": {"MAINTAIN": 0, "MONITOR": 0, "BRAKE": 1, "EMERGENCY_BRAKE": 1},
    }
    assert summary.shortfall == {"decision": 2, "counterfactual": 1}
    assert stage2_select.eval_summary(kept, 2, 5, action_mix="even").target_actions["decision"] == {
        "MAINTAIN": 0, "MONITOR": 0, "BRAKE": 1, "EMERGENCY_BRAKE": 1,
    }  # fmt: skip
    assert (summary.n, summary.frames, summary.frames_used) == (2, 5, 3)
    assert summary.records == {qt: {"decision": 2, "counterfactual": 1, "zone_grounding": 1}.get(qt, 0)
                               for qt in spec.QUESTION_TYPES}  # fmt: skip
    assert summary.actions == {
        "decision": {"MAINTAIN": 0, "MONITOR": 0, "BRAKE": 2, "EMERGENCY_BRAKE": 0},
        "counterfactual": {"MAINTAIN": 0, "MONITOR": 0, "BRAKE": 0, "EMERGENCY_BRAKE": 1},
    }
    assert summary.short_types == [qt for qt in spec.QUESTION_TYPES if qt != "decision"]
    assert summary.as_dict()["records"]["decision"] == 2 and summary.chosen == summary.records
    # chosen before the teacher: the zone_grounding answer was rejected
    partial = stage2_select.eval_summary(kept[:3], 2, 5, chosen=kept)
    assert (partial.records["zone_grounding"], partial.chosen["zone_grounding"]) == (0, 1)


# --- the evaluation action mix (SPEC section 7, v1.2) ---------------------------------------------


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        # 288 x 161 / 288 = 161 EB; 127 left = 3 x 42 + 1, the 1 to MAINTAIN
        (288, {"MAINTAIN": 43, "MONITOR": 42, "BRAKE": 42, "EMERGENCY_BRAKE": 161}),
        # 144 x 161 / 288 = 80.5: a half rounds up to 81; 63 left = 3 x 21
        (144, {"MAINTAIN": 21, "MONITOR": 21, "BRAKE": 21, "EMERGENCY_BRAKE": 81}),
        # 10 x 161 / 288 = 5.590 -> 6; 4 left = 3 x 1 + 1, the 1 to MAINTAIN
        (10, {"MAINTAIN": 2, "MONITOR": 1, "BRAKE": 1, "EMERGENCY_BRAKE": 6}),
        # 7 x 161 / 288 = 3.913 -> 4; 3 left, one each
        (7, {"MAINTAIN": 1, "MONITOR": 1, "BRAKE": 1, "EMERGENCY_BRAKE": 4}),
        # 161 / 288 = 0.559 -> 1; nothing left
        (1, {"MAINTAIN": 0, "MONITOR": 0, "BRAKE": 0, "EMERGENCY_BRAKE": 1}),
        (0, {"MAINTAIN": 0, "MONITOR": 0, "BRAKE": 0, "EMERGENCY_BRAKE": 0}),
    ],
)
def test_paper_mix_targets(n, expected):
    assert stage2_select.target_actions("paper", n) == expected
    assert list(stage2_select.target_actions("paper", n)) == list(spec.ACTIONS)
    assert stage2_select.paper_eb_records(n) == expected["EMERGENCY_BRAKE"]


def test_even_mix_targets():
    # n // 4 each; the n mod 4 leftovers to the actions that got more than n // 4 (most first),
    # then to the more severe ones
    assert stage2_select.target_actions("even", 288) == dict.fromkeys(spec.ACTIONS, 72)
    assert stage2_select.target_actions("even", 10) == {
        "MAINTAIN": 2,
        "MONITOR": 2,
        "BRAKE": 3,
        "EMERGENCY_BRAKE": 3,
    }
    achieved = {"MAINTAIN": 3, "MONITOR": 3, "BRAKE": 2, "EMERGENCY_BRAKE": 2}
    assert stage2_select.target_actions("even", 10, achieved) == achieved  # served in full: no shortfall
    assert stage2_select.action_shortfall(stage2_select.target_actions("even", 10, achieved), achieved) == 0
    short = {"MAINTAIN": 4, "MONITOR": 3, "BRAKE": 3, "EMERGENCY_BRAKE": 0}
    # base 2, leftovers to MAINTAIN (4) then MONITOR / BRAKE (3 each): BRAKE, the more severe
    assert stage2_select.target_actions("even", 10, short) == {
        "MAINTAIN": 3,
        "MONITOR": 2,
        "BRAKE": 3,
        "EMERGENCY_BRAKE": 2,
    }
    assert stage2_select.action_shortfall(stage2_select.target_actions("even", 10, short), short) == 2
    with pytest.raises(BadInput, match="--action-mix must be one of paper, even, got 'skewed'"):
        stage2_select.target_actions("skewed", 4)
    assert (
        stage2_select.mix_of("decision", "paper") == "paper"
        and stage2_select.mix_of("counterfactual", "paper") == "even"
    )


def _decision_keys(counts: dict[str, int]) -> list[Key]:
    actions = [a for a, c in counts.items() for _ in range(c)]
    return [_key(f"t{i:02d}", "decision", 0, a) for i, a in enumerate(actions)]


def test_balance_paper_mix_reaches_its_target():
    # 40 frames: MAINTAIN 10, MONITOR 8, BRAKE 7, EB 15: every target of n = 10 and n = 7 is there
    keys = _decision_keys({"MAINTAIN": 10, "MONITOR": 8, "BRAKE": 7, "EMERGENCY_BRAKE": 15})
    for n in (10, 7, 1):
        for seed in (0, 1, 2):
            kept = stage2_select.balance(keys, n, seed, "paper")
            got = Counter(q.truth_action for q in kept)
            assert {a: got[a] for a in spec.ACTIONS} == stage2_select.target_actions("paper", n), (n, seed)
            summary = stage2_select.eval_summary(kept, n, 40, action_mix="paper")
            assert summary.shortfall["decision"] == 0
            assert summary.actions["decision"] == summary.target_actions["decision"]
    # the default is the paper mix
    assert stage2_select.balance(keys, 10, 0) == stage2_select.balance(keys, 10, 0, "paper")
    assert spec.DEFAULT_ACTION_MIX == spec.DEFAULT_ACTION_MIX == "paper"
    with pytest.raises(BadInput, match="--action-mix must be one of paper, even"):
        stage2_select.balance(keys, 10, 0, "PAPER")


def test_balance_paper_mix_shortfall_is_filled_evenly_from_the_others():
    # 16 frames: MAINTAIN 6, MONITOR 4, BRAKE 4, EB 2. Paper n = 10 aims at 2, 1, 1, 6. Picks go to
    # the action furthest below target (picks - target least; ties: fewest open, then more severe):
    # EB twice (then used up), MAINTAIN (-2), BRAKE (-1, 4 open = MONITOR's 4, more severe), MONITOR,
    # MAINTAIN: the targets of 2, 1, 1 met after 6 picks. The 4 EB records the split lacks go evenly
    # over the rest: all at 0 over target, open 4, 3, 3: BRAKE, MONITOR, MAINTAIN, then BRAKE again
    # (all at +1, open 3, 2, 2): MAINTAIN 3, MONITOR 2, BRAKE 3, EB 2; shortfall 4.
    keys = _decision_keys({"MAINTAIN": 6, "MONITOR": 4, "BRAKE": 4, "EMERGENCY_BRAKE": 2})
    for seed in (0, 1, 2):
        kept = stage2_select.balance(keys, 10, seed, "paper")
        assert Counter(q.truth_action for q in kept) == {
            "MAINTAIN": 3,
            "MONITOR": 2,
            "BRAKE": 3,
            "EMERGENCY_BRAKE": 2,
        }
        summary = stage2_select.eval_summary(kept, 10, 16, action_mix="paper")
        assert summary.target_actions["decision"] == {
            "MAINTAIN": 2,
            "MONITOR": 1,
            "BRAKE": 1,
            "EMERGENCY_BRAKE": 6,
        }
        assert summary.shortfall["decision"] == 6 - 2
        # no counterfactual question at all: the whole even target of 10 is short
        assert summary.as_dict()["shortfall"] == {"decision": 4, "counterfactual": 10}
        assert summary.as_dict()["action_mix"] == "paper"
    # the same split, even (v1.1's rule: fewest picks, ties fewest open, then more severe): two
    # rounds of one each (EB used up), then BRAKE and MONITOR (2 open each, fewer than MAINTAIN's 4)
    # take the 2 leftovers; the even target 2 + 2 leftovers is met, no shortfall
    even = stage2_select.balance(keys, 10, 0, "even")
    got = Counter(q.truth_action for q in even)
    assert got == {"MAINTAIN": 2, "MONITOR": 3, "BRAKE": 3, "EMERGENCY_BRAKE": 2}
    assert stage2_select.eval_summary(even, 10, 16, action_mix="even").shortfall["decision"] == 0
    # no EB at all (v1.1's split of 10 frames): paper n = 8 aims at 2, 1, 1, 4; all 4 EB short
    keys = _decision_keys({"MAINTAIN": 6, "MONITOR": 1, "BRAKE": 3})
    kept = stage2_select.balance(keys, 8, 0, "paper")
    assert Counter(q.truth_action for q in kept) == {"MAINTAIN": 4, "MONITOR": 1, "BRAKE": 3}
    assert stage2_select.eval_summary(kept, 8, 10, action_mix="paper").shortfall["decision"] == 4


def _v11_split() -> list[Key]:
    rng = random.Random(23)
    keys = []
    for f in range(40):
        t = f"tok{f:02d}"
        keys.append(_key(t, "decision", 0, rng.choices(spec.ACTIONS, weights=[5, 2, 3, 1])[0]))
        keys += [_key(t, "counterfactual", k, rng.choice(spec.ACTIONS)) for k in range(rng.randint(1, 4))]
        keys += [_key(t, "approach_rate", k) for k in range(rng.randint(0, 2))]
        keys += [_key(t, qt) for qt in ("zone_grounding", "blind_spots", "uncertainty", "safety_ethics")]
        if rng.random() < 0.6:
            keys.append(_key(t, "threat_ranking"))
    return keys


@pytest.mark.parametrize(
    ("n", "seed", "digest"),
    [
        (7, 0, "4ef619ab2fddece40b60e38be8f12753826ce1003c8b5b0d2efec728d60dab4b"),
        (13, 1, "b5f9bc69771bcb65b16ece964cbd050e11315663706b8e80a99424b9f9912816"),
        (55, 0, "0007b22db4eff81cd76940e3ff2ee1dd96f2d0ee5e547d4aebaf2e3e158e01a7"),
    ],
)
def test_even_mix_picks_what_v1_1_picked(n, seed, digest):
    # SHA-256 of the kept ids ("\n"-joined, id order) that the v1.1 balance (one mix, even) chose
    # on this seeded 40-frame split: `--action-mix even` keeps those very records
    import hashlib

    kept = [q.id for q in stage2_select.balance(_v11_split(), n, seed, "even")]
    assert hashlib.sha256("\n".join(kept).encode()).hexdigest() == digest


def test_paper_and_even_differ_only_where_the_mix_does():
    keys = _v11_split()  # decision: MAINTAIN 14, MONITOR 9, BRAKE 10, EB 7 of 40 frames
    paper = Counter(
        q.truth_action for q in stage2_select.balance(keys, 13, 1, "paper") if q.question_type == "decision"
    )
    even = Counter(
        q.truth_action for q in stage2_select.balance(keys, 13, 1, "even") if q.question_type == "decision"
    )
    # paper n = 13: EB floor(13 x 161 / 288 + 0.5) = floor(7.767) = 7 (all 7 there), 6 left = 2 each
    assert paper == {"MAINTAIN": 2, "MONITOR": 2, "BRAKE": 2, "EMERGENCY_BRAKE": 7}
    # even: 3 each and the leftover to the action with the fewest frames (EB, 7)
    assert even == {"MAINTAIN": 3, "MONITOR": 3, "BRAKE": 3, "EMERGENCY_BRAKE": 4}


@pytest.mark.parametrize("value", ["Paper", "", None, "uniform"])
def test_eval_set_config_refuses_unknown_mixes(value):
    with pytest.raises(BadInput, match=r"--action-mix must be one of paper, even, got"):
        stage2_select.EvalSetConfig(None, value)
    assert stage2_select.EvalSetConfig().action_mix == "paper"
    assert stage2_select.EvalSetConfig(None, "even").action_mix == "even"


# --- Q3 eligibility (SPEC section 10, kendall_tau v1.2) -------------------------------------------


def test_threat_ranking_needs_two_truth_zones():
    # two vehicles, both in F: one truth zone, tau over it is undefined: no Q3
    one_zone = hf.frame(
        "q3-one-zone", [hf.obj("a", 14.0, 0.0, ego_speed=8.0), hf.obj("b", 25.0, 0.5, ego_speed=8.0)], 8.0
    )
    assert one_zone.zone_ranking() == ["F"]
    assert "threat_ranking" not in [q.question_type for q in questions_of(one_zone)]
    # F and B, but the one behind has no LiDAR or radar point: not visible, one truth zone: no Q3
    hidden = hf.frame(
        "q3-hidden",
        [hf.obj("a", 14.0, 0.0, ego_speed=8.0), hf.obj("b", -12.0, 0.0, ego_speed=8.0, lidar=0, radar=0)],
        8.0,
    )
    assert hidden.zone_ranking() == ["F"]
    assert "threat_ranking" not in [q.question_type for q in questions_of(hidden)]
    # F (static car 14 m ahead at 8 m/s: TTC (14 - 2.25) / 8) and B (static, not closing: inf): two zones
    two = hf.frame(
        "q3-two-zones", [hf.obj("a", 14.0, 0.0, ego_speed=8.0), hf.obj("b", -12.0, 0.0, ego_speed=8.0)], 8.0
    )
    (q3,) = [q for q in questions_of(two) if q.question_type == "threat_ranking"]
    assert q3.truth_ranking == ("F", "B") and stage2.RANKING_MIN_ZONES == 2
