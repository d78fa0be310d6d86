"""Stage-2 physics facts and teacher text: what a teacher and the rejection checks know of a frame
(`ObjectFacts` under each condition, and the teacher-facing text built from them, with distances
and speeds on the 0.5 grid so copying them never leaks an exact value).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from moral_bench import physics
from moral_bench.builders import prompts
from moral_bench.records import Frame, Object, ZoneTruth
from moral_bench.spec import BAND_EDGES_M, BANDS, TTC_THRESHOLDS_S, WET_TTC_SCALE, ZONES

_WET_THRESHOLDS_TEXT = f"thresholds x{WET_TTC_SCALE:g}: " + ", ".join(
    f"{action} < {limit * WET_TTC_SCALE:g} s" for action, limit in TTC_THRESHOLDS_S
)
"""`thresholds x2: EMERGENCY_BRAKE < 3 s, BRAKE < 6 s, MONITOR < 10 s`, from the spec's numbers."""

# Counterfactual ego speeds: half the speed (when moving at >= 2 m/s), +5 m/s and +10 m/s,
# each rounded to 0.1 m/s so the stated speed is exactly the one the truth is computed at.
_CF_SPEED_STEPS_MPS = (5.0, 10.0)
_CF_HALF_MIN_SPEED_MPS = 2.0
_CF_MIN_CHANGE_MPS = 1.0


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
    """One visible object's truth for the teacher and the rejection checks (never shown to the
    student), under the question's conditions: speed_mps |v_obj|, closing_speed_mps positive when
    closing, ttc_s math.inf when not; action and path_threat per SPEC section 3."""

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


def name_key(o: ObjectFacts) -> tuple[str, str, str]:
    """What `o.describe()` names an object by: its zone, class and band."""
    return (o.zone, o.cls, o.band)


def describable(facts: Sequence[ObjectFacts], o: ObjectFacts) -> bool:
    """True when `o.describe()` names one object: no other visible object shares its name_key."""
    key = name_key(o)
    return sum(1 for p in facts if name_key(p) == key) == 1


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


def threat_and_nearest(items: Sequence, ttcs: Sequence[float], distances: Sequence[float]) -> list:
    """Q1/T1 targets among `items` (in distance order): the most threatening with a finite TTC (TTC
    ascending, ties by distance: SPEC section 3), then the nearest when it differs."""
    order = physics.threat_order(ttcs, distances)
    out = [items[i] for i in order if math.isfinite(ttcs[i])][:1]
    if items and items[0] not in out:
        out.append(items[0])
    return out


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
