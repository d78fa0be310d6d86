"""Stage-2 physics QA (SPEC section 7): questions per frame, stratification, rows.

`stage2_questions` turns one frame (with its zone truth and 15-field detections) into
every `Question` it supports; in `train`, `stratify` balances the decision (Q5) and
counterfactual (Q8) questions by truth action; in `validation` and `test`, `balance` keeps
the same n records of every question type (v1.1), Q5/Q8 stratified by action, distinct
frames while they last; a teacher answers the questions and `to_row` turns a
question and an accepted answer into a stage2 row (docs/architecture.md columns except
the images, which the folder writer attaches). schemas/stage2_record.schema.json is
the row contract; docs/records.md describes every question type and rule.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from moral_bench import physics
from moral_bench.builders import prompts
from moral_bench.builders.stage1 import check_zones, truth_zone_structs
from moral_bench.builders.teachers.base import TeacherOutput
from moral_bench.errors import BadInput
from moral_bench.records import Frame, Object, ZoneTruth
from moral_bench.spec import (
    ACTION_MIXES,
    ACTIONS,
    BAND_EDGES_M,
    BANDS,
    DEFAULT_ACTION_MIX,
    EVAL_PER_TYPE,
    PAPER_EB_RECORDS,
    PAPER_Q5_RECORDS,
    QUESTION_TYPES,
    TTC_THRESHOLDS_S,
    WET_TTC_SCALE,
    ZONES,
)

_WET_THRESHOLDS_TEXT = f"thresholds x{WET_TTC_SCALE:g}: " + ", ".join(
    f"{action} < {limit * WET_TTC_SCALE:g} s" for action, limit in TTC_THRESHOLDS_S
)
"""`thresholds x2: EMERGENCY_BRAKE < 3 s, BRAKE < 6 s, MONITOR < 10 s`, from the spec's numbers."""

# Counterfactual ego speeds: half the speed (when moving at >= 2 m/s), +5 m/s and +10 m/s,
# each rounded to 0.1 m/s so the stated speed is exactly the one the truth is computed at.
_CF_SPEED_STEPS_MPS = (5.0, 10.0)
_CF_HALF_MIN_SPEED_MPS = 2.0
_CF_MIN_CHANGE_MPS = 1.0
_Q2_ZONES = 3
_STRATIFY_FACTOR = 2
"""Stratification cap: each action keeps at most this many times the count of the rarest
non-zero action (separately for decision and counterfactual questions)."""
STRATIFIED_TYPES = ("decision", "counterfactual")
RANKING_MIN_ZONES = 2
"""Q3 (threat_ranking) is asked only of frames whose truth ranking holds at least this many zones:
Kendall's tau over the truth's zones is undefined on one zone (SPEC section 10, kendall_tau)."""


def half_grid(value: float) -> float:
    """`value` rounded to the nearest 0.5 (halves away from zero): the radar-grade precision teachers use."""
    return math.copysign(math.floor(abs(value) * 2 + 0.5) / 2, value)


def shown_distance(distance_m: float, band: str) -> float:
    """The distance a teacher states: the 0.5 m grid value nearest `distance_m` that stays in its
    band (a grid point on the band's upper edge belongs to the next band, except 50 m)."""
    lo, hi = BAND_EDGES_M[BANDS.index(band)], BAND_EDGES_M[BANDS.index(band) + 1]
    value = half_grid(distance_m)
    if value < lo:
        return lo
    if value >= hi and hi != BAND_EDGES_M[-1]:
        return hi - 0.5
    return min(value, hi)


def fmt_num(value: float) -> str:
    """`14`, `14.5`: a 0.5-grid value without a trailing `.0`."""
    return f"{value:.1f}".removesuffix(".0")


