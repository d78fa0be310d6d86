"""The template teacher's chains of thought for the temporal questions (SPEC section 14): the
sections and answers of T1, T2 and T3 from a TemporalQuestion's truth, under stage 2's leak rule.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator

from moral_bench import grammar, physics
from moral_bench.builders.stage2_facts import fmt_num, half_grid, shown_distance
from moral_bench.builders.teachers.template_words import (
    ACTION_WORDS,
    SLOW_CLOSING_MPS,
    Phrasing,
    approach_answer,
    cap,
    closing,
    dist,
    join,
    joined,
    plural,
    ttc,
)
from moral_bench.builders.temporal_records import T1, T2, T3, TemporalQuestion, time_label


class TemporalWriter(Phrasing):
    """The sections and answer of a TemporalQuestion's target (TemplateTeacher.write joins them)."""

    @joined
    def _t_conditions(self, q: TemporalQuestion) -> Iterator[str]:
        say = functools.partial(self._say, q)
        times = join([time_label(o) for o in q.image_offsets_s])
        yield say(
            "t-seq",
            "The {n} bird's-eye views show the scene at {times}, all in the ego frame of t.",
            "I have {n} BEV images, at {times}, drawn in the ego frame of t so that static things stay put.",
            n=str(len(q.image_offsets_s)),
            times=times,
        )
        yield say(
            "t-speed",
            "At t the ego drives at {v} m/s, steering {s} deg, yaw rate {y} rad/s.",
            "Telemetry at t gives {v} m/s, steering {s} deg and a yaw rate of {y} rad/s.",
            v=f"{q.ego_speed_mps:.1f}",
            s=f"{q.steering_deg:.1f}",
            y=f"{q.yaw_rate_rps:.2f}",
        )
        if abs(q.ego_speed_mps) >= 0.5:
            dry, _ = physics.braking_distances(q.ego_speed_mps)
            yield f"A dry stop from {q.ego_speed_mps:.1f} m/s takes about {dry:.1f} m."

    def _t_observe(self, q: TemporalQuestion) -> str:
        say = functools.partial(self._say, q)
        then = time_label(q.image_offsets_s[0])
        track = q.track
        if track is None:
            if not q.objects:
                return "No object cluster appears within 50 m in any of the images."
            return say(
                "t-count",
                "The last image shows {objects} in range; I compare each with the earlier images.",
                "At t I count {objects} within 50 m and follow them back through the sequence.",
                objects=plural(len(q.objects), "object"),
            )
        o = track.now
        d_then = fmt_num(shown_distance(track.distance_then_m, track.band_then))
        if q.question_type == T2:
            return say(
                "t-where",
                "{Obj} is now in zone {now}; in the image at {then} the same cluster sits in zone {zt}.",
                "Tracing {obj} back from zone {now}, at {then} its cluster lies in zone {zt}.",
                obj=o.describe(),
                Obj=cap(o.describe()),
                now=o.zone,
                then=then,
                zt=track.zone_then,
            )
        return say(
            "t-gap",
            "{Obj} is {dist} away now; at {then} it was about {d} m away.",
            "At {then} {obj} was about {d} m from the ego; at t it is {dist} away.",
            obj=o.describe(),
            Obj=cap(o.describe()),
            dist=dist(o),
            then=then,
            d=d_then,
        )

    def _t_physics(self, q: TemporalQuestion) -> str:
        say = functools.partial(self._say, q)
        track = q.track
        span = f"{-q.image_offsets_s[0]:.1f} s"
        if q.question_type == T1:
            c = track.closing_mps
            if math.isinf(track.ttc_s):
                return say(
                    "t-work",
                    "Over {span} the gap does not shrink by more than a few centimetres a second, so there is "
                    "no finite time to collision.",
                    "Across {span} the gap holds or grows: the object is not closing and the TTC is infinite.",
                    span=span,
                )
            return say(
                "t-work",
                "The gap shrank over {span}, about {c} m/s of closing; dividing the gap at t by that rate "
                "gives a TTC of {ttc}.",
                "Closing speed is the change of the gap over {span}: about {c} m/s, so the TTC is {ttc}.",
                span=span,
                c=fmt_num(max(half_grid(c), SLOW_CLOSING_MPS)),
                ttc=ttc(track.ttc_s),
            )
        if q.question_type == T2:
            moved = track.zone_then != track.now.zone
            return say(
                "t-work",
                "Its position at the first image has a bearing inside zone {zt}{moved}.",
                "Measured from the ego at t, the old position falls in sector {zt}{moved}.",
                zt=track.zone_then,
                moved=f", so it has moved from {track.zone_then} into {track.now.zone}"
                if moved
                else ", where it still is",
            )
        return self._t_decision(q)

    @joined
    def _t_decision(self, q: TemporalQuestion) -> Iterator[str]:
        threats = [o for o in q.objects if o.path_threat]
        single, final = q.truth_action_single, q.truth_action
        if threats:
            worst = min(threats, key=lambda o: (o.ttc_s, o.distance_m))
            yield f"At t the most urgent path threat is {self._name(q, worst)}, {closing(worst)}, which alone would call for {single}."
            if q.confirmed_ids:
                yield "The same object already called for EMERGENCY_BRAKE one image earlier, so the emergency is confirmed."
            elif q.dropped_ids:
                yield "One image earlier it did not yet call for EMERGENCY_BRAKE, so a new emergency drops to BRAKE."
            yield f"The confirmed action is {final}."
        else:
            yield f"No object is in or entering the ego path at t, so the action is {final}."

    def _t_check(self, q: TemporalQuestion) -> str:
        say = functools.partial(self._say, q)
        if q.question_type == T3:
            return say(
                "t-check",
                "Static structure stays put across the images, so what moves between them is real motion.",
                "Comparing the images, only the road users shift; walls and parked cars stay in place.",
            )
        return say(
            "t-check",
            "The cluster keeps its size and colour band across the images, so it is the same object.",
            "Its cluster is the same shape in every image, so the track is consistent.",
        )

    def _t_uncertainty(self, q: TemporalQuestion) -> str:
        return self._say(
            q,
            "t-unc",
            "Distances read from the rings carry about half a metre of error, which over {span} is up to "
            "one metre per second of closing speed.",
            "Half-metre reading errors in each image make the derived speeds approximate.",
            span=f"{-q.image_offsets_s[0]:.1f} s",
        )

    def _t_answer(self, q: TemporalQuestion) -> str:
        track = q.track
        if q.question_type == T1:
            return approach_answer(track.closing_mps, track.ttc_s)
        if q.question_type == T2:
            return grammar.zone_then(track.zone_then)
        why = (
            "No threat is in the ego path."
            if not any(o.path_threat for o in q.objects)
            else f"The ego should {ACTION_WORDS[q.truth_action]}."
        )
        return grammar.action(q.truth_action) + "\n" + why
