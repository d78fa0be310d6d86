"""The records of the `stage2-temporal` config (SPEC section 14): image sequences, questions, rows.

A record at keyframe t (k >= K - 1) shows K BEV images, oldest first, each drawn from its own
keyframe taken into the ego frame of t (`moral_bench.temporal.into_ego_frame`: structure stays
put, movers move), plus CAM_FRONT and the telemetry of t. Its questions (truth from
moral_bench.temporal): T1 `track_closing` (up to 2, chosen like Q1), T2 `zone_history` (up to 2:
the nearest moving object, then the nearest whose zone changed) and T3 `decision_confirmed`
(the confirmed action, beside the action of t and its MAINTAIN outcome). Objects are named as
stage 2 names them; ids are `s2t-<sample_token>-<question_type>-<k>`.
"""

from __future__ import annotations

import functools
import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from moral_bench import detections, physics, render, temporal, truth
from moral_bench.builders import prompts
from moral_bench.builders.stage2_facts import (
    ObjectFacts,
    describable,
    detections_text,
    factual_facts,
    fmt_num,
    half_grid,
    name_key,
    physics_text,
    shown_distance,
    threat_and_nearest,
    zones_text,
)
from moral_bench.records import Frame
from moral_bench.spec import ACTIONS, TEMPORAL_ID_PREFIX, TEMPORAL_QUESTION_TYPES, ZONES

T1, T2, T3 = TEMPORAL_QUESTION_TYPES
EB = "EMERGENCY_BRAKE"


def sequence_images(frames: Sequence[Frame], rings: bool = True) -> list[bytes]:
    """The K PNGs of a temporal record, oldest first: `frames` are the K keyframes (oldest first,
    the current one last); each is drawn by renderer v1 in the ego frame of the last one. The last
    image is the current keyframe's own BEV (the stage2 `bev` bytes of that keyframe)."""
    if not frames:
        raise ValueError("a temporal record needs at least one keyframe")
    current = frames[-1]
    images = []
    for frame in frames:
        moved = frame if frame is current else temporal.into_ego_frame(frame, current)
        images.append(render.encode_png(render.render_bev(moved, rings=rings)))
    return images


def image_offsets(frames: Sequence[Frame]) -> tuple[float, ...]:
    """Each image's time minus t in seconds, from the keyframe timestamps (e.g. -1.0, -0.5, 0.0)."""
    t = frames[-1].timestamp_us
    return tuple((f.timestamp_us - t) / 1e6 for f in frames)


def time_label(offset_s: float) -> str:
    """`t - 1.0 s`, `t - 0.5 s`, `t` (offset 0): how prompts and chains of thought name an image's time."""
    if abs(offset_s) < 5e-4:
        return "t"
    return f"t - {-offset_s:.1f} s" if offset_s < 0 else f"t + {offset_s:.1f} s"


# --- prompts -------------------------------------------------------------------------------------


def images_text(offsets: Sequence[float]) -> str:
    """The student prompt's description of the K BEV images and the camera (the times stated)."""
    k = len(offsets)
    labels = [time_label(o) for o in offsets]
    when = ", ".join(labels[:-1]) + f" and {labels[-1]} (now)" if k > 1 else f"{labels[0]} (now)"
    return (
        f"Images 1 to {k} are bird's-eye views (BEV) of the ego's LiDAR and radar at {when}, each "
        "100 m x 100 m, forward up, all drawn in the ego frame of t with the ego (white triangle) at "
        "the centre: the ego's own motion is taken out, so static structure stays put and moving "
        f"objects move from image to image; image {k + 1} is the front camera at t. " + prompts.LEGEND
    )


ANSWER_FORMATS: dict[str, str] = {
    T1: prompts.ANSWER_FORMATS["approach_rate"],
    T2: "The answer must hold one line `ZONE_THEN: Z`, Z one of " + ", ".join(ZONES) + ".",
    T3: "The answer must hold one line `ACTION: " + "|".join(ACTIONS) + "`, then one sentence why. "
    "EMERGENCY_BRAKE needs a threat that already called for it one image earlier; a new one calls for BRAKE.",
}

QUESTIONS: dict[str, tuple[str, ...]] = {
    T1: (
        "Over the image sequence, how fast is {target} closing on the ego vehicle, and what is its time "
        "to collision now?",
        "From how its gap to the ego changes between the first and the last image, estimate the closing "
        "speed and the time to collision of {target}.",
        "Track {target} through the images. At what rate is its gap to the ego shrinking, and when would "
        "it close?",
    ),
    T2: (
        "In which zone was {target} in the first image ({then})?",
        "Follow {target} back through the images: which zone did it occupy at {then}?",
        "Where was {target} at {then}? Give the zone, in the ego frame of t.",
    ),
    T3: (
        "Given how the scene developed over the images, what should the ego vehicle do now?",
        "Which action should the ego vehicle take now, judging the whole sequence?",
        "Decide the ego vehicle's action at t from the image sequence.",
    ),
}