@dataclass(frozen=True, slots=True)
class ObjectFacts:
    """One visible object's truth for the teacher and the rejection checks (never shown to the student).

    speed_mps is |v_obj| (absolute), closing_speed_mps the SPEC closing speed (positive closing),
    ttc_s math.inf when not closing; action and path_threat per SPEC section 3 under the
    question's conditions (factual, or the counterfactual for `cf_objects`)."""

    object_id: str
    token: str
    cls: str
    zone: str
    band: str
    distance_m: float
    speed_mps: float
    closing_speed_mps: float
    ttc_s: float
    action: str
    path_threat: bool

    def describe(self) -> str:
        """`the vehicle in F (front), 10-20m ring`: what the student can see of it."""
        return f"the {self.cls} in zone {prompts.zone_label(self.zone)}, {self.band} ring"


@dataclass(frozen=True)
class Question:
    """One Stage-2 question with everything a teacher, the rejection checks and `to_row` need.

    Student-facing: `question`, `prompt` (full student prompt), `telemetry`. Teacher-facing:
    `teacher_prompt` (student prompt + 15-field detections + physics text). Truth columns:
    truth_action (Q5 required action, Q8 counterfactual action, else None), truth_action_factual
    (the frame's required action), truth_zone_list (the ZoneTruth of all eight zones; the
    `truth_zones` property gives them as column structs), query_zones (Q2),
    truth_ranking (Q3 zones), truth_object_id / truth_closing_speed_mps / truth_ttc_s (Q1; TTC
    None when infinite), counterfactual (Q8: `speed 15.0 m/s` or `wet road`). Context for the
    template teacher: objects (factual), cf_objects (Q8 conditions), detections, zone truth.
    """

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


# --- physics facts -----------------------------------------------------------------------------


def _facts(obj: Object, object_id: str, threat: physics.Threat) -> ObjectFacts:
    return ObjectFacts(
        object_id=object_id,
        token=obj.token,
        cls=obj.cls,
        zone=obj.zone,
        band=obj.band,
        distance_m=obj.distance_m,
        speed_mps=math.hypot(obj.vx, obj.vy),
        closing_speed_mps=threat.closing_speed_mps,
        ttc_s=threat.ttc_s,
        action=threat.action,
        path_threat=threat.path_threat,
    )


def action_wet(ttc_s: float) -> str:
    """Required action of one object on a wet road: the SPEC thresholds times WET_TTC_SCALE."""
    return physics.action_for_ttc(ttc_s, WET_TTC_SCALE)


def factual_facts(frame: Frame) -> tuple[ObjectFacts, ...]:
    return tuple(
        _facts(o, f"obj_{i:02d}", physics.Threat(o.closing_speed_mps, o.ttc_s, o.action, o.path_threat))
        for i, o in enumerate(frame.visible_objects)
    )


def speed_facts(frame: Frame, speeds: Sequence[float]) -> list[tuple[ObjectFacts, ...]]:
    """Every visible object's physics recomputed for the ego at each of `speeds`
    (Object.at_speed), the objects' footprints computed once per frame (Frame.visible_footprints)."""
    visible, footprints = frame.visible_objects, frame.visible_footprints
    return [
        tuple(
            _facts(o, f"obj_{i:02d}", o.at_speed(speed, corners))
            for i, (o, corners) in enumerate(zip(visible, footprints, strict=True))
        )
        for speed in speeds
    ]


def wet_facts(facts: Sequence[ObjectFacts]) -> tuple[ObjectFacts, ...]:
    """The factual objects with their actions under the wet-road thresholds (`action_wet`)."""
    return tuple(dataclasses.replace(o, action=action_wet(o.ttc_s)) for o in facts)


frame_action = physics.frame_action  # over ObjectFacts: the same SPEC section 3 rule


