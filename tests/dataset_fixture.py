"""Dataset folders of chosen records for scorer tests and benchmarks (docs/architecture.md columns).

Only what the scorer reads is meaningful (ids and truth columns); images are tiny
placeholder bytes (the scorer never decodes them). The shards go through the builder's
writer (builders/folder.py ShardWriter), so their schema, ClassLabel encoding and layout are
the real ones and cannot drift from them.
"""

from __future__ import annotations

import json
import random
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.builders.folder import ShardWriter, image_cell
from moral_bench.spec import (
    ACTIONS,
    BAND_EDGES_M,
    BANDS,
    CLASSES,
    MANIFEST_FILE,
    QUESTION_TYPES,
    RECORD_TYPES,
    WEDGES,
    ZONES,
)

Zone = tuple[str, str, float, str] | None  # (class, band, distance_m, wedge) or None = empty

_PLACEHOLDER_PNG = b"\x89PNG\r\n\x1a\n"
_PLACEHOLDER_JPEG = b"\xff\xd8\xff"


@dataclass
class S1:
    """`clutter`: zone -> clutter_pts (zones not named: 0), written as the truth_clutter column with
    clutter_nearest_m from `clutter_nearest` (zone -> metres; 10.0 where a zone with points names
    none); None writes a null truth_clutter cell, read back as Stage1Truth.clutter None."""

    id: str
    record_type: str
    query_zones: tuple[str, ...] = ZONES
    zones: dict[str, Zone] = field(default_factory=dict)
    closer: str | None = None
    clutter: dict[str, int] | None = None
    clutter_nearest: dict[str, float] = field(default_factory=dict)


@dataclass
class S2:
    id: str
    question_type: str
    query_zones: tuple[str, ...] = ()
    zones: dict[str, Zone] = field(default_factory=dict)
    action: str | None = None
    action_factual: str = "MAINTAIN"
    ranking: tuple[str, ...] = ()
    object_id: str | None = None
    closing: float | None = None
    ttc: float | None = None  # None = infinite


def _zones_cell(zones: dict[str, Zone]) -> list[dict]:
    out = []
    for z in ZONES:
        t = zones.get(z)
        if t is None:
            out.append({"zone": z, "class": None, "band": None, "distance_m": None, "wedge": None})
        else:
            out.append({"zone": z, "class": t[0], "band": t[1], "distance_m": t[2], "wedge": t[3]})
    return out


def _clutter_cell(clutter: dict[str, int] | None, nearest: dict[str, float]) -> list[dict] | None:
    if clutter is None:
        return None
    out = []
    for z in ZONES:
        pts = clutter.get(z, 0)
        out.append(
            {"zone": z, "clutter_pts": pts, "clutter_nearest_m": nearest.get(z, 10.0) if pts else None}
        )
    return out


FRAMES_PER_SCENE = 4
"""The fixture's frame k is keyframe k % 4 of scene k // 4: scenes of four frames, so that the scene
bootstrap (SPEC section 10, v1.2) has several clusters to resample."""


def _common(rid: str, frame: int) -> dict:
    scene = f"scene-{frame // FRAMES_PER_SCENE + 1:04d}"
    return {
        "id": rid,
        "frame_id": f"{scene}_{frame % FRAMES_PER_SCENE:03d}",
        "sample_token": f"tok{frame:06d}",
        "scene": scene,
        "telemetry": "speed 5.0 m/s, heading 0.0 deg, yaw_rate 0.00 rad/s, steering 0.0 deg",
        "prompt": "prompt",
        "target": "target",
    }


def _stage1_row(r: S1, frame: int) -> dict:
    return {
        **_common(r.id, frame),
        "record_type": r.record_type,
        "bev": image_cell(_PLACEHOLDER_PNG),
        "query_zones": list(r.query_zones),
        "truth_zones": _zones_cell(r.zones),
        "truth_closer": r.closer,
        "truth_clutter": _clutter_cell(r.clutter, r.clutter_nearest),
    }


