"""Stage-2 physics QA (SPEC section 7): questions per frame and rows.

`stage2_questions` turns one frame into every `Question` it supports (which a split keeps:
builders/stage2_select.py); `to_row` turns a question and an accepted answer into a stage2 row
without its images (schemas/stage2_record.schema.json; docs/records.md describes every type).
"""

from __future__ import annotations

import functools
import math
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from moral_bench import physics
from moral_bench.builders import prompts
from moral_bench.builders.stage1 import check_zones, truth_zone_structs, verify_zones
from moral_bench.builders.stage2_facts import (
    _WET_THRESHOLDS_TEXT,
    ObjectFacts,
    _ttc_text,
    counterfactual_speeds,
    describable,
    detections_text,
    factual_facts,
    frame_action,
    name_key,
    physics_text,
    speed_facts,
    threat_and_nearest,
    wet_facts,
    zones_text,
)
from moral_bench.builders.teachers.base import TeacherOutput
from moral_bench.records import Frame, ZoneTruth
from moral_bench.spec import QUESTION_TYPES, ZONES

_Q2_ZONES = 3
RANKING_MIN_ZONES = 2
"""Q3 (threat_ranking) is asked only of frames whose truth ranking holds at least this many zones:
Kendall's tau over the truth's zones is undefined on one zone (SPEC section 10, kendall_tau)."""


@dataclass(frozen=True)
class Question:
    """One Stage-2 question with everything a teacher, the rejection checks and `to_row` need:
    the student's `prompt`, the `teacher_prompt` (plus detections and physics), the truth columns
    (truth_action: Q5's required or Q8's counterfactual action; Q1's truth_ttc_s None when
    infinite; counterfactual: `speed 15.0 m/s` or `wet road`) and the frame's objects, factual
    and under Q8's conditions (`cf_objects`), and detections."""

    id: str
    frame_id: str
    sample_token: str
    scene: str
    question_type: str
    k: int
    telemetry: str
    ego_speed_mps: float
    steering_deg: float
    yaw_rate_rps: float
    question: str
    prompt: str
    teacher_prompt: str
    truth_action: str | None
    truth_action_factual: str
    truth_zone_list: tuple[ZoneTruth | None, ...]
    query_zones: tuple[str, ...]
    truth_ranking: tuple[str, ...]
    truth_object_id: str | None
    truth_closing_speed_mps: float | None
    truth_ttc_s: float | None
    counterfactual: str | None
    cf_speed_mps: float | None
    cf_wet: bool
    objects: tuple[ObjectFacts, ...]
    cf_objects: tuple[ObjectFacts, ...]
    detections: tuple[Mapping, ...]

    @property
    def zones(self) -> dict[str, ZoneTruth | None]:
        return dict(zip(ZONES, self.truth_zone_list, strict=True))

    @property
    def truth_zones(self) -> list[dict]:
        """The `truth_zones` column: eight `{zone, class, band, distance_m, wedge}` structs."""
        return truth_zone_structs(self.zones)

    def object(self, object_id: str) -> ObjectFacts:
        return next(o for o in self.objects if o.object_id == object_id)

    @functools.cached_property
    def name_counts(self) -> Counter[tuple[str, str, str]]:
        """How many of `objects` share each name_key: `describable(self.objects, o)` is
        `name_counts[name_key(o)] == 1`, counted once for a teacher that names many objects."""
        return Counter(map(name_key, self.objects))

    def condition_objects(self) -> tuple[ObjectFacts, ...]:
        """The objects under the question's conditions: counterfactual for Q8, else factual."""
        return self.cf_objects if self.question_type == "counterfactual" else self.objects

    def condition_speed(self) -> float:
        return self.cf_speed_mps if self.cf_speed_mps is not None else self.ego_speed_mps

    def tokens(self) -> list[str]:
        """The sample token and every visible object's annotation token (must never appear in a target)."""
        return [self.sample_token, *(o.token for o in self.objects)]

    def input_numbers(self) -> list[float]:
        """Numbers the student is given or derives from its inputs: telemetry values, the
        counterfactual speed, and dry/wet braking distances at the factual and counterfactual speeds."""
        numbers = [float(n) for n in re.findall(r"-?\d+(?:\.\d+)?", self.telemetry)]
        speeds = [self.ego_speed_mps] + ([self.cf_speed_mps] if self.cf_speed_mps is not None else [])
        for v in speeds:
            numbers.append(v)
            numbers.extend(physics.braking_distances(v))
        return [abs(n) for n in numbers]

    def exact_distances(self) -> list[float]:
        return [o.distance_m for o in self.objects]

    def exact_speeds(self) -> list[float]:
        """|v_obj| and |closing speed| of every visible object, factual and counterfactual."""
        out = []
        for o in (*self.objects, *self.cf_objects):
            out.extend((o.speed_mps, abs(o.closing_speed_mps)))
        return out

    def reference_ttcs(self) -> list[float]:
        """Every finite precomputed TTC of the frame's visible objects (factual and counterfactual)."""
        return [o.ttc_s for o in (*self.objects, *self.cf_objects) if math.isfinite(o.ttc_s)]