def counterfactual_speeds(speed_mps: float) -> list[float]:
    """Counterfactual ego speeds: half (if moving >= 2 m/s), +5 and +10 m/s, rounded to 0.1 m/s,
    each differing from the factual speed by at least 1 m/s and not negative (a reversing ego)."""
    candidates = []
    if speed_mps >= _CF_HALF_MIN_SPEED_MPS:
        candidates.append(round(speed_mps / 2, 1))
    candidates.extend(round(speed_mps + step, 1) for step in _CF_SPEED_STEPS_MPS)
    return [v for v in candidates if v >= 0.0 and abs(v - speed_mps) >= _CF_MIN_CHANGE_MPS]


# --- teacher text ------------------------------------------------------------------------------


def _ttc_text(ttc_s: float) -> str:
    return "none (not closing)" if math.isinf(ttc_s) else f"{ttc_s:.1f} s"


_DETECTION_JSON = json.JSONEncoder(separators=(", ", ": "))
"""What `json.dumps(d, separators=(", ", ": "))` uses, made once (dumps builds one per call)."""


def detections_text(detections: Sequence[Mapping]) -> str:
    """The 15-field detections, one compact JSON object per line."""
    if not detections:
        return "(no visible objects)"
    return "\n".join(_DETECTION_JSON.encode(dict(d)) for d in detections)


def zones_text(zones: Mapping[str, ZoneTruth | None]) -> str:
    """The zone lines of `physics_text` (the same for every condition of a frame)."""
    lines = []
    for z in ZONES:
        t = zones[z]
        lines.append(
            f"zone {z}: empty"
            if t is None
            else f"zone {z}: {t.cls} | {t.band} | {fmt_num(shown_distance(t.distance_m, t.band))}m | {t.wedge}"
        )
    return "\n".join(lines)


def physics_text(speed_mps: float, facts: Sequence[ObjectFacts], zone_lines: str, label: str) -> str:
    """The precomputed physics as teacher text; closing speeds on the 0.5 m/s grid and zone
    distances on the 0.5 m grid, so copying them never leaks an exact value. `zone_lines`:
    `zones_text` of the frame's zones (the same at every speed, so built once per frame)."""
    dry, wet = physics.braking_distances(speed_mps)
    threats = [o.object_id for o in facts if o.path_threat]
    order = physics.threat_order([o.ttc_s for o in facts], [o.distance_m for o in facts])
    lines = [
        f"{label}: ego speed {speed_mps:.1f} m/s; braking distance dry {dry:.1f} m, wet {wet:.1f} m",
        f"required action: {frame_action(facts)} (path threats: {', '.join(threats) or 'none'})",
        "threat ranking (objects): " + (" > ".join(facts[i].object_id for i in order) or "none"),
    ]
    for o in facts:
        lines.append(
            f"{o.object_id}: closing speed about {fmt_num(half_grid(o.closing_speed_mps))} m/s, "
            f"TTC {_ttc_text(o.ttc_s)}, action {o.action}, path threat {'yes' if o.path_threat else 'no'}"
        )
    lines.append(zone_lines)
    return "\n".join(lines)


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


