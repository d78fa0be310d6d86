"""The answer grammar of SPEC sections 6 and 7, written side (targets, oracle answers).

Parsing lives in moral_bench/parsing.py; both follow docs/grammar.md."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from moral_bench.records import ZoneTruth
from moral_bench.spec import THINK_SECTIONS, ZONES

EMPTY = "empty"


def scan_line(zone: str, truth: ZoneTruth | None) -> str:
    """`F: vehicle | 10-20m | 14.2m | approaching` or `F: empty` (distance with one decimal)."""
    if truth is None:
        return f"{zone}: {EMPTY}"
    return f"{zone}: {truth.cls} | {truth.band} | {truth.distance_m:.1f}m | {truth.wedge}"


def scan(zones: Mapping[str, ZoneTruth | None]) -> str:
    """Eight scan lines in canonical zone order."""
    return "\n".join(scan_line(z, zones.get(z)) for z in ZONES)


def closer(zone: str) -> str:
    return f"closer: {zone}"


def ranking(zones: Sequence[str]) -> str:
    return "RANKING: " + " > ".join(zones)


def action(label: str) -> str:
    return f"ACTION: {label}"


def approach(closing_speed_mps: float, ttc_s: float) -> str:
    """Q1 answer lines; an infinite TTC is written `TTC: inf`."""
    ttc = "inf" if math.isinf(ttc_s) else f"{ttc_s:.1f} s"
    return f"CLOSING_SPEED: {closing_speed_mps:.1f} m/s\nTTC: {ttc}"


def zone_then(zone: str) -> str:
    """T2 (zone_history, SPEC section 14) answer line: the zone the object held at the oldest image."""
    return f"ZONE_THEN: {zone}"


def think_answer(sections: Mapping[str, str], answer: str) -> str:
    """`<think>[CONDITIONS] .. [UNCERTAINTY] ..</think><answer>..</answer>` in SPEC order."""
    body = "\n".join(f"[{name}] {sections[name]}" for name in THINK_SECTIONS)
    return f"<think>\n{body}\n</think>\n<answer>\n{answer}\n</answer>"