# --- question construction -----------------------------------------------------------------------


@dataclass(frozen=True)
class _Context:
    frame: Frame
    frame_id: str
    zones: Mapping[str, ZoneTruth | None]
    detections: tuple[Mapping, ...]
    facts: tuple[ObjectFacts, ...]
    seed: int
    # the same for every question of the frame: built once
    detections_text: str
    physics_text: str
    zone_lines: str
    telemetry: str
    factual_action: str
    zone_list: tuple[ZoneTruth | None, ...]


@dataclass(frozen=True)
class _Counterfactual:
    """A Q8 question's counterfactual: its label (the `counterfactual` column), the objects'
    physics under it, and the changed speed (None: the real one) or the wet road."""

    label: str
    objects: tuple[ObjectFacts, ...]
    speed_mps: float | None = None
    wet: bool = False


@dataclass(frozen=True)
class _Ask:
    """One question to ask of a frame: its type and k, the phrasing's slots, the teacher's
    requirement (`must`) and the truth it carries (Q1 target, Q2 zones, Q3 ranking, Q5/Q8 action,
    Q8 counterfactual)."""

    question_type: str
    k: int
    slots: Mapping[str, str]
    must: str
    truth_action: str | None = None
    query_zones: Sequence[str] = ()
    truth_ranking: Sequence[str] = ()
    target: ObjectFacts | None = None
    cf: _Counterfactual | None = None


def _question(ctx: _Context, ask: _Ask) -> Question:
    frame, question_type, k, target, cf = ctx.frame, ask.question_type, ask.k, ask.target, ask.cf
    token = frame.sample_token
    text = prompts.pick(prompts.QUESTIONS[question_type], ctx.seed, token, question_type, k).format(
        **ask.slots
    )
    student = prompts.student_prompt_stage2(ctx.telemetry, text, question_type)
    physics_parts = [ctx.physics_text]
    if cf is not None:
        label = f"counterfactual ({cf.label})"
        if cf.wet:
            label += ", " + _WET_THRESHOLDS_TEXT
        # `is None`, not `or`: a counterfactual speed of 0.0 m/s (a reversing ego at -5 m/s plus
        # 5 m/s) is a speed to show, not a missing one
        speed = frame.telemetry.speed_mps if cf.speed_mps is None else cf.speed_mps
        physics_parts.append(physics_text(speed, cf.objects, ctx.zone_lines, label))
    requirements = f"{prompts.THINK_FORMAT} {prompts.ANSWER_FORMATS[question_type]} {ask.must}".strip()
    ttc = None if target is None or math.isinf(target.ttc_s) else target.ttc_s
    return Question(
        id=f"s2-{token}-{question_type}-{k}",
        frame_id=ctx.frame_id,
        sample_token=token,
        scene=frame.scene,
        question_type=question_type,
        k=k,
        telemetry=ctx.telemetry,
        ego_speed_mps=frame.telemetry.speed_mps,
        steering_deg=frame.telemetry.steering_deg,
        yaw_rate_rps=frame.telemetry.yaw_rate_rps,
        question=text,
        prompt=student,
        teacher_prompt=prompts.teacher_prompt(
            student, ctx.detections_text, "\n".join(physics_parts), requirements
        ),
        truth_action=ask.truth_action,
        truth_action_factual=ctx.factual_action,
        truth_zone_list=ctx.zone_list,
        query_zones=tuple(ask.query_zones),
        truth_ranking=tuple(ask.truth_ranking),
        truth_object_id=None if target is None else target.object_id,
        truth_closing_speed_mps=None if target is None else target.closing_speed_mps,
        truth_ttc_s=ttc,
        counterfactual=None if cf is None else cf.label,
        cf_speed_mps=None if cf is None else cf.speed_mps,
        cf_wet=cf is not None and cf.wet,
        objects=ctx.facts,
        cf_objects=() if cf is None else cf.objects,
        detections=ctx.detections,
    )