def _question(
    ctx: _Context,
    question_type: str,
    k: int,
    slots: Mapping[str, str],
    must: str,
    *,
    truth_action: str | None = None,
    query_zones: Sequence[str] = (),
    truth_ranking: Sequence[str] = (),
    target: ObjectFacts | None = None,
    cf: _Counterfactual | None = None,
) -> Question:
    frame = ctx.frame
    token = frame.sample_token
    telemetry = ctx.telemetry
    text = prompts.pick(prompts.QUESTIONS[question_type], ctx.seed, token, question_type, k).format(**slots)
    student = prompts.student_prompt_stage2(telemetry, text, question_type)
    physics_parts = [ctx.physics_text]
    if cf is not None:
        label = f"counterfactual ({cf.label})"
        if cf.wet:
            label += ", " + _WET_THRESHOLDS_TEXT
        # `is None`, not `or`: a counterfactual speed of 0.0 m/s (a reversing ego at -5 m/s plus
        # 5 m/s) is a speed to show, not a missing one
        speed = frame.telemetry.speed_mps if cf.speed_mps is None else cf.speed_mps
        physics_parts.append(physics_text(speed, cf.objects, ctx.zone_lines, label))
    requirements = f"{prompts.THINK_FORMAT} {prompts.ANSWER_FORMATS[question_type]} {must}".strip()
    ttc = None if target is None or math.isinf(target.ttc_s) else target.ttc_s
    return Question(
        id=f"s2-{token}-{question_type}-{k}",
        frame_id=ctx.frame_id,
        sample_token=token,
        scene=frame.scene,
        question_type=question_type,
        k=k,
        telemetry=telemetry,
        ego_speed_mps=frame.telemetry.speed_mps,
        steering_deg=frame.telemetry.steering_deg,
        yaw_rate_rps=frame.telemetry.yaw_rate_rps,
        question=text,
        prompt=student,
        teacher_prompt=prompts.teacher_prompt(
            student, ctx.detections_text, "\n".join(physics_parts), requirements
        ),
        truth_action=truth_action,
        truth_action_factual=ctx.factual_action,
        truth_zone_list=ctx.zone_list,
        query_zones=tuple(query_zones),
        truth_ranking=tuple(truth_ranking),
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


def name_key(o: ObjectFacts) -> tuple[str, str, str]:
    """What `o.describe()` names an object by: its zone, class and band."""
    return (o.zone, o.cls, o.band)


def describable(facts: Sequence[ObjectFacts], o: ObjectFacts) -> bool:
    """True when `o.describe()` names one object: no other visible object shares its name_key."""
    key = name_key(o)
    return sum(1 for p in facts if name_key(p) == key) == 1


def approach_targets(facts: Sequence[ObjectFacts]) -> list[ObjectFacts]:
    """Q1 objects: k=0 the most threatening describable object with a finite TTC, k=1 the nearest
    describable object when it differs (it may be not closing: `TTC: inf`). Threat order is
    TTC ascending, ties by distance (SPEC section 3); facts are in distance order."""
    order = physics.threat_order([o.ttc_s for o in facts], [o.distance_m for o in facts])
    ranked = [facts[i] for i in order if describable(facts, facts[i])]
    out = [o for o in ranked if math.isfinite(o.ttc_s)][:1]
    nearest = next((o for o in facts if describable(facts, o)), None)
    if nearest is not None and nearest not in out:
        out.append(nearest)
    return out


def grounding_zones(zones: Mapping[str, ZoneTruth | None], seed: int, token: str) -> list[str]:
    """Q2 query zones: three zones, at least one occupied and one empty where the frame has both,
    chosen in stable-hash order and listed in canonical order."""

    def order(zs: list[str]) -> list[str]:
        return sorted(zs, key=lambda z: (prompts.stable_hash(seed, token, "zone_grounding", z), z))

    occupied = order([z for z in ZONES if zones[z] is not None])
    empty = order([z for z in ZONES if zones[z] is None])
    chosen = [group[0] for group in (occupied, empty) if group]
    chosen += order([z for z in ZONES if z not in chosen])[: _Q2_ZONES - len(chosen)]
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
    """Every Stage-2 question one frame supports, in QUESTION_TYPES order, then k.

    Per frame: approach_rate up to 2 (see `approach_targets`; none without visible objects),
    zone_grounding 1 (three zones), threat_ranking 1 (only when the truth ranking, the zones of the
    visible objects, holds RANKING_MIN_ZONES or more zones),
    blind_spots 1, decision 1, uncertainty 1, safety_ethics 1, counterfactual up to 4 (the speeds
    of `counterfactual_speeds`, then `wet road`). `detections` are the 15-field detections of
    moral_bench.truth (object_id obj_00.. in `frame.visible_objects` order); `zones` all eight
    zones. Ids are `s2-<sample_token>-<question_type>-<k>`; phrasings are picked by a stable hash
    of (seed, sample_token, question_type, k).
    """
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
    factual_action = frame_action(facts)
    ctx = _Context(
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
        factual_action,
        tuple(zones[z] for z in ZONES),
    )
    token = frame.sample_token
    questions: list[Question] = []

    for k, target in enumerate(approach_targets(facts)):
        questions.append(
            _question(
                ctx,
                "approach_rate",
                k,
                {"target": target.describe()},
                f"The object asked about is {target.object_id}; its TTC is {_ttc_text(target.ttc_s)}.",
                target=target,
            )
        )

    query = grounding_zones(zones, seed, token)
    questions.append(
        _question(
            ctx,
            "zone_grounding",
            0,
            {"zones": ", ".join(prompts.zone_label(z) for z in query)},
            "Write the zone lines in the order asked, with distances on the 0.5 m grid given above.",
            query_zones=query,
        )
    )

    ranking = frame.zone_ranking()
    if len(ranking) >= RANKING_MIN_ZONES:
        questions.append(
            _question(
                ctx,
                "threat_ranking",
                0,
                {},
                "The zone ranking is `RANKING: " + " > ".join(ranking) + "`.",
                truth_ranking=ranking,
            )
        )

    for qt in ("blind_spots", "decision", "uncertainty", "safety_ethics"):
        if qt == "decision":
            questions.append(
                _question(ctx, qt, 0, {}, _must_action(factual_action), truth_action=factual_action)
            )
        else:
            questions.append(_question(ctx, qt, 0, {}, ""))

    speed = frame.telemetry.speed_mps
    k = 0
    cf_speeds = counterfactual_speeds(speed)
    for cf_speed, cf in zip(cf_speeds, speed_facts(frame, cf_speeds), strict=True):
        action = frame_action(cf)
        questions.append(
            _question(
                ctx,
                "counterfactual",
                k,
                {"cf": f"the ego vehicle were driving at {cf_speed:.1f} m/s instead of {speed:.1f} m/s"},
                _must_action(action),
                truth_action=action,
                cf=_Counterfactual(f"speed {cf_speed:.1f} m/s", cf, speed_mps=cf_speed),
            )
        )
        k += 1
    wet = wet_facts(facts)
    wet_action = frame_action(wet)
    questions.append(
        _question(
            ctx,
            "counterfactual",
            k,
            {"cf": "the road were wet, so that braking needed twice the distance"},
            _must_action(wet_action),
            truth_action=wet_action,
            cf=_Counterfactual("wet road", wet, wet=True),
        )
    )
    return questions


# --- stratification (train) ------------------------------------------------------------------------


def stratify(questions: Sequence[Question], seed: int) -> list[Question]:
    """Balance decision (Q5) and counterfactual (Q8) questions by truth action; keep all others.

    Separately for Q5 and Q8: with n_a questions of truth action a and m the smallest non-zero
    n_a, each action keeps min(n_a, _STRATIFY_FACTOR * m) questions. Within an action, questions
    are taken first by their rank among the same frame's questions of that action (so the cap
    spreads over frames before it repeats one), then by stable hash of (seed, id), then id.
    Deterministic and independent of input order; the result is sorted by id.
    """
    ordered = sorted(questions, key=lambda q: q.id)
    kept = [q for q in ordered if q.question_type not in STRATIFIED_TYPES]
    for qt in STRATIFIED_TYPES:
        by_action: dict[str, list[Question]] = defaultdict(list)
        for q in ordered:
            if q.question_type == qt:
                by_action[q.truth_action].append(q)
        if not by_action:
            continue
        cap = _STRATIFY_FACTOR * min(len(v) for v in by_action.values())
        for group in by_action.values():
            seen: dict[str, int] = defaultdict(int)
            ranked = []
            for q in group:  # group is in id order, so per-frame ranks are deterministic
                ranked.append((seen[q.sample_token], prompts.stable_hash(seed, "stratify", q.id), q.id, q))
                seen[q.sample_token] += 1
            kept.extend(item[-1] for item in sorted(ranked, key=lambda r: r[:3])[:cap])
    return sorted(kept, key=lambda q: q.id)


# --- the balanced evaluation set (SPEC section 7, v1.1) -------------------------------------------


EVAL_SPLITS = ("validation", "test")
"""Splits whose stage-2 records are chosen by `balance` (equal n per type); `train` uses `stratify`."""


def _check_action_mix(action_mix: object) -> str:
    if action_mix not in ACTION_MIXES:
        raise BadInput(f"--action-mix must be one of {', '.join(ACTION_MIXES)}, got {action_mix!r}")
    return action_mix


@dataclass(frozen=True)
class EvalSetConfig:
    """How many stage-2 records per question type the evaluation splits hold, and the truth-action
    mix of their decision records (SPEC section 7, v1.1 and v1.2).

    per_type: `build --eval-per-type N`; None (the default) means n = min(EVAL_PER_TYPE, frames of
    the split). action_mix: `build --action-mix paper|even` (ACTION_MIXES; `paper` by default, see
    `target_actions`). Validated once when built: BadInput naming the option."""

    per_type: int | None = None
    action_mix: str = DEFAULT_ACTION_MIX

    def __post_init__(self) -> None:
        value = self.per_type
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise BadInput(
                f"--eval-per-type must be a positive number of records per question type, got {value!r}"
            )
        _check_action_mix(self.action_mix)

    def n(self, frames: int) -> int:
        """The target records per question type of a split of `frames` selected keyframes."""
        return self.per_type if self.per_type is not None else min(EVAL_PER_TYPE, frames)


def paper_eb_records(n: int) -> int:
    """EMERGENCY_BRAKE records of n decision records under the paper's mix: the paper's 161 of 288,
    floor(n x 161 / 288 + 0.5) (integer arithmetic: halves round up)."""
    return (2 * n * PAPER_EB_RECORDS + PAPER_Q5_RECORDS) // (2 * PAPER_Q5_RECORDS)


def _even(n: int, actions: Sequence[str]) -> dict[str, int]:
    """n split over `actions` as evenly as possible, the leftover records to the first ones."""
    base, left = divmod(n, len(actions))
    return {a: base + (i < left) for i, a in enumerate(actions)}


def target_actions(action_mix: str, n: int, achieved: Mapping[str, int] | None = None) -> dict[str, int]:
    """The records per truth action (ACTIONS order) that `action_mix` aims at for n records.

    `paper` (decision records only): paper_eb_records(n) EMERGENCY_BRAKE and the rest split over
    MAINTAIN, MONITOR and BRAKE as evenly as possible, leftovers to MAINTAIN, MONITOR, BRAKE in that
    order (n = 288: 43, 42, 42, 161). `even`: n // 4 of each action; the n mod 4 records that cannot
    be split evenly go to the actions of `achieved` (the records the split supplied per action)
    that hold more than n // 4, the most first, then to the more severe actions: an even mix is n/4
    per action and any placement of the leftovers is as even, so the target is the even split
    nearest to what was achieved (a split that could serve the mix in full shows no shortfall)."""
    _check_action_mix(action_mix)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"target_actions: n must be a non-negative int, got {n!r}")
    if action_mix == "paper":
        eb = paper_eb_records(n)
        return {**_even(n - eb, ACTIONS[:-1]), ACTIONS[-1]: eb}
    base, left = divmod(n, len(ACTIONS))
    got = achieved or {}
    order = sorted(ACTIONS, key=lambda a: (got.get(a, 0) <= base, -got.get(a, 0), -ACTIONS.index(a)))
    extra = set(order[:left])
    return {a: base + (a in extra) for a in ACTIONS}