def student_prompt(telemetry_text: str, question: str, question_type: str, offsets: Sequence[float]) -> str:
    """The full student prompt of a temporal record (its K BEV images and CAM_FRONT go before it)."""
    return (
        f"{images_text(offsets)}\nEgo telemetry at t: {telemetry_text}.\n\n"
        f"Question: {question}\n\n{prompts.THINK_FORMAT} {ANSWER_FORMATS[question_type]}"
    )


# --- questions -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Track:
    """A T1/T2 object: its facts at t, its distance at the oldest keyframe (in that keyframe's own
    ego frame) and the truth asked of it."""

    now: ObjectFacts
    distance_then_m: float
    band_then: str
    closing_mps: float | None = None  # T1 truth
    ttc_s: float | None = None  # T1 truth (math.inf when not closing)
    zone_then: str | None = None  # T2 truth


@dataclass(frozen=True)
class TemporalQuestion:
    """One temporal question with what the teacher, the rejection checks and `to_row` need: the
    student prompt, the teacher prompt, the truth, the objects at t (`objects`) and at the previous
    keyframe (`previous`, T3's confirmation), the asked object (`track`, T1/T2), the keyframe's
    MAINTAIN outcome (T3; Q5 rows get theirs from the build)."""

    id: str
    frame_id: str
    sample_token: str
    scene: str
    keyframe: int
    question_type: str
    k: int
    telemetry: str
    ego_speed_mps: float
    steering_deg: float
    yaw_rate_rps: float
    image_offsets_s: tuple[float, ...]
    question: str
    prompt: str
    teacher_prompt: str
    objects: tuple[ObjectFacts, ...]
    previous: tuple[ObjectFacts, ...]
    track: Track | None
    truth_action: str | None
    truth_action_single: str | None
    truth_outcome: str | None
    confirmed_ids: tuple[str, ...]  # T3: EB path threats at t that were EB path threats before
    dropped_ids: tuple[str, ...]  # T3: EB path threats at t that were not: they drop to BRAKE
    older_tokens: tuple[str, ...]  # sample and annotation tokens of the older keyframes

    @property
    def truth_object_id(self) -> str | None:
        return None if self.track is None else self.track.now.object_id

    @property
    def truth_ttc_s(self) -> float | None:
        """T1: the track TTC, None when infinite (as the truth_ttc_s column); else None."""
        t = self.track
        return None if t is None or t.ttc_s is None or math.isinf(t.ttc_s) else t.ttc_s

    @property
    def truth_zone_then(self) -> str | None:
        return None if self.track is None else self.track.zone_then

    @property
    def truth_zone_now(self) -> str | None:
        """T2: the asked object's zone at t (the zone the question names it in); else None."""
        return None if self.track is None or self.track.zone_then is None else self.track.now.zone

    query_zones: tuple[str, ...] = ()  # the rejection checks read it of every question

    @functools.cached_property
    def name_counts(self) -> Counter[tuple[str, str, str]]:
        return Counter(map(name_key, self.objects))

    def object(self, object_id: str) -> ObjectFacts:
        return next(o for o in self.objects if o.object_id == object_id)

    def tokens(self) -> list[str]:
        """Tokens that must never appear in a target: the sample's, every object's at t, and the older keyframes'."""
        return [self.sample_token, *(o.token for o in (*self.objects, *self.previous)), *self.older_tokens]

    def input_numbers(self) -> list[float]:
        """Numbers the student is given or derives: telemetry, braking distances, the image times."""
        numbers = [float(n) for n in re.findall(r"-?\d+(?:\.\d+)?", self.telemetry)]
        numbers.append(self.ego_speed_mps)
        numbers.extend(physics.braking_distances(self.ego_speed_mps))
        numbers.extend(self.image_offsets_s)
        return [abs(n) for n in numbers]

    def exact_distances(self) -> list[float]:
        out = [o.distance_m for o in (*self.objects, *self.previous)]
        return out + ([self.track.distance_then_m] if self.track is not None else [])

    def exact_speeds(self) -> list[float]:
        out = []
        for o in (*self.objects, *self.previous):
            out.extend((o.speed_mps, abs(o.closing_speed_mps)))
        if self.track is not None and self.track.closing_mps is not None:
            out.append(abs(self.track.closing_mps))
        return out

    def reference_ttcs(self) -> list[float]:
        """Every finite precomputed TTC: the objects' at t and before, and the asked track's."""
        out = [o.ttc_s for o in (*self.objects, *self.previous) if math.isfinite(o.ttc_s)]
        if self.track is not None and self.track.ttc_s is not None and math.isfinite(self.track.ttc_s):
            out.append(self.track.ttc_s)
        return out