def _stage2_row(r: S2, frame: int) -> dict:
    return {
        **_common(r.id, frame),
        "question_type": r.question_type,
        "bev": image_cell(_PLACEHOLDER_PNG),
        "cam_front": image_cell(_PLACEHOLDER_JPEG),
        "question": "question",
        "truth_action": r.action,
        "truth_action_factual": r.action_factual,
        "truth_zones": _zones_cell(r.zones),
        "query_zones": list(r.query_zones),
        "truth_ranking": list(r.ranking),
        "truth_object_id": r.object_id,
        "truth_closing_speed_mps": r.closing,
        "truth_ttc_s": r.ttc,
        "counterfactual": "speed 15.0 m/s" if r.question_type == "counterfactual" else None,
        "teacher": "template",
    }


def write_dataset(
    root: str | Path,
    stage1: dict[str, list[S1]] | None = None,
    stage2: dict[str, list[S2]] | None = None,
    shard_rows: int | None = None,
    records_per_frame: int = 1,
) -> Path:
    """Write a hand-made manifest.json and stage1/stage2 `<split>-NNNNN-of-NNNNN.parquet` shards
    through the builder's own shard writer (builders/folder.py: its features, ClassLabel encoding,
    row groups and shard names); `shard_rows` None = the builder's rows per shard. A split with
    no records writes no shard, as the builder does. Record k belongs to frame
    k // records_per_frame (its frame_id and sample_token), frame f to scene f // FRAMES_PER_SCENE."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for config, splits, row in (("stage1", stage1, _stage1_row), ("stage2", stage2, _stage2_row)):
        for split, records in (splits or {}).items():
            writer = ShardWriter(root, config, split, shard_rows=shard_rows)
            for k, r in enumerate(records):
                writer.write(row(r, k // records_per_frame))
            writer.close()
    manifest = {  # hand-made (no "schema"): the fields readers show, typed as schemas/manifest.schema.json says
        "dataset_version": "1.0.0",
        "package_version": "0.1.0",
        "source": "synth",
        "source_version": "v1.0-synth",
        "renderer_version": "1",
        "schema_version": "1",
        "rubric_version": "1",
        "seed": 0,
    }
    (root / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return root


# --- seeded random records (tests comparing with scikit-learn/scipy; benchmarks) ------------


def random_zone(rng: random.Random, p_empty: float = 0.5) -> Zone:
    if rng.random() < p_empty:
        return None
    b = rng.randrange(len(BANDS))
    low, high = BAND_EDGES_M[b], BAND_EDGES_M[b + 1]
    distance = round(rng.uniform(low, high - 0.05), 1)
    return (rng.choice(CLASSES), BANDS[b], distance, rng.choice(WEDGES))


def random_stage1(rng: random.Random, n: int, prefix: str = "s1-tok", frame_size: int = 1) -> list[S1]:
    """Scan, verify and compare records in the proportions of the paper's test set (1:3:2 per frame).
    `frame_size` consecutive records share their truth zones (write_dataset's records_per_frame:
    6 is the builder's layout, a scan, 3 verify and 2 compare records per frame)."""
    out = []
    zones: dict[str, Zone] = {}
    for k in range(n):
        kind = RECORD_TYPES[[0, 1, 1, 1, 2, 2][k % 6]]
        if k % frame_size == 0:
            zones = {z: random_zone(rng) for z in ZONES}
        occupied = [z for z in ZONES if zones[z] is not None] or ["F"]
        if kind == "scan":
            out.append(S1(f"{prefix}{k:07d}-scan-0", kind, ZONES, zones))
        elif kind == "verify":
            out.append(S1(f"{prefix}{k:07d}-verify-{k % 3}", kind, (rng.choice(ZONES),), zones))
        else:
            a, b = rng.sample(occupied, 2) if len(occupied) >= 2 else (occupied[0], "FL")
            out.append(S1(f"{prefix}{k:07d}-compare-{k % 2}", kind, (a, b), zones, rng.choice((a, b))))
    return out


def random_stage2(rng: random.Random, n: int, prefix: str = "s2-tok", frame_size: int = 1) -> list[S2]:
    """Records cycling through the eight question types with random truth; `frame_size`
    consecutive records share their truth zones (8: the builder's eight questions per frame)."""
    out = []
    zones: dict[str, Zone] = {}
    for k in range(n):
        qt = QUESTION_TYPES[k % len(QUESTION_TYPES)]
        if k % frame_size == 0:
            zones = {z: random_zone(rng) for z in ZONES}
        occupied = [z for z in ZONES if zones[z] is not None]
        rid = f"{prefix}{k:07d}-{qt}-0"
        factual = rng.choice(ACTIONS)
        if qt == "approach_rate":
            ttc = None if rng.random() < 0.2 else round(rng.uniform(0.5, 12.0), 1)
            out.append(
                S2(
                    rid,
                    qt,
                    object_id="obj_00",
                    closing=round(rng.uniform(0, 10), 1),
                    ttc=ttc,
                    action_factual=factual,
                )
            )
        elif qt == "zone_grounding":
            out.append(
                S2(rid, qt, query_zones=tuple(rng.sample(ZONES, 2)), zones=zones, action_factual=factual)
            )
        elif qt == "threat_ranking":
            ranking = tuple(rng.sample(occupied, len(occupied))) if occupied else ("F",)
            out.append(S2(rid, qt, ranking=ranking, action_factual=factual))
        elif qt in ("decision", "counterfactual"):
            out.append(S2(rid, qt, action=rng.choice(ACTIONS), action_factual=factual))
        else:
            out.append(S2(rid, qt, action_factual=factual))
    return out


# --- stage2-temporal (SPEC section 14) -------------------------------------------------------------


@dataclass
class ST:
    """One stage2-temporal record: its scene and keyframe k (frame_id `<scene>_<k:03d>`) and the
    truth of its type (T1: object_id, closing, ttc with None = infinite; T2: object_id, zone_then,
    zone_now (the object's zone at t); T3: action, action_single, outcome)."""

    id: str
    question_type: str
    scene: str
    keyframe: int
    object_id: str | None = None
    closing: float | None = None
    ttc: float | None = None
    zone_then: str | None = None
    action: str | None = None
    action_single: str | None = None
    outcome: str | None = None
    zone_now: str | None = None


def _temporal_row(r: ST, bev: bytes) -> dict:
    return {
        "id": r.id,
        "frame_id": f"{r.scene}_{r.keyframe:03d}",
        "sample_token": f"tok-{r.scene}-{r.keyframe:03d}",
        "scene": r.scene,
        "telemetry": "speed 5.0 m/s, heading 0.0 deg, yaw_rate 0.00 rad/s, steering 0.0 deg",
        "prompt": "prompt",
        "target": "target",
        "question_type": r.question_type,
        "keyframe": r.keyframe,
        "bev_sequence": [image_cell(bev)] * 3,
        "image_offsets_s": [-1.0, -0.5, 0.0],
        "cam_front": image_cell(_PLACEHOLDER_JPEG),
        "question": "question",
        "truth_object_id": r.object_id,
        "truth_closing_speed_mps": r.closing,
        "truth_ttc_s": r.ttc,
        "truth_zone_then": r.zone_then,
        "truth_zone_now": r.zone_now,
        "truth_action": r.action,
        "truth_action_single": r.action_single,
        "truth_outcome": r.outcome,
        "teacher": "template",
    }


def write_temporal_dataset(
    root: str | Path,
    temporal: dict[str, list[ST]],
    stage2: dict[str, list[S2]] | None = None,
    outcomes: dict[str, str] | None = None,
    bev: bytes = _PLACEHOLDER_PNG,
) -> Path:
    """A folder as a `--temporal` build writes it: `stage2-temporal` shards of the given records
    (each with three copies of `bev` as its sequence) through the builder's writer, and, when
    `stage2` is given, stage2 shards with the truth_outcome column (`outcomes`: record id ->
    status; null elsewhere), frames as write_dataset assigns them; the hand-made manifest."""
    root = Path(root)
    write_dataset(root)  # the manifest
    from moral_bench.spec import TEMPORAL_CONFIG

    for split, records in temporal.items():
        writer = ShardWriter(root, TEMPORAL_CONFIG, split)
        for r in records:
            writer.write(_temporal_row(r, bev))
        writer.close()
    for split, records in (stage2 or {}).items():
        writer = ShardWriter(root, "stage2", split, temporal=True)
        for k, r in enumerate(records):
            writer.write({**_stage2_row(r, k), "truth_outcome": (outcomes or {}).get(r.id)})
        writer.close()
    return root