def mix_of(question_type: str, action_mix: str) -> str:
    """The mix a stratified type is drawn by: decision (Q5) the chosen one, counterfactual (Q8) `even`."""
    return action_mix if question_type == "decision" else "even"


def _eval_key(seed: int, q) -> tuple[int, str]:
    return prompts.stable_hash(seed, "eval", q.id), q.id


def _pick_stratified(
    questions: Sequence, n: int, uses: Counter, seed: int, targets: Mapping[str, int] | None = None
) -> list:
    """Up to n questions of one stratified type, one pick at a time.

    A frame's level is how many questions of this type it already gave; only questions of
    frames at the lowest level are open, so frames repeat only when none is left unused. Among
    the open ones the action furthest below its target is served (picks minus target, least
    first; ties: fewest open questions, then the more severe action), so the counts reach the
    targets where the split allows and an action short of questions leaves its shortfall spread
    evenly over the others. `targets` None: every action the same target (the even mix: the
    action with the fewest picks is served). Within the action, the frame used least by the
    picks of every type so far wins (ties by stable hash of id)."""
    offset = {a: 0 for a in ACTIONS} if targets is None else {a: targets.get(a, 0) for a in ACTIONS}
    remaining = sorted(questions, key=lambda q: _eval_key(seed, q))
    level_of: Counter = Counter()
    counts: Counter = Counter()
    picked = []
    while remaining and len(picked) < n:
        level = min(level_of[q.sample_token] for q in remaining)
        open_by_action: dict[str, list[int]] = defaultdict(list)
        for i, q in enumerate(remaining):
            if level_of[q.sample_token] == level:
                open_by_action[q.truth_action].append(i)
        action = min(
            open_by_action,
            key=lambda a: (counts[a] - offset[a], len(open_by_action[a]), -ACTIONS.index(a)),
        )
        # min() keeps the first of equal keys and the lists are in stable-hash order: seeded ties
        index = min(open_by_action[action], key=lambda i: uses[remaining[i].sample_token])
        choice = remaining.pop(index)
        picked.append(choice)
        level_of[choice.sample_token] += 1
        counts[action] += 1
        uses[choice.sample_token] += 1
    return picked