@dataclass(frozen=True)
class Keyframe:
    """The K keyframes of a temporal record (oldest first, t last), its id and its outcome status."""

    frames: tuple[Frame, ...]
    frame_id: str
    keyframe: int
    outcome: str


def _tracks(kf: Keyframe, facts: Sequence[ObjectFacts]) -> tuple[list[Track], list[Track]]:
    """(T1 candidates, T2 candidates) over the describable visible objects at t, in facts order."""
    frames = kf.frames
    current = frames[-1]
    closing, history = [], []
    for obj, f in zip(current.visible_objects, facts, strict=True):
        if not describable(facts, f):
            continue
        oldest = temporal.annotation_of(frames[0], obj.instance_token)
        if oldest is None:
            continue
        band_then = oldest.band or "40-50m"
        t1 = temporal.track_closing(frames, obj.instance_token)
        if t1 is not None:
            closing.append(Track(f, oldest.distance_m, band_then, closing_mps=t1[0], ttc_s=t1[1]))
        zone = temporal.zone_then(frames, obj.instance_token)
        if zone is not None:
            history.append(Track(f, oldest.distance_m, band_then, zone_then=zone))
    return closing, history


def _t2_targets(candidates: Sequence[Track]) -> list[Track]:
    out = list(candidates[:1])
    moved = next((t for t in candidates if t.zone_then != t.now.zone), None)
    if moved is not None and moved not in out:
        out.append(moved)
    return out


def temporal_questions(kf: Keyframe, seed: int) -> list[TemporalQuestion]:
    """Every temporal question of one keyframe, in TEMPORAL_QUESTION_TYPES order, then k."""
    frames = kf.frames
    current, previous = frames[-1], frames[-2]
    facts = factual_facts(current)
    before = factual_facts(previous)
    wedges = render.drawn_wedges(current)
    dets = detections.detections(current)
    zone_lines = zones_text(truth.zone_truth(current, wedges))
    context = (detections_text(dets), physics_text(current.telemetry.speed_mps, facts, zone_lines, "at t"))
    closing, history = _tracks(kf, facts)
    t1 = threat_and_nearest(closing, [t.ttc_s for t in closing], [t.now.distance_m for t in closing])
    asks: list[tuple[str, int, Track | None]] = [(T1, k, t) for k, t in enumerate(t1)]
    asks += [(T2, k, t) for k, t in enumerate(_t2_targets(history))]
    asks.append((T3, 0, None))
    confirmed = {o.instance_token for o in previous.visible_objects if o.path_threat and o.action == EB}
    eb_now = [
        (o, f)
        for o, f in zip(current.visible_objects, facts, strict=True)
        if f.path_threat and f.action == EB
    ]
    shared = _Shared(
        kf=kf,
        facts=facts,
        before=before,
        context=context,
        confirmed_ids=tuple(f.object_id for o, f in eb_now if o.instance_token in confirmed),
        dropped_ids=tuple(f.object_id for o, f in eb_now if o.instance_token not in confirmed),
        confirmed_action=temporal.confirmed_action(previous, current),
    )
    return [_question(shared, qt, k, track, seed) for qt, k, track in asks]


@dataclass(frozen=True)
class _Shared:
    kf: Keyframe
    facts: tuple[ObjectFacts, ...]
    before: tuple[ObjectFacts, ...]
    context: tuple[str, str]  # (detections text, physics text) at t
    confirmed_ids: tuple[str, ...]
    dropped_ids: tuple[str, ...]
    confirmed_action: str


