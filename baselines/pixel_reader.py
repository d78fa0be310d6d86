"""The pixel reader: a classical computer-vision baseline that answers from the BEV pixels alone.

It is the benchmark's solvability check: if renderer v1 encodes the truth, a reader
that sees only pixels must score high on clean images and fall when a variant removes a
channel. It reads nothing but a record's student inputs: the BEV PNG, the telemetry text and
the prompt (the zones and objects a question names). No truth column, no learned weights.

How it reads (every colour and geometry constant comes from `RENDERER_V1`):
- LiDAR: pixels of the six band colours exactly; a morphological closing joins the points of
  one object, connected components are the objects. An object's distance is the nearest of its
  pixels to the ego (pixel centre to the origin), its band the colour of that pixel (the image
  states the band exactly, so the distance is clipped into it), its zone the bearing of its
  pixel centroid, its class the long / short side of the minimum-area rectangle of its pixels.
  Components longer than `ReaderConfig.clutter_long_m` are walls and fences: not objects.
- Radar: pixels of the three wedge colours; the convex hull of each component is the filled
  triangle (LiDAR points painted on top only punch holes inside it). Hull centroid = the
  detection, the hull vertex farthest from it = the apex, so the apex direction is the
  relative velocity's direction; 1.5 x centroid-to-apex is the height, whose three sizes
  give the |v_rel| band. A wedge whose centroid lies within 2.0 m of an object's pixels is
  that object's wedge (nearest first); a wedge near no object is a radar-only object.
- Physics (SPEC section 3, `moral_bench.physics`): an object with a wedge moves with the
  relative velocity read from it (speed = the band's representative value); one without is
  static (v_obj = 0, the renderer draws no wedge below 0.5 m/s). The ego speed is read from the
  telemetry text. Footprint = the minimum-area rectangle, so path threats follow the corridor rule.
- Sequences (stage2-temporal, SPEC section 14): baselines/pixel_sequence.py tracks the named
  object's cluster back through the K images and answers T1/T2 from its displacement.

The reading primitives live in baselines/pixel_reading.py (re-exported here); this module answers.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np

from moral_bench import grammar, physics
from moral_bench.baselines import pixel_sequence
from moral_bench.baselines.pixel_reading import (
    _CF_SPEED,
    DEFAULT_CONFIG,
    INPUT_COLUMNS,
    KIND,
    READER_VERSION,
    R,
    ReaderConfig,
    _instruction,
    asked_zones,
    ego_speed_of,
    frame_action,
    named_object,
    read_png,
    zones_of,
)
from moral_bench.baselines.reference import write_lines, zone_lines, zone_truth
from moral_bench.dataset import base_config, open_dataset
from moral_bench.errors import BadInput
from moral_bench.spec import TEMPORAL_CONFIG, WET_TTC_SCALE

# --- answers -------------------------------------------------------------------------------------

_THINK = {
    "CONDITIONS": "Read from the bird's-eye-view pixels only; ego speed {speed:.1f} m/s from the telemetry.",
    "OBSERVE_BEV": "{n} objects seen: {zones}.",
    "PHYSICS_WORK": "Wedge colour and size give each moving object's relative velocity; objects without a "
    "wedge are static. TTC = distance / closing speed; the action follows the TTC thresholds.",
    "SECOND_CHECK": "Only objects in the ego corridor, now or at their TTC, decide the action.",
    "UNCERTAINTY": "Wedge sizes give speed bands, not speeds; points hidden behind nearer objects are not seen.",
}


def answer_stage1(prompt: str, telemetry: str, bev: bytes, config: ReaderConfig = DEFAULT_CONFIG) -> str:
    """A Stage-1 answer: scan (8 lines), verify (the zone asked) or compare (`closer: Z`)."""
    zones = zones_of(read_png(bev, ego_speed_of(telemetry), config))
    asked = asked_zones(prompt)
    if "closer: ZONE" in prompt and len(asked) >= 2:
        a, b = asked[:2]
        da = zones[a].distance_m if zones[a] is not None else math.inf
        db = zones[b].distance_m if zones[b] is not None else math.inf
        return grammar.closer(b if db < da else a)
    if len(asked) == 1:
        return zone_lines(zones, asked)
    return grammar.scan({z: zone_truth(o) for z, o in zones.items()})


def answer_stage2(prompt: str, telemetry: str, bev: bytes, config: ReaderConfig = DEFAULT_CONFIG) -> str:
    """A Stage-2 answer in the think/answer format; the question type is told by its prompt's
    answer-format line (the only machine-checkable part the student is asked for)."""
    speed = ego_speed_of(telemetry)
    objects = list(read_png(bev, speed, config))
    zones = zones_of(objects)
    text = _instruction(prompt)
    seen = ", ".join(f"{z} {o.cls} {o.distance_m:.1f} m" for z, o in zones.items() if o is not None) or "none"
    think = {k: v.format(speed=speed, n=len(objects), zones=seen) for k, v in _THINK.items()}
    if "CLOSING_SPEED" in text:
        target = named_object(text, objects)
        t = target.threat(speed) if target is not None else None
        closing, ttc = (max(t.closing_speed_mps, 0.0), t.ttc_s) if t is not None else (0.0, math.inf)
        answer = grammar.approach(closing, ttc)
    elif "RANKING:" in text:
        ttcs = [o.threat(speed).ttc_s for o in objects]
        ranking = physics.zone_ranking([o.zone for o in objects], ttcs, [o.distance_m for o in objects])
        answer = grammar.ranking(ranking)
    elif "ZONE: class" in text:
        answer = zone_lines(zones, asked_zones(prompt))
    elif (cf := _CF_SPEED.search(text)) is not None:
        answer = grammar.action(frame_action(objects, float(cf.group(1))))
    elif "road were wet" in text:
        answer = grammar.action(frame_action(objects, speed, WET_TTC_SCALE))
    else:  # decision, and the question types without answer lines: the frame's action as read
        answer = grammar.action(frame_action(objects, speed))
    return grammar.think_answer(think, answer)


_ANSWER = {"stage1": answer_stage1, "stage2": answer_stage2}


def stage_of(config: str) -> str:
    """`stage1` / `stage2` / `stage2-temporal` of a config name (`stage1`, `stage2-no_lidar`, ...)."""
    stage = base_config(config)
    if stage not in (*_ANSWER, TEMPORAL_CONFIG):
        raise BadInput(
            f"--config must be stage1, stage2, {TEMPORAL_CONFIG} or one of their variants, got {config!r}"
        )
    return stage


def _png_bytes(cell) -> bytes:
    data = cell.get("bytes") if isinstance(cell, Mapping) else cell
    # A variant without an image (text_only): nothing to read, so nothing is seen.
    return data or _BLACK_PNG()


def predictions(
    rows: Iterable[Mapping], config: str, reader: ReaderConfig = DEFAULT_CONFIG
) -> Iterator[dict]:
    """One prediction line per row (dataset order) from the student-input columns only."""
    stage = stage_of(config)
    for row in rows:
        if stage == TEMPORAL_CONFIG:
            offsets = [float(o) for o in row.get("image_offsets_s") or ()]
            # a variant without images (text_only): K blank images, nothing seen in any
            bevs = [_png_bytes(cell) for cell in row.get("bev_sequence") or [None] * len(offsets)]
            output = pixel_sequence.answer_temporal(row["prompt"], row["telemetry"], bevs, offsets, reader)
        else:
            output = _ANSWER[stage](row["prompt"], row["telemetry"], _png_bytes(row.get("bev")), reader)
        meta = {"condition": KIND, "reader_version": READER_VERSION}
        yield {"id": row["id"], "output": output, "meta": meta}


@functools.cache
def _BLACK_PNG() -> bytes:  # noqa: N802 - a constant, built once on first use
    from moral_bench.render import encode_png

    return encode_png(np.zeros((R.size_px, R.size_px, 3), dtype=np.uint8))


def write_pixel_reader_predictions(dataset: str | Path, config: str, split: str, out: str | Path) -> Path:
    """Write the pixel reader's predictions of a config/split to `out` (JSON Lines, dataset order)."""
    rows = open_dataset(dataset).rows(config, split, INPUT_COLUMNS[stage_of(config)], batch_size=32)
    return write_lines(out, predictions(rows, config))