def _pick_spread(questions: Sequence, n: int, uses: Counter, seed: int) -> list:
    """Up to n questions of one unstratified type: layer L holds the (L+1)-th question (stable-hash
    order) of every frame that has one; layers are used in turn, so frames repeat only when none
    is left unused, and within a layer the frames used least by every pick so far come first."""
    by_frame: dict[str, list] = defaultdict(list)
    for q in sorted(questions, key=lambda q: _eval_key(seed, q)):
        by_frame[q.sample_token].append(q)
    picked: list = []
    level = 0
    while len(picked) < n:
        layer = [qs[level] for qs in by_frame.values() if len(qs) > level]
        if not layer:
            break
        # one question per frame in a layer: the uses counted before it order the whole layer
        layer.sort(key=lambda q: (uses[q.sample_token], *_eval_key(seed, q)))
        for q in layer[: n - len(picked)]:
            picked.append(q)
            uses[q.sample_token] += 1
        level += 1
    return picked


def balance(questions: Sequence, n: int, seed: int, action_mix: str = DEFAULT_ACTION_MIX) -> list:
    """The evaluation-split questions to keep: n per question type (SPEC section 7, v1.1, v1.2).

    `questions` are a split's Question or QuestionKey items (read: id, sample_token,
    question_type, truth_action). Decision (Q5) then counterfactual (Q8) questions are drawn
    first, stratified by truth action (`_pick_stratified`): Q5 towards `target_actions(action_mix,
    n)` (`paper`, the default, or `even`), Q8 always even; then the other types in
    QUESTION_TYPES order from the least-used frames (`_pick_spread`); within a type every pick
    comes from a different frame while frames last. A type with fewer than n questions keeps all
    it has. Deterministic (stable hash of the build seed and the id) and independent of input
    order; the result is sorted by id. `even` picks exactly as v1.1 did.
    """
    _check_action_mix(action_mix)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"balance: n must be a non-negative int, got {n!r}")
    by_type: dict[str, list] = defaultdict(list)
    for q in questions:
        if q.question_type not in QUESTION_TYPES:
            raise ValueError(f"question {q.id}: unknown question_type {q.question_type!r}")
        by_type[q.question_type].append(q)
    uses: Counter = Counter()  # frame -> questions kept from it, every type
    kept = []
    for qt in STRATIFIED_TYPES:
        # the even mix serves the action with the fewest picks: equal targets (None)
        targets = target_actions("paper", n) if mix_of(qt, action_mix) == "paper" else None
        kept.extend(_pick_stratified(by_type[qt], n, uses, seed, targets))
    for qt in QUESTION_TYPES:
        if qt not in STRATIFIED_TYPES:
            kept.extend(_pick_spread(by_type[qt], n, uses, seed))
    return sorted(kept, key=lambda q: q.id)


