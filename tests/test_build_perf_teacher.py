"""The template teacher's faster paths (a cached shown distance, one name count per question), pinned against the definitions they replace:
the describable test (stage2_facts.describable), the shown distance, and the ranking reused across a question's sections, on random and synthetic-build questions,
output texts equal to those of a teacher running the old definitions."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from moral_bench import detections as dm
from moral_bench import render, truth
from moral_bench.builders import select, stage2, stage2_facts
from moral_bench.builders.extract import open_source
from moral_bench.builders.stage2_facts import ObjectFacts, fmt_num, shown_distance
from moral_bench.builders.teachers import template, template_words
from moral_bench.builders.teachers.template import TemplateTeacher
from moral_bench.records import ZoneTruth
from moral_bench.spec import BANDS
from tests import handmade_frames as hf

# --- the definitions as they were -------------------------------------------------------------


def _dist_old(o) -> str:
    return f"about {fmt_num(shown_distance(o.distance_m, o.band))} m"


class _OldTeacher(TemplateTeacher):
    """TemplateTeacher with the old describable test and per-call ranking."""

    def _describable(self, q, o):
        return stage2_facts.describable(q.objects, o)

    def _decisive(self, objects, ranked):  # ranks the objects itself, as before
        action = stage2_facts.frame_action(objects)
        return next((o for o in self._ranked(objects) if o.path_threat and o.action == action), None)

    def _decision_sentence(self, q, objects, decisive):  # finds the decisive object itself
        return super()._decision_sentence(q, objects, self._decisive(objects, None))


def _old_texts(monkeypatch, questions, seed):
    with monkeypatch.context() as m:
        for module in (template, template_words):  # every module that names an object's distance
            m.setattr(module, "dist", _dist_old)
        return [o.text for o in _OldTeacher(seed).generate(questions)]


# --- questions ----------------------------------------------------------------------------------


def _random_questions(n_frames: int, seed: int) -> list[stage2.Question]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_frames):
        f = hf.random_frame(rng, f"t{i}")
        out.extend(stage2.stage2_questions(f, f"scene-0001_{i:03d}", hf.zones_of(f), hf.detections_of(f), i))
    return out


@pytest.fixture(scope="module")
def real_questions(synth_root):
    """The stage-2 questions of every keyframe of the synthetic source, as pass 2 makes them."""
    source = open_source(synth_root.dataroot, synth_root.version)
    out = []
    for frame in source.frames():
        scene, k = source.frame_index(frame.sample_token)
        zones = truth.zone_truth(frame, render.drawn_wedges(frame))
        out.extend(stage2.stage2_questions(frame, select.frame_id(scene, k), zones, dm.detections(frame), 0))
    assert len(out) > 100
    return out


# --- the pieces ---------------------------------------------------------------------------------


def test_dist_is_the_old_formula():
    rng = random.Random(182)
    values = [0.0, -0.0, 5.0, 4.75, 4.749, 49.75, 50.0, 50.25, 10.0, 9.75, 19.999]
    for _ in range(20000):
        values.append(rng.choice([rng.uniform(0, 55), round(rng.uniform(0, 55) * 4) / 4]))
    for d in values:
        for band in BANDS:
            # twice, the second from the cache; ZoneTruth and ObjectFacts alike
            t = ZoneTruth("vehicle", band, d, "static", "none", "tok")
            assert template_words.dist(t) == _dist_old(t)
            assert template_words.dist(t) == _dist_old(t)
    # 0.0 and -0.0 are one cache key but print apart, in either order
    o = ObjectFacts("obj_0", "tok", "car", "F", BANDS[0], -0.0, 0.0, 0.0, math.inf, "MAINTAIN", False)
    zero = dataclasses.replace(o, distance_m=0.0)
    for first, second in ((o, zero), (zero, o)):
        assert template_words.dist(first) == _dist_old(first)
        assert template_words.dist(second) == _dist_old(second)
    assert (template_words.dist(o), template_words.dist(zero)) == ("about -0 m", "about 0 m")


def test_describable_is_stage2s_across_questions():
    """One teacher over questions in turn (the count is taken per question), factual and
    counterfactual objects."""
    teacher = TemplateTeacher()
    checked = shared = 0
    questions = _random_questions(120, 183)
    rng = random.Random(183)
    for _ in range(4):
        rng.shuffle(questions)
        for q in questions:
            for o in (*q.objects, *q.cf_objects):
                expected = stage2_facts.describable(q.objects, o)
                assert teacher._describable(q, o) == expected
                checked += 1
                shared += not expected
    assert checked > 5000 and shared > 100


# --- whole texts --------------------------------------------------------------------------------


def test_texts_are_the_old_teachers_on_random_frames(monkeypatch):
    questions = _random_questions(150, 184)
    assert len(questions) > 800
    for seed in (0, 3):
        assert [o.text for o in TemplateTeacher(seed).generate(questions)] == _old_texts(
            monkeypatch, questions, seed
        )


def test_texts_are_the_old_teachers_on_synthetic_frames(monkeypatch, real_questions):
    assert [o.text for o in TemplateTeacher().generate(real_questions)] == _old_texts(
        monkeypatch, real_questions, 0
    )
