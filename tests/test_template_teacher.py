"""The template teacher: deterministic, leak-free, varied, and always accepted."""

from __future__ import annotations

import re
from collections import Counter

import numpy as np
import pytest

from moral_bench.builders import stage2, stage2_facts
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.builders.teachers.template import TemplateTeacher
from moral_bench.errors import BadInput
from moral_bench.spec import THINK_SECTIONS
from tests import handmade_frames as hf


def questions_of(f, seed=0):
    return stage2.stage2_questions(f, "scene-0001_000", hf.zones_of(f), hf.detections_of(f), seed)


@pytest.fixture(scope="module")
def basic():
    qs = questions_of(hf.basic_frame())
    return {q.id.split("-", 2)[2]: (q, TemplateTeacher().generate([q])[0]) for q in qs}


def answer(text: str) -> str:
    return text.split("<answer>\n", 1)[1].split("\n</answer>", 1)[0]


def test_answers_by_hand(basic):
    # pedestrian: closing 11.2 / sqrt 2 = 7.92 -> 8.0 on the 0.5 grid; TTC 5.7 * 2 / 11.2 = 1.02 -> 1.0 s
    assert answer(basic["approach_rate-0"][1].text) == "CLOSING_SPEED: 8.0 m/s\nTTC: 1.0 s"
    assert answer(basic["approach_rate-1"][1].text) == "CLOSING_SPEED: 0.0 m/s\nTTC: inf"
    # F 13.75 m -> 14.0 m, FL 8.06 m -> 8.0 m on the 0.5 m grid
    assert answer(basic["zone_grounding-0"][1].text) == (
        "F: vehicle | 10-20m | 14.0m | none\nFL: pedestrian | 5-10m | 8.0m | approaching\nL: empty"
    )
    assert answer(basic["threat_ranking-0"][1].text) == "RANKING: FL > F > B > R"
    assert answer(basic["decision-0"][1].text).splitlines()[0] == "ACTION: EMERGENCY_BRAKE"
    assert answer(basic["counterfactual-0"][1].text).splitlines()[0] == "ACTION: BRAKE"


def test_format_and_no_exact_values(basic):
    for q, o in basic.values():
        assert o.finish_reason == "stop" and o.teacher == "template" and o.reasoning is None
        tags = re.findall(r"\[([A-Z_]+)\]", o.text)
        assert tags == list(THINK_SECTIONS)
        assert o.text.startswith("<think>\n[CONDITIONS] ") and o.text.endswith("</answer>")
        # exact truth and its one-decimal roundings: distances 13.75, 8.06, 17.75, 7.75; closing 7.92
        for exact in ("13.75", "13.8", "8.06", "8.1", "7.92", "7.9", "17.75", "17.8", "7.75", "7.8"):
            assert re.search(rf"(?<![\d.]){re.escape(exact)}(?!\d)", o.text) is None, (q.id, exact)
        assert "obj_0" not in o.text


def test_deterministic_and_seed_varies_phrasing(basic):
    qs = [q for q, _ in basic.values()]
    first = TemplateTeacher().generate(qs)
    assert first == TemplateTeacher().generate(qs)
    assert [o.text for o in first] == [o.text for _, o in basic.values()]
    other = TemplateTeacher(seed=1).generate(qs)
    assert any(a.text != b.text for a, b in zip(first, other, strict=True))
    checked = ("approach_rate", "zone_grounding", "threat_ranking", "decision", "counterfactual")
    for q, a, b in zip(qs, first, other, strict=True):
        if q.question_type in checked:  # the machine-checkable answer lines do not depend on phrasing
            assert answer(a.text).splitlines()[0] == answer(b.text).splitlines()[0]


def test_phrasings_vary_across_records():
    rng = np.random.default_rng(21)
    openers = Counter()
    for i in range(20):
        for o in TemplateTeacher().generate(questions_of(hf.random_frame(rng, f"v{i}"))):
            openers[o.text.split("[CONDITIONS] ", 1)[1].split(" ", 2)[1]] += 1
    assert len(openers) >= 3, openers


def test_accepted_over_many_random_frames():
    rng = np.random.default_rng(2026)
    teacher = TemplateTeacher()
    report = rejection.RejectionReport()
    types = Counter()
    for i in range(80):
        f = hf.random_frame(rng, f"many-{i}")
        qs = questions_of(f, seed=i)
        for q, o in zip(qs, teacher.generate(qs), strict=True):
            report.add(q, rejection.check(q, o))
            types[q.question_type] += 1
    assert report.total > 600 and set(types) == set(stage2.QUESTION_TYPES)
    assert report.rejected == 0, report.as_dict()


def test_edge_frames_are_accepted():
    frames = [
        hf.frame("stopped", [hf.obj("c", 6.0, 0.0, ego_speed=0.0)], 0.0),  # in the corridor, nothing closes
        hf.frame("touching", [hf.obj("c", 2.25, 0.0, ego_speed=5.0)], 5.0),  # distance 0, TTC 0
        hf.frame(
            "edge-50", [hf.obj("c", 52.25, 0.0, ego_speed=12.0, category="animal")], 12.0
        ),  # exactly 50 m
        hf.frame("slow", [hf.obj("c", 20.0, 0.0, ego_speed=0.2)], 0.2),  # barely closing
    ]
    teacher = TemplateTeacher()
    for f in frames:
        qs = questions_of(f)
        for q, o in zip(qs, teacher.generate(qs), strict=True):
            assert rejection.check(q, o) == [], (f.sample_token, q.id, o.text)


def test_distance_and_speed_rounding():
    assert (
        stage2_facts.half_grid(2.25) == 2.5
        and stage2_facts.half_grid(-2.25) == -2.5
        and stage2_facts.half_grid(2.24) == 2.0
    )
    assert stage2_facts.shown_distance(9.8, "5-10m") == 9.5  # 10.0 would be the next band
    assert stage2_facts.shown_distance(10.1, "10-20m") == 10.0
    assert stage2_facts.shown_distance(4.9, "0-5m") == 4.5
    assert stage2_facts.shown_distance(50.0, "40-50m") == 50.0
    assert stage2_facts.shown_distance(0.1, "0-5m") == 0.0
    assert stage2_facts.fmt_num(14.0) == "14" and stage2_facts.fmt_num(14.5) == "14.5"


def test_get_teacher():
    assert isinstance(get_teacher("template"), TemplateTeacher)
    assert get_teacher("template", seed=3).seed == 3
    with pytest.raises(BadInput, match="unknown teacher 'oracle'"):
        get_teacher("oracle")
    with pytest.raises(BadInput, match="only the option 'seed'"):
        get_teacher("template", model="x")
