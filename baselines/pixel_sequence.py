"""The pixel reader on stage2-temporal records (SPEC section 14): answers from the K images alone.

The solvability check of the temporal truth: the K bird's-eye views are drawn in the ego frame of
t (ego motion compensated: structure stays put, movers move), so an object's displacement between
the images is its own motion, readable from pixels. Every image is read as a single-frame BEV
(baselines/pixel_reading.py), then:

- Track: the object the question names is found at t (`named_object`); going back one image at a
  time, its cluster there is the seen object nearest to where it is expected, its position now
  (the first step) or there moved on at its last step's velocity (constant velocity, later steps),
  within the `ReaderConfig` gates (`track_gate_mps` times the time gap, then `track_predict_gate_m`).
- The ego's past positions in the ego frame of t come from the telemetry of t alone: speed v and
  yaw rate w held constant backwards, x = v sin(w tau) / w, y = v (1 - cos(w tau)) / w (straight
  when |w| < 1e-3 rad/s), tau the image's offset (image_offsets_s, negative).
- T1 track_closing: d(tau) = the distance of the object's cluster (its nearest point pixel) from the
  ego's position at tau; closing = (d(oldest) - d(t)) / (the time gap), TTC = d(t) / closing when
  closing > 0.1 m/s, else inf. With no cluster in the oldest image, the single-frame reading of t.
- T2 zone_history: the zone of the cluster's centroid in the oldest image (box-centre bearing in
  the ego frame of t, as the truth); the zone at t when it cannot be tracked.
- T3 decision_confirmed: the single-frame action read at t; EMERGENCY_BRAKE stays only when the
  object that decides it was, at the preceding image, closing on the ego's position there with a
  TTC under the EMERGENCY_BRAKE threshold (closing from the two images before t), else BRAKE.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from moral_bench import grammar, physics
from moral_bench.baselines.pixel_reading import (
    DEFAULT_CONFIG,
    ReaderConfig,
    SeenObject,
    _instruction,
    ego_speed_of,
    frame_action,
    named_object,
    read_png,
    telemetry_value,
)
from moral_bench.errors import BadInput
from moral_bench.spec import ACTIONS, MIN_CLOSING_SPEED_MPS, STRAIGHT_YAW_RATE_RPS, TTC_THRESHOLDS_S

EMERGENCY_TTC_S = dict(TTC_THRESHOLDS_S)[ACTIONS[-1]]

_THINK = {
    "CONDITIONS": "Read from the {k} bird's-eye-view images only, all drawn in the ego frame of now; ego "
    "speed {speed:.1f} m/s and yaw rate {yaw:.2f} rad/s from the telemetry.",
    "OBSERVE_BEV": "The object was tracked through {tracked} of {k} images by its cluster's displacement.",
    "PHYSICS_WORK": "Distances are taken from where the ego was at each image's time; closing speed is "
    "the change of distance over the time gap, TTC the distance now over the closing speed.",
    "SECOND_CHECK": "Static structure stays put between the images; only the tracked cluster moved.",
    "UNCERTAINTY": "Positions are read to a pixel (0.11 m); the ego's past path assumes constant speed "
    "and yaw rate.",
}


def ego_position(tau_s: float, speed_mps: float, yaw_rate_rps: float) -> tuple[float, float]:
    """The ego's position at time tau (s, negative = past) in its ego frame at 0, at constant speed
    and yaw rate."""
    if abs(yaw_rate_rps) < STRAIGHT_YAW_RATE_RPS:
        return speed_mps * tau_s, 0.0
    angle = yaw_rate_rps * tau_s
    return speed_mps * math.sin(angle) / yaw_rate_rps, speed_mps * (1.0 - math.cos(angle)) / yaw_rate_rps


def distance_from(obj: SeenObject, origin: tuple[float, float]) -> float:
    """2-D distance from `origin` to the nearest of the object's point pixels."""
    near = obj.near if obj.near is not None else np.array([[obj.x, obj.y]])
    return float(np.min(np.hypot(near[:, 0] - origin[0], near[:, 1] - origin[1])))


