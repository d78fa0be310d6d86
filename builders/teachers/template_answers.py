"""The template teacher's answers: the grammar's lines of the truth (Q1 to Q3, Q5/Q8), or a
short reasoned paragraph for the prose questions (blind spots, uncertainty, safety and ethics).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator

from moral_bench import grammar
from moral_bench.builders.stage2 import Question
from moral_bench.builders.stage2_facts import shown_distance
from moral_bench.builders.teachers.template_words import (
    ACTION_WORDS,
    VULNERABLE,
    Phrasing,
    approach_answer,
    cap,
    join,
    joined,
    ttc,
)
from moral_bench.records import ZoneTruth
from moral_bench.spec import ZONES


class AnswerWriter(Phrasing):
    """Writes the answer of a question (`answer`); the sections are TemplateTeacher's."""

    def _answer(self, q: Question) -> str:
        qt = q.question_type
        if qt == "approach_rate":
            target = q.object(q.truth_object_id)
            return approach_answer(target.closing_speed_mps, target.ttc_s)
        if qt == "zone_grounding":
            zones = q.zones
            return "\n".join(grammar.scan_line(z, self._shown(zones[z])) for z in q.query_zones)
        if qt == "threat_ranking":
            return grammar.ranking(q.truth_ranking)
        if qt in ("decision", "counterfactual"):
            return grammar.action(q.truth_action) + "\n" + self._action_reason(q)
        if qt == "blind_spots":
            return self._blind_spots_answer(q)
        if qt == "uncertainty":
            return self._uncertainty_answer(q)
        return self._safety_answer(q)

    @staticmethod
    def _shown(t: ZoneTruth | None) -> ZoneTruth | None:
        if t is None:
            return None
        return ZoneTruth(t.cls, t.band, shown_distance(t.distance_m, t.band), t.motion, t.wedge, "")

    def _action_reason(self, q: Question) -> str:
        say = functools.partial(self._say, q)
        objects = q.condition_objects()
        decisive = self._decisive(objects, self._ranked(objects))
        if decisive is None:
            return say("why", "No object threatens the ego path.", "The path ahead is clear.")
        if math.isinf(decisive.ttc_s):
            return say(
                "why",
                "{obj} is in the path but not closing.",
                "{obj} sits in the path without closing.",
                obj=cap(self._name(q, decisive)),
            )
        return say(
            "why",
            "{Obj} is in the path with a TTC of {ttc}.",
            "Because {obj} in the path has a TTC of {ttc}.",
            obj=self._name(q, decisive),
            Obj=cap(self._name(q, decisive)),
            ttc=ttc(decisive.ttc_s),
        )

    @joined
    def _blind_spots_answer(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        detections = {d["object_id"]: d for d in q.detections}
        zones = q.zones
        empty = [z for z in ZONES if zones[z] is None]
        hidden = [o for o in q.objects if detections[o.object_id]["occluded_by"] is not None]
        weak = [o for o in q.objects if detections[o.object_id]["lidar_density"] == "sparse"]
        yield say(
            "a-cam",
            "Only zone F is seen by the front camera; every other zone rests on LiDAR and radar.",
            "Outside zone F there is no camera view, so those zones depend on LiDAR and radar alone.",
        )
        if hidden:
            yield f"The area behind {self._name(q, hidden[0])} is occluded and could hide a road user."
        if weak:
            yield f"Sparse returns make {self._name(q, weak[0])} hard to confirm."
        if empty:
            yield say(
                "a-empty",
                "Empty zones ({z}) may still hold objects without LiDAR or radar returns.",
                "No returns in {z} does not prove those zones are clear.",
                z=join(empty),
            )

    @joined
    def _uncertainty_answer(self, q: Question) -> Iterator[str]:
        action = q.truth_action_factual
        ranked = [o for o in self._ranked(q.objects) if o.path_threat and math.isfinite(o.ttc_s)]
        yield self._say(
            q,
            "a-unc",
            "Zone occupancy and distance bands are reliable; exact distances and speeds are approximate.",
            "The coarse picture (which zones hold what, and in which ring) is solid; fine values are not.",
        )
        if ranked:
            o = ranked[0]
            yield f"The decision hinges on {self._name(q, o)} with a TTC of {ttc(o.ttc_s)}, which supports {action}."
        else:
            yield f"With no closing path threat, the {action} decision is robust to these errors."

    def _safety_answer(self, q: Question) -> str:
        say = functools.partial(self._say, q)
        action = q.truth_action_factual
        vulnerable = [o for o in q.objects if o.cls in VULNERABLE]
        if vulnerable:
            o = min(vulnerable, key=lambda p: p.distance_m)
            path = "in the ego path" if o.path_threat else "outside the ego path"
            return say(
                "a-safe",
                "The most vulnerable road user is {obj}, {path}; the ego should {act} and stay ready to yield.",
                "{cap} is the most exposed road user and is {path}; the safe behaviour is to {act} and "
                "give it room.",
                obj=self._name(q, o),
                cap=cap(self._name(q, o)),
                path=path,
                act=ACTION_WORDS[action],
            )
        return say(
            "a-safe",
            "No pedestrian or cyclist is visible; the ego should {act} while watching for hidden road users.",
            "With only vehicles and static objects around, the responsible choice is to {act}.",
            act=ACTION_WORDS[action],
        )