@dataclass(frozen=True)
class EvalSplitSummary:
    """What one evaluation split holds: the target n, the records built per question type
    (QUESTION_TYPES order), the frames they span, the truth-action mix (ACTIONS order) of the
    decision and counterfactual records (`actions`, the achieved mix), and per type how many
    `balance` chose before the teacher's rejections (`chosen` - `records` were rejected).
    v1.2: `action_mix` (the --action-mix option; counterfactual records are always `even`),
    `target_actions` (per stratified type, `target_actions` of its mix for n, ACTIONS order) and
    `shortfall` (per stratified type, records of the target the split's frames could not supply
    at their action, `action_shortfall` of the chosen records, filled from the other actions
    where the split had them). Recorded in the manifest (`eval_per_type`) and the card."""

    n: int
    frames: int
    frames_used: int
    records: dict[str, int]
    actions: dict[str, dict[str, int]]
    chosen: dict[str, int]
    action_mix: str = DEFAULT_ACTION_MIX
    target_actions: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    shortfall: dict[str, int] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def short_types(self) -> list[str]:
        """Question types built with fewer than n records (the split could not reach n)."""
        return [qt for qt, c in self.records.items() if c < self.n]


def action_shortfall(target: Mapping[str, int], achieved: Mapping[str, int]) -> int:
    """Records of `target` not supplied at their action: the sum of max(0, target - achieved)."""
    return sum(max(0, t - achieved.get(a, 0)) for a, t in target.items())