def track(
    images: Sequence[Sequence[SeenObject]], offsets: Sequence[float], target: SeenObject,
    config: ReaderConfig = DEFAULT_CONFIG,
) -> list[SeenObject | None]:  # fmt: skip
    """The target's cluster in each image, oldest first (the last is the target itself); None from
    the first image back where it is not found."""
    path: list[SeenObject | None] = [None] * len(images)
    path[-1] = target
    back: tuple[float, float] | None = None  # displacement per second going back (constant velocity)
    for i in range(len(images) - 2, -1, -1):
        here = path[i + 1]
        gap = offsets[i + 1] - offsets[i]
        if back is None:
            expected, gate = (here.x, here.y), config.track_gate_mps * abs(gap)
        else:
            expected, gate = (here.x + back[0] * gap, here.y + back[1] * gap), config.track_predict_gate_m
        candidates = sorted(
            images[i], key=lambda o: (o.cls != here.cls, math.hypot(o.x - expected[0], o.y - expected[1]))
        )
        found = next(
            (o for o in candidates if math.hypot(o.x - expected[0], o.y - expected[1]) <= gate), None
        )
        path[i] = found
        if found is None:
            break
        back = ((found.x - here.x) / gap, (found.y - here.y) / gap)
    return path


def closing(
    first: SeenObject, last: SeenObject, taus: tuple[float, float], speed: float, yaw_rate: float
) -> tuple[float, float]:
    """(closing speed, TTC) from the object's distance to the ego at two image times (T1's rule)."""
    d_first = distance_from(first, ego_position(taus[0], speed, yaw_rate))
    d_last = (
        last.distance_m if taus[1] == 0.0 else distance_from(last, ego_position(taus[1], speed, yaw_rate))
    )
    rate = (d_first - d_last) / (taus[1] - taus[0])
    return rate, d_last / rate if rate > MIN_CLOSING_SPEED_MPS else math.inf


def answer_temporal(
    prompt: str, telemetry: str, bevs: Sequence[bytes], offsets: Sequence[float],
    config: ReaderConfig = DEFAULT_CONFIG,
) -> str:  # fmt: skip
    """A stage2-temporal answer (think/answer format); the question type is told by the prompt's
    answer-format line: `CLOSING_SPEED` (T1), `ZONE_THEN` (T2), else the action (T3)."""
    if len(bevs) != len(offsets) or len(bevs) < 2:
        raise BadInput(f"pixel-reader: {len(bevs)} images for {len(offsets)} image times")
    speed, yaw = ego_speed_of(telemetry), telemetry_value(telemetry, "yaw_rate", "rad/s")
    images = [read_png(b, speed, config) for b in bevs]
    text = _instruction(prompt)
    target = named_object(text, images[-1])
    path = track(images, offsets, target, config) if target is not None else [None] * len(images)
    if "CLOSING_SPEED" in text:
        answer = _track_closing(path, offsets, speed, yaw)
    elif "ZONE_THEN" in text:
        seen = next((o for o in path if o is not None), None)
        answer = grammar.zone_then(seen.zone if seen is not None else "F")
    else:
        answer = grammar.action(_confirmed_action(images, offsets, speed, yaw, config))
    tracked = sum(o is not None for o in path)
    think = {k: v.format(k=len(bevs), speed=speed, yaw=yaw, tracked=tracked) for k, v in _THINK.items()}
    return grammar.think_answer(think, answer)


def _track_closing(path: list[SeenObject | None], offsets: Sequence[float], speed: float, yaw: float) -> str:
    if path[-1] is None:
        return grammar.approach(0.0, math.inf)
    if path[0] is None:  # not tracked back: the single-frame reading of t
        t = path[-1].threat(speed)
        return grammar.approach(t.closing_speed_mps, t.ttc_s)
    rate, ttc = closing(path[0], path[-1], (offsets[0], offsets[-1]), speed, yaw)
    return grammar.approach(rate, ttc)


def _confirmed_action(
    images: list, offsets: Sequence[float], speed: float, yaw: float, config: ReaderConfig
) -> str:
    now = list(images[-1])
    action = frame_action(now, speed)
    if action != ACTIONS[-1]:
        return action
    for obj in now:  # the EMERGENCY_BRAKE path threats at t: was one of them one at the image before?
        threat = obj.threat(speed)
        if not threat.path_threat or physics.action_for_ttc(threat.ttc_s) != ACTIONS[-1]:
            continue
        path = track(images, offsets, obj, config)
        if len(path) >= 3 and path[-3] is not None and path[-2] is not None:
            _, ttc = closing(path[-3], path[-2], (offsets[-3], offsets[-2]), speed, yaw)
            if ttc < EMERGENCY_TTC_S:
                return ACTIONS[-1]
    return ACTIONS[-2]