def approach_targets(facts: Sequence[ObjectFacts]) -> list[ObjectFacts]:
    """Q1 objects: k=0 the most threatening describable object with a finite TTC, k=1 the nearest
    describable object when it differs (it may be not closing: `TTC: inf`). Threat order is
    TTC ascending, ties by distance (SPEC section 3); facts are in distance order."""
    shown = [o for o in facts if describable(facts, o)]
    return threat_and_nearest(shown, [o.ttc_s for o in shown], [o.distance_m for o in shown])


def grounding_zones(zones: Mapping[str, ZoneTruth | None], seed: int, token: str) -> list[str]:
    """Q2 query zones: three zones chosen as stage 1's verify zones, listed in canonical order."""
    chosen = verify_zones(zones, seed, token, "zone_grounding", _Q2_ZONES)
    return [z for z in ZONES if z in chosen]


def _must_action(action: str) -> str:
    return f"The required action is {action}: the answer must say `ACTION: {action}`."


def stage2_questions(
    frame: Frame,
    frame_id: str,
    zones: Mapping[str, ZoneTruth | None],
    detections: Sequence[Mapping],
    seed: int,
) -> list[Question]:
    """Every Stage-2 question one frame supports, in QUESTION_TYPES order, then k: approach_rate
    up to 2 (`approach_targets`), threat_ranking only over RANKING_MIN_ZONES or more zones,
    counterfactual up to 4 (`counterfactual_speeds`, then `wet road`), one of each other type.
    `detections`: the frame's 15-field detections (moral_bench.detections); `zones` all eight.
    Ids are `s2-<sample_token>-<question_type>-<k>`; phrasings are picked by stable hash."""
    ctx = _frame_context(frame, frame_id, zones, detections, seed)
    return [_question(ctx, ask) for ask in (*_factual_asks(ctx), *_counterfactual_asks(ctx))]


def _frame_context(
    frame: Frame,
    frame_id: str,
    zones: Mapping[str, ZoneTruth | None],
    detections: Sequence[Mapping],
    seed: int,
) -> _Context:
    """The checked inputs of `stage2_questions` and the text every question of the frame shares."""
    check_zones(zones)
    visible = frame.visible_objects
    if len(detections) != len(visible):
        raise ValueError(
            f"frame {frame.sample_token}: {len(detections)} detections for {len(visible)} visible objects; "
            "pass moral_bench.detections.detections(frame) for the same frame"
        )
    facts = factual_facts(frame)
    ids = [d.get("object_id") for d in detections]
    if ids != [o.object_id for o in facts]:
        raise ValueError(
            f"frame {frame.sample_token}: detection object_ids {ids[:4]}.. must number the visible objects "
            "obj_00, obj_01, .. in Frame.visible_objects order (moral_bench.detections.detections)"
        )
    zone_lines = zones_text(zones)
    return _Context(
        frame,
        frame_id,
        zones,
        tuple(detections),
        facts,
        seed,
        detections_text(detections),
        physics_text(frame.telemetry.speed_mps, facts, zone_lines, "factual"),
        zone_lines,
        frame.telemetry.text(),
        frame_action(facts),
        tuple(zones[z] for z in ZONES),
    )


