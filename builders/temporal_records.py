"""The records of the `stage2-temporal` config (SPEC section 14): image sequences, questions, rows.

A record at keyframe t of a scene (k >= K - 1) shows K BEV images, oldest first (t - 1.0 s,
t - 0.5 s, t at 2 Hz): each is renderer v1 of its own keyframe's sweep after the keyframe's
points, radar detections and boxes were taken into the ego frame of t
(`moral_bench.temporal.into_ego_frame`), so structure stays put and movers move across the
images (ego-motion compensated). The truth of its questions is moral_bench.temporal's.
"""

from __future__ import annotations

from collections.abc import Sequence

from moral_bench import render, temporal
from moral_bench.records import Frame


def sequence_images(frames: Sequence[Frame]) -> list[bytes]:
    """The K PNGs of a temporal record, oldest first: `frames` are the K keyframes (oldest first,
    the current one last); each is drawn by renderer v1 in the ego frame of the last one. The last
    image is the current keyframe's own BEV (the stage2 `bev` bytes of that keyframe)."""
    if not frames:
        raise ValueError("a temporal record needs at least one keyframe")
    current = frames[-1]
    images = []
    for frame in frames:
        moved = frame if frame is current else temporal.into_ego_frame(frame, current)
        images.append(render.encode_png(render.render_bev(moved)))
    return images