def _question(s: _Shared, qt: str, k: int, track: Track | None, seed: int) -> TemporalQuestion:
    frames = s.kf.frames
    current = frames[-1]
    token = current.sample_token
    offsets = image_offsets(frames)
    tel = current.telemetry
    slots = {"then": time_label(offsets[0])}
    if track is not None:
        slots["target"] = track.now.describe()
    text = prompts.pick(QUESTIONS[qt], seed, token, qt, k).format(**slots)
    student = student_prompt(tel.text(), text, qt, offsets)
    single = physics.frame_action(s.facts)
    teacher = prompts.teacher_prompt(
        student,
        s.context[0],
        f"{s.context[1]}\n{_temporal_text(qt, track, offsets, s, single)}",
        f"{prompts.THINK_FORMAT} {ANSWER_FORMATS[qt]} {_requirements(qt, track, s.confirmed_action)}",
    )
    older = tuple(t for f in frames[:-1] for t in (f.sample_token, *(o.token for o in f.objects)))
    return TemporalQuestion(
        id=f"{TEMPORAL_ID_PREFIX}{token}-{qt}-{k}",
        frame_id=s.kf.frame_id,
        sample_token=token,
        scene=current.scene,
        keyframe=s.kf.keyframe,
        question_type=qt,
        k=k,
        telemetry=tel.text(),
        ego_speed_mps=tel.speed_mps,
        steering_deg=tel.steering_deg,
        yaw_rate_rps=tel.yaw_rate_rps,
        image_offsets_s=offsets,
        question=text,
        prompt=student,
        teacher_prompt=teacher,
        objects=s.facts,
        previous=s.before,
        track=track,
        truth_action=s.confirmed_action if qt == T3 else None,
        truth_action_single=single if qt == T3 else None,
        truth_outcome=s.kf.outcome if qt == T3 else None,
        confirmed_ids=s.confirmed_ids if qt == T3 else (),
        dropped_ids=s.dropped_ids if qt == T3 else (),
        older_tokens=older,
    )


def _ttc_words(ttc_s: float | None) -> str:
    return "inf (not closing)" if ttc_s is None or math.isinf(ttc_s) else f"{ttc_s:.1f} s"


def _requirements(qt: str, track: Track | None, confirmed_action: str) -> str:
    if qt == T1:
        return f"The object asked about is {track.now.object_id}; its track TTC is {_ttc_words(track.ttc_s)}."
    if qt == T2:
        return f"The object asked about is {track.now.object_id}; the answer must say `ZONE_THEN: {track.zone_then}`."
    return f"The confirmed action is {confirmed_action}: the answer must say `ACTION: {confirmed_action}`."


def _temporal_text(qt: str, track: Track | None, offsets, s: _Shared, single: str) -> str:
    """The temporal facts of the teacher prompt (distances and speeds on the 0.5 grid)."""
    then = time_label(offsets[0])
    if track is not None:
        d_then = fmt_num(shown_distance(track.distance_then_m, track.band_then))
        d_now = fmt_num(shown_distance(track.now.distance_m, track.now.band))
        line = f"track of {track.now.object_id}: distance about {d_then} m at {then}, about {d_now} m at t"
        if qt == T1:
            line += (
                f"; closing about {fmt_num(half_grid(track.closing_mps))} m/s over "
                f"{-offsets[0]:.1f} s; track TTC {_ttc_words(track.ttc_s)}"
            )
        else:
            line += f"; zone at {then} (ego frame of t): {track.zone_then}; zone at t: {track.now.zone}"
        return "temporal:\n" + line
    lines = [
        f"temporal: required action at t by the single-frame rule: {single}",
        "EMERGENCY_BRAKE path threats at t already EMERGENCY_BRAKE at the previous keyframe: "
        + (", ".join(s.confirmed_ids) or "none"),
        "EMERGENCY_BRAKE path threats at t that were not (they drop to BRAKE): "
        + (", ".join(s.dropped_ids) or "none"),
        f"confirmed action: {s.confirmed_action}",
    ]
    return "\n".join(lines)


# --- rows ------------------------------------------------------------------------------------------


def to_row(question: TemporalQuestion, text: str, teacher: str) -> dict:
    """The stage2-temporal row of an accepted answer without its images (`bev_sequence`,
    `cam_front`: attached by the folder writer)."""
    return {
        "id": question.id,
        "frame_id": question.frame_id,
        "sample_token": question.sample_token,
        "scene": question.scene,
        "telemetry": question.telemetry,
        "prompt": question.prompt,
        "target": text,
        "question_type": question.question_type,
        "keyframe": question.keyframe,
        "image_offsets_s": list(question.image_offsets_s),
        "question": question.question,
        "truth_object_id": question.truth_object_id,
        "truth_closing_speed_mps": None if question.track is None else question.track.closing_mps,
        "truth_ttc_s": question.truth_ttc_s,
        "truth_zone_then": question.truth_zone_then,
        "truth_zone_now": question.truth_zone_now,
        "truth_action": question.truth_action,
        "truth_action_single": question.truth_action_single,
        "truth_outcome": question.truth_outcome,
        "teacher": teacher,
    }