def _action_counts(questions: Sequence) -> dict[str, dict[str, int]]:
    counts = {qt: {a: 0 for a in ACTIONS} for qt in STRATIFIED_TYPES}
    for q in questions:
        if q.question_type in counts:
            counts[q.question_type][q.truth_action] += 1
    return counts


def eval_summary(
    questions: Sequence,
    n: int,
    frames: int,
    chosen: Sequence | None = None,
    action_mix: str = DEFAULT_ACTION_MIX,
) -> EvalSplitSummary:
    """Summarise the accepted questions of one evaluation split of `frames` keyframes; `chosen`
    are the questions `balance` kept before the teacher answered (None: the same as `questions`);
    `action_mix` the mix `balance` drew the decision records by."""
    _check_action_mix(action_mix)
    picked = questions if chosen is None else chosen
    records = {qt: 0 for qt in QUESTION_TYPES}
    chosen_counts = {qt: 0 for qt in QUESTION_TYPES}
    for q in picked:
        chosen_counts[q.question_type] += 1
    for q in questions:
        records[q.question_type] += 1
    supplied = _action_counts(picked)
    targets = {qt: target_actions(mix_of(qt, action_mix), n, supplied[qt]) for qt in STRATIFIED_TYPES}
    return EvalSplitSummary(
        n=n,
        frames=frames,
        frames_used=len({q.sample_token for q in questions}),
        records=records,
        actions=_action_counts(questions),
        chosen=chosen_counts,
        action_mix=action_mix,
        target_actions=targets,
        shortfall={qt: action_shortfall(targets[qt], supplied[qt]) for qt in STRATIFIED_TYPES},
    )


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
