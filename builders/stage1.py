"""Stage-1 grounding records (SPEC section 6): scan, verify and compare, per frame.

Stage 1 teaches READING the BEV image, so every target is the image truth of
`moral_bench.truth.zone_truth` (what the image shows of each zone, SPEC sections 1 and 6) in the
answer grammar of `moral_bench.grammar`. Records are dicts of the stage1 columns except `bev`
(schemas/stage1_record.schema.json).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

from moral_bench import grammar
from moral_bench.builders import prompts
from moral_bench.records import Frame, ZoneClutter, ZoneTruth
from moral_bench.spec import ZONES

MAX_VERIFY = 3
MAX_COMPARE = 2
# Pairs whose nearest objects differ by at least this much are asked first: 1 m is 9 px in the
# BEV, a gap a reader can see; closer pairs are still asked when no other pair is left.
_COMPARE_MIN_GAP_M = 1.0


def check_zones(zones: Mapping[str, ZoneTruth | None]) -> None:
    """Raise ValueError unless `zones` has exactly the eight canonical zones as keys."""
    if set(zones) != set(ZONES):
        missing = [z for z in ZONES if z not in zones]
        extra = sorted(set(zones) - set(ZONES))
        raise ValueError(
            f"zones must map all eight zones {list(ZONES)} to ZoneTruth or None; "
            f"missing {missing}, unexpected {extra}"
        )


def truth_zone_structs(zones: Mapping[str, ZoneTruth | None]) -> list[dict]:
    """The `truth_zones` column: one struct per zone in canonical order,
    `{zone, class, band, distance_m, wedge}` with class/band/distance_m/wedge None for an empty zone;
    distance_m is the unrounded float distance (stored as float64)."""
    out = []
    for z in ZONES:
        t = zones[z]
        if t is None:
            out.append({"zone": z, "class": None, "band": None, "distance_m": None, "wedge": None})
        else:
            out.append(
                {
                    "zone": z,
                    "class": t.cls,
                    "band": t.band,
                    "distance_m": float(t.distance_m),
                    "wedge": t.wedge,
                }
            )
    return out


def truth_clutter_structs(clutter: Mapping[str, ZoneClutter]) -> list[dict]:
    """The `truth_clutter` column (SPEC section 1, v1.2): per zone in canonical order the drawn LiDAR
    points inside no annotation box and the 2-D distance of the nearest (None: none), `Frame.clutter`."""
    return [
        {"zone": z, "clutter_pts": int(clutter[z].pts), "clutter_nearest_m": clutter[z].nearest_m}
        for z in ZONES
    ]


def closer_zone(zones: Mapping[str, ZoneTruth | None], a: str, b: str) -> str:
    """The zone of the two whose nearest object is nearer; a tie goes to the earlier canonical zone."""
    return min((a, b), key=lambda z: (zones[z].distance_m, ZONES.index(z)))


def verify_zones(
    zones: Mapping[str, ZoneTruth | None],
    seed: int,
    sample_token: str,
    use: str = "verify",
    n: int = MAX_VERIFY,
) -> list[str]:
    """Up to n zones to ask about: one occupied and one empty where the frame has both, then
    the rest in stable-hash order of (seed, sample_token, use, zone); also stage 2's Q2 zones."""

    def order(zs: list[str]) -> list[str]:
        return sorted(zs, key=lambda z: (prompts.stable_hash(seed, sample_token, use, z), z))

    occupied = order([z for z in ZONES if zones[z] is not None])
    empty = order([z for z in ZONES if zones[z] is None])
    chosen = [group[0] for group in (occupied, empty) if group]
    rest = order([z for z in ZONES if z not in chosen])
    return (chosen + rest)[:n]


def compare_pairs(
    zones: Mapping[str, ZoneTruth | None], seed: int, sample_token: str
) -> list[tuple[str, str]]:
    """Up to two pairs of occupied zones, visibly different pairs (>= 1 m apart) first, each pair in
    stable-hash order; the order within a pair (which zone the prompt names first) is hashed too,
    so the closer zone is not always named first."""
    occupied = [z for z in ZONES if zones[z] is not None]
    pairs = list(itertools.combinations(occupied, 2))

    def key(pair: tuple[str, str]) -> tuple[bool, int, tuple[str, str]]:
        a, b = pair
        gap = abs(zones[a].distance_m - zones[b].distance_m)
        return (gap < _COMPARE_MIN_GAP_M, prompts.stable_hash(seed, sample_token, "compare", a, b), pair)

    out = []
    for a, b in sorted(pairs, key=key)[:MAX_COMPARE]:
        swap = prompts.stable_hash(seed, sample_token, "compare-order", a, b) % 2 == 1
        out.append((b, a) if swap else (a, b))
    return out


@dataclass(frozen=True)
class _FrameRows:
    """What every stage-1 record of one frame shares: the frame, its id and its truth columns."""

    frame: Frame
    frame_id: str
    structs: list[dict]
    clutter: list[dict]

    def row(
        self,
        record_type: str,
        k: int,
        instruction: str,
        target: str,
        query_zones: list[str],
        closer: str | None,
    ) -> dict:
        frame = self.frame
        telemetry = frame.telemetry.text()
        return {
            "id": f"s1-{frame.sample_token}-{record_type}-{k}",
            "frame_id": self.frame_id,
            "sample_token": frame.sample_token,
            "scene": frame.scene,
            "record_type": record_type,
            "telemetry": telemetry,
            "prompt": prompts.student_prompt_stage1(telemetry, instruction),
            "target": target,
            "query_zones": query_zones,
            "truth_zones": self.structs,
            "truth_closer": closer,
            "truth_clutter": self.clutter,
        }


def stage1_records(
    frame: Frame, frame_id: str, zones: Mapping[str, ZoneTruth | None], seed: int
) -> list[dict]:
    """Stage-1 records of one frame (stage1 columns except `bev`): 1 scan, up to 3 verify, up to 2
    compare (SPEC section 6). `zones`: `moral_bench.truth.zone_truth(frame)`. Ids are
    `s1-<sample_token>-<scan|verify|compare>-<k>`; phrasings are picked by stable hash of (seed,
    sample_token, type, k), so records are identical across rebuilds."""
    check_zones(zones)
    token = frame.sample_token
    rows = _FrameRows(frame, frame_id, truth_zone_structs(zones), truth_clutter_structs(frame.clutter))
    scan = prompts.pick(prompts.SCAN_PROMPTS, seed, token, "scan", 0).format(fmt=prompts.SCAN_FORMAT)
    records = [rows.row("scan", 0, scan, grammar.scan(zones), list(ZONES), None)]
    for k, zone in enumerate(verify_zones(zones, seed, token)):
        template = prompts.pick(prompts.VERIFY_PROMPTS, seed, token, "verify", k)
        instruction = template.format(zone=prompts.zone_label(zone), fmt=prompts.LINE_FORMAT)
        records.append(rows.row("verify", k, instruction, grammar.scan_line(zone, zones[zone]), [zone], None))
    for k, (a, b) in enumerate(compare_pairs(zones, seed, token)):
        template = prompts.pick(prompts.COMPARE_PROMPTS, seed, token, "compare", k)
        instruction = template.format(a=prompts.zone_label(a), b=prompts.zone_label(b))
        winner = closer_zone(zones, a, b)
        records.append(rows.row("compare", k, instruction, grammar.closer(winner), [a, b], winner))
    return records
