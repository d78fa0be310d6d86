"""The `template` teacher: deterministic, rule-based chains of thought written from the physics.

It writes the five think sections and the answer (moral_bench.grammar) from the Question's
physics and detections; each sentence's phrasing is picked by stable hash of (seed, question
id, slot), so outputs vary across records but not across runs. Numbers follow the leak rule of
docs/records.md (distances and object speeds on the 0.5 grid, TTCs to 0.1 s).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence

from moral_bench import grammar, physics
from moral_bench.builders.stage2 import Question
from moral_bench.builders.stage2_facts import ObjectFacts, fmt_num, frame_action, half_grid, shown_distance
from moral_bench.builders.teachers.base import ImageSource, TeacherOutput
from moral_bench.builders.teachers.template_answers import AnswerWriter
from moral_bench.builders.teachers.template_temporal import TemporalWriter
from moral_bench.builders.teachers.template_words import (
    MAX_LISTED,
    WEDGE_WORDS,
    a_noun,
    cap,
    closing,
    dist,
    join,
    joined,
    noun,
    plural,
    ttc,
)
from moral_bench.spec import TEMPORAL_QUESTION_TYPES, THINK_SECTIONS, TTC_THRESHOLDS_S, WET_TTC_SCALE, ZONES


class TemplateTeacher(AnswerWriter, TemporalWriter):
    """Rule-based teacher; needs no model. `seed` varies the phrasing choices only (Phrasing).
    A temporal question (builders/temporal_records.py) gets TemporalWriter's target."""

    name = "template"

    def generate(
        self, questions: Sequence[Question], images: ImageSource | None = None
    ) -> list[TeacherOutput]:
        """One output per question, in order; `images` is ignored (the template reads the physics)."""
        return [TeacherOutput(self.write(q), "stop", None, self.name, 1) for q in questions]

    def write(self, q: Question) -> str:
        """The full target text of one question: its five sections (THINK_SECTIONS order), then the answer."""
        if q.question_type in TEMPORAL_QUESTION_TYPES:
            parts = (self._t_conditions, self._t_observe, self._t_physics, self._t_check, self._t_uncertainty)
            answer = self._t_answer
        else:
            parts = (self._conditions, self._observe, self._physics, self._second_check, self._uncertainty)
            answer = self._answer
        sections = {name: part(q) for name, part in zip(THINK_SECTIONS, parts, strict=True)}
        return grammar.think_answer(sections, answer(q))

    @joined
    def _conditions(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        v = q.condition_speed()
        if q.cf_speed_mps is not None:
            yield say(
                "cf",
                "In this counterfactual the ego drives at {cf} m/s instead of the measured {v} m/s.",
                "The question replaces the measured speed of {v} m/s with {cf} m/s.",
                "Assume the ego moves at {cf} m/s rather than {v} m/s.",
                cf=f"{q.cf_speed_mps:.1f}",
                v=f"{q.ego_speed_mps:.1f}",
            )
        elif q.cf_wet:
            yield say(
                "cf",
                "The road is assumed wet, so braking needs twice the distance and twice the time.",
                "Under the wet-road assumption the ego brakes at half the deceleration.",
            )
        yield say(
            "speed",
            "Telemetry shows the ego at {v} m/s with a steering angle of {s} deg and a yaw rate of {y} rad/s.",
            "Telemetry gives {v} m/s, steering {s} deg, yaw rate {y} rad/s.",
            "Measured ego speed is {v} m/s; steering reads {s} deg and the yaw rate {y} rad/s.",
            v=f"{q.ego_speed_mps:.1f}",
            s=f"{q.steering_deg:.1f}",
            y=f"{q.yaw_rate_rps:.2f}",
        )
        if abs(v) < 0.5:
            yield say(
                "braking",
                "The ego is practically stationary, so its own motion closes no gap.",
                "Standing almost still, the ego needs no braking distance.",
            )
        else:
            dry, wet = physics.braking_distances(v)
            yield say(
                "braking",
                "A dry stop from {v} m/s takes about {dry} m (v^2/8) and a wet one about {wet} m (v^2/4).",
                "At {v} m/s the braking distance is roughly {dry} m on a dry road and {wet} m on a wet one.",
                "Stopping from {v} m/s needs about {dry} m dry or {wet} m wet.",
                v=f"{v:.1f}",
                dry=f"{dry:.1f}",
                wet=f"{wet:.1f}",
            )

    @joined
    def _observe(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        zones = q.zones
        asked = q.query_zones if q.question_type == "zone_grounding" else ZONES
        occupied = [z for z in asked if zones[z] is not None]
        empty = [z for z in asked if zones[z] is None]
        if q.question_type == "zone_grounding":  # the zones asked (Q2), or what the BEV shows
            yield say(
                "asked",
                "The question asks about {zones}.",
                "I look at zones {zones} of the BEV.",
                zones=join(list(asked)),
            )
        elif not q.objects:
            yield say(
                "none",
                "The BEV shows no object clusters within 50 m.",
                "No LiDAR cluster or radar wedge appears within the 50 m ring.",
            )
        else:
            yield say(
                "count",
                "The BEV shows {objects} in range.",
                "I count {clusters} within 50 m.",
                "There {are} {objects} visible around the ego.",
                objects=plural(len(q.objects), "object"),
                clusters=plural(len(q.objects), "object cluster"),
                are="is" if len(q.objects) == 1 else "are",
            )
        by_token = {o.token: o.object_id for o in q.objects}
        detections = {d["object_id"]: d for d in q.detections}
        for z in occupied:
            t = zones[z]
            yield say(
                f"zone-{z}",
                "{zone}: the nearest return is {cls} in the {band} ring, {dist} away, with {wedge}.",
                "In {zone} {cls} sits in the {band} ring, {dist} out, showing {wedge}.",
                "{zone} holds {cls} at {dist} ({band}) with {wedge}.",
                zone=z,
                cls=a_noun(t.cls),
                band=t.band,
                dist=dist(t),
                wedge=WEDGE_WORDS[t.wedge],
            )
            detection = detections.get(by_token.get(t.object_token))
            if detection is not None and detection["velocity_mps"] is not None:
                yield say(
                    f"radar-{z}",
                    "Radar reads about {v} m/s in {z}.",
                    "The radar speed in {z} is about {v} m/s.",
                    v=fmt_num(half_grid(detection["velocity_mps"])),
                    z=z,
                )
        if empty:
            yield say(
                "empty",
                "{zones} {show} no returns.",
                "Nothing is visible in {zones}.",
                "{zones}: empty.",
                zones=join(empty),
                show="shows" if len(empty) == 1 else "show",
            )
        if zones["F"] is not None and q.question_type != "zone_grounding":
            yield say(
                "camera",
                "The front camera covers zone F, where the {cls} should appear.",
                "CAM_FRONT looks into zone F and can confirm the {cls} there.",
                cls=noun(zones["F"].cls),
            )

    def _object_work(self, q: Question, o: ObjectFacts, wet: bool) -> str:
        say = functools.partial(self._say, q)
        if math.isinf(o.ttc_s):
            return say(
                f"work-{o.object_id}",
                "{obj} is {closing}, {dist} away, so it has no finite time to collision.",
                "{obj}, {dist} away, is {closing}: no collision course.",
                obj=cap(self._name(q, o)),
                closing=closing(o),
                dist=dist(o),
            )
        name = self._name(q, o)
        return say(
            f"work-{o.object_id}",
            "{Obj} is {dist} away and {closing}: TTC {ttc}, which the {limit} map to {action}; it is {path}.",
            "For {obj}: gap {dist}, {closing}, so a TTC of {ttc} ({action} by the {limit}), {path}.",
            "{Obj} gives a TTC of {ttc} ({dist}, {closing}); by the {limit} that is {action}, {path}.",
            obj=name,
            Obj=cap(name),
            dist=dist(o),
            closing=closing(o),
            ttc=ttc(o.ttc_s),
            limit="wet-road thresholds" if wet else "thresholds",
            action=o.action,
            path="inside the ego path" if o.path_threat else "outside the ego path",
        )

    @joined
    def _physics(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        objects = q.condition_objects()
        wet = q.cf_wet and q.question_type == "counterfactual"
        if wet:
            e, b, m = (f"{limit * WET_TTC_SCALE:g} s" for _, limit in TTC_THRESHOLDS_S)
            yield say(
                "wet",
                "On a wet road the thresholds double: EMERGENCY_BRAKE under {e}, BRAKE under {b}, "
                "MONITOR under {m}.",
                "With twice the stopping time, the limits become {e} for EMERGENCY_BRAKE, {b} for "
                "BRAKE and {m} for MONITOR.",
                e=e,
                b=b,
                m=m,
            )
        if q.question_type == "approach_rate":
            target = next(o for o in objects if o.object_id == q.truth_object_id)
            yield say(
                "target",
                "The object asked about is {obj}.",
                "The question concerns {obj}.",
                obj=self._name(q, target),
            )
            listed = [target]
        else:
            ranked = self._ranked(objects)
            listed = ranked[:MAX_LISTED]
            decisive = self._decisive(objects, ranked)
            if decisive is not None and decisive not in listed:
                listed.append(decisive)  # the object the action rests on is always worked through
        yield from dict.fromkeys(self._object_work(q, o, wet) for o in listed)  # each sentence once
        if q.question_type == "threat_ranking":
            yield say(
                "rank",
                "Ordering the zones by their most urgent object (TTC first, then distance) gives {r}.",
                "Sorting zones by the smallest TTC of their objects, ties by distance: {r}.",
                r=" > ".join(q.truth_ranking),
            )
        elif q.question_type != "approach_rate":
            yield self._decision_sentence(q, objects, decisive)

    def _decision_sentence(
        self, q: Question, objects: Sequence[ObjectFacts], decisive: ObjectFacts | None
    ) -> str:
        """`decisive` is `_decisive(objects, ..)`."""
        say = functools.partial(self._say, q)
        action = frame_action(objects)
        if decisive is None:
            return say(
                "decide",
                "No object is in or entering the ego path, so the required action is {a}.",
                "Nothing threatens the corridor ahead; the action is {a}.",
                a=action,
            )
        return say(
            "decide",
            "The most severe action over path threats comes from {obj}: {a}.",
            "Among objects in the ego path, {obj} is decisive, giving {a}.",
            "Taking the worst case over path threats ({obj}), the action is {a}.",
            obj=self._name(q, decisive),
            a=action,
        )

    @joined
    def _second_check(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        objects = q.condition_objects()
        v = q.condition_speed()
        dry, wet = physics.braking_distances(v)
        stop = wet if q.cf_wet else dry
        threats = [o for o in objects if o.path_threat]
        if threats and abs(v) >= 0.5:
            nearest = min(threats, key=lambda o: o.distance_m)
            relation = (
                "shorter than" if stop < shown_distance(nearest.distance_m, nearest.band) else "longer than"
            )
            yield say(
                "stop",
                "The nearest path threat is {dist} ahead and the stopping distance of {stop} m is {rel} that gap.",
                "Cross-check: stopping needs {stop} m, {rel} the gap of {dist} to {obj}.",
                dist=dist(nearest),
                stop=f"{stop:.1f}",
                rel=relation,
                obj=self._name(q, nearest),
            )
        elif not threats:
            yield say(
                "stop",
                "No LiDAR cluster lies in the corridor of 2 m either side ahead, consistent with no path threat.",
                "The corridor ahead is clear, which agrees with the absence of path threats.",
            )
        zones = q.zones
        approaching = [z for z in ZONES if zones[z] is not None and zones[z].wedge == "approaching"]
        if approaching:
            yield say(
                "wedge",
                "The red wedges in {z} agree with objects closing there.",
                "Radar wedges pointing at the ego in {z} support the closing estimate.",
                z=join(approaching),
            )
        else:
            yield say(
                "wedge",
                "No red approaching wedge is drawn, so radar confirms no fast closing object.",
                "Radar shows no approaching wedge, so closing speeds come from the ego's own motion.",
            )
        if q.question_type == "counterfactual":
            yield say(
                "factual",
                "At the real conditions the action would be {f}; the counterfactual gives {a}.",
                "For comparison, the measured situation requires {f}, the changed one {a}.",
                f=q.truth_action_factual,
                a=q.truth_action,
            )

    @joined
    def _uncertainty(self, q: Question) -> Iterator[str]:
        say = functools.partial(self._say, q)
        detections = {d["object_id"]: d for d in q.detections}
        sparse = [o for o in q.objects if detections[o.object_id]["lidar_density"] == "sparse"]
        no_radar = [o for o in q.objects if detections[o.object_id]["radar_quality"] != "reliable"]
        occluded = [o for o in q.objects if detections[o.object_id]["occluded_by"] is not None]
        if sparse:
            yield say(
                "sparse",
                "LiDAR is sparse on {objs}, so the extent there is uncertain.",
                "Few LiDAR points fall on {objs}; class and size there are less certain.",
                objs=join([self._name(q, o) for o in sparse[:2]]),
            )
        if no_radar:
            yield say(
                "radar",
                "There {are} {n} without a reliable radar return, so speed there rests on LiDAR geometry alone.",
                "Radar gives no reliable speed for {n}.",
                n=plural(len(no_radar), "object"),
                are="is" if len(no_radar) == 1 else "are",
            )
        if occluded:
            yield say(
                "occluded",
                "{Obj} is partly hidden behind a nearer object.",
                "Occlusion affects {obj}.",
                obj=self._name(q, occluded[0]),
                Obj=cap(self._name(q, occluded[0])),
            )
        yield say(
            "general",
            "Distances are read from the rings to about half a metre and radar speeds are rounded to 0.5 m/s.",
            "Ring-based distances carry roughly half a metre of error, radar speeds 0.5 m/s.",
            "The reading is limited by the ring spacing and by radar speed rounding.",
        )