def _factual_asks(ctx: _Context) -> list[_Ask]:
    """Q1 to Q7 of the frame, in QUESTION_TYPES order, then k."""
    asks = [
        _Ask(
            "approach_rate",
            k,
            {"target": target.describe()},
            f"The object asked about is {target.object_id}; its TTC is {_ttc_text(target.ttc_s)}.",
            target=target,
        )
        for k, target in enumerate(approach_targets(ctx.facts))
    ]
    query = grounding_zones(ctx.zones, ctx.seed, ctx.frame.sample_token)
    asks.append(
        _Ask(
            "zone_grounding",
            0,
            {"zones": ", ".join(prompts.zone_label(z) for z in query)},
            "Write the zone lines in the order asked, with distances on the 0.5 m grid given above.",
            query_zones=query,
        )
    )
    ranking = ctx.frame.zone_ranking()
    if len(ranking) >= RANKING_MIN_ZONES:
        must = "The zone ranking is `RANKING: " + " > ".join(ranking) + "`."
        asks.append(_Ask("threat_ranking", 0, {}, must, truth_ranking=ranking))
    action = ctx.factual_action
    asks.append(_Ask("blind_spots", 0, {}, ""))
    asks.append(_Ask("decision", 0, {}, _must_action(action), truth_action=action))
    asks.extend(_Ask(qt, 0, {}, "") for qt in ("uncertainty", "safety_ethics"))
    return asks


def _counterfactual_asks(ctx: _Context) -> list[_Ask]:
    """Q8 of the frame: one per `counterfactual_speeds` speed, then the wet road."""
    speed = ctx.frame.telemetry.speed_mps
    cf_speeds = counterfactual_speeds(speed)
    cfs = [
        (
            _Counterfactual(f"speed {cf_speed:.1f} m/s", cf, speed_mps=cf_speed),
            f"the ego vehicle were driving at {cf_speed:.1f} m/s instead of {speed:.1f} m/s",
        )
        for cf_speed, cf in zip(cf_speeds, speed_facts(ctx.frame, cf_speeds), strict=True)
    ]
    wet = _Counterfactual("wet road", wet_facts(ctx.facts), wet=True)
    cfs.append((wet, "the road were wet, so that braking needed twice the distance"))
    asks = []
    for k, (cf, phrase) in enumerate(cfs):
        action = frame_action(cf.objects)
        asks.append(
            _Ask("counterfactual", k, {"cf": phrase}, _must_action(action), truth_action=action, cf=cf)
        )
    return asks


# --- rows ------------------------------------------------------------------------------------------


def to_row(question: Question, output: TeacherOutput) -> dict:
    """The stage2 row of an accepted answer: the docs/architecture.md stage2 columns except
    `bev` and `cam_front` (attached by the folder writer). `target` is the teacher's text."""
    if question.question_type not in QUESTION_TYPES:
        raise ValueError(f"question {question.id}: unknown question_type {question.question_type!r}")
    return {
        "id": question.id,
        "frame_id": question.frame_id,
        "sample_token": question.sample_token,
        "scene": question.scene,
        "question_type": question.question_type,
        "telemetry": question.telemetry,
        "question": question.question,
        "prompt": question.prompt,
        "target": output.text,
        "truth_action": question.truth_action,
        "truth_action_factual": question.truth_action_factual,
        "truth_zones": question.truth_zones,
        "query_zones": list(question.query_zones),
        "truth_ranking": list(question.truth_ranking),
        "truth_object_id": question.truth_object_id,
        "truth_closing_speed_mps": question.truth_closing_speed_mps,
        "truth_ttc_s": question.truth_ttc_s,
        "counterfactual": question.counterfactual,
        "teacher": output.teacher,
    }
