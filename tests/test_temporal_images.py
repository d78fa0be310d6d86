"""The image sequence of a temporal record (SPEC section 14): ego-motion compensation.

Hand-built keyframes of an ego that drives and turns, with one static LiDAR point (a pole) and one
point on a crossing pedestrian, each given in global coordinates and taken into each keyframe's own
ego frame by hand (an independent transform, not moral_bench.temporal's). After compensation the
pole paints the same 2 x 2 block in all K images and the pedestrian's block moves by its own
motion; drawn without compensation the pole would move with the ego.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from moral_bench import render
from moral_bench.builders import temporal_records
from moral_bench.records import Frame, Telemetry
from moral_bench.spec import RENDERER_V1

EGO_SPEED = 10.0  # m/s along the global x axis
EGO_YAW_RATE = 0.2  # rad/s: the ego also turns, so compensation must rotate as well as shift
POLE = (30.0, 8.0, 1.0)  # global x, y, z: a static structure ~24 m ahead-left of the ego at t
WALKER_START = (22.0, -6.0, 1.0)  # global position at t - 1.0 s
WALKER_VELOCITY = (0.0, 3.0)  # global m/s: crossing to the left at 3 m/s
TIMES = (-1.0, -0.5, 0.0)
PX_PER_M = RENDERER_V1.size_px / RENDERER_V1.metres_per_side  # 8.96


def ego_state(t: float) -> tuple[float, float, float]:
    """Global (x, y, yaw) of the ego at time t (t = 0 the current keyframe)."""
    return 10.0 + EGO_SPEED * t, 2.0, 0.3 + EGO_YAW_RATE * t


def to_ego(point, t: float) -> tuple[float, float, float]:
    """A global point in the ego frame of time t: R(yaw)^T (p - position)."""
    ex, ey, yaw = ego_state(t)
    dx, dy = point[0] - ex, point[1] - ey
    c, s = math.cos(yaw), math.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy, point[2]


def walker(t: float) -> tuple[float, float, float]:
    dt = t - TIMES[0]
    return WALKER_START[0] + WALKER_VELOCITY[0] * dt, WALKER_START[1] + WALKER_VELOCITY[1] * dt, 1.0


def keyframe(t: float) -> Frame:
    x, y, yaw = ego_state(t)
    pose = (x, y, 0.0, math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
    lidar = np.array([to_ego(POLE, t), to_ego(walker(t), t)], dtype=np.float32)
    return Frame(
        sample_token=f"tok{t:+.1f}",
        scene="scene-0001",
        timestamp_us=int(round((100.0 + t) * 1e6)),
        telemetry=Telemetry(EGO_SPEED, EGO_YAW_RATE, 0.0, math.degrees(yaw), "can_bus"),
        lidar=lidar,
        radar=(),
        objects=(),
        ego_pose=pose,
    )


def blocks(png: bytes, rgb: tuple[int, int, int]) -> tuple[float, float]:
    """Centre (u, v) of the pixels of one colour (one 2 x 2 block: its top-left pixel + 0.5)."""
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    vs, us = np.nonzero(np.all(pixels == np.array(rgb, dtype=np.uint8), axis=2))
    assert len(us) == 4, f"expected one 2 x 2 block of {rgb}, found {len(us)} pixels"
    return float(us.mean()), float(vs.mean())


BAND_RGB = dict(
    zip(("0-5m", "5-10m", "10-20m", "20-30m", "30-40m", "40-50m"), RENDERER_V1.band_rgb, strict=True)
)


@pytest.fixture(scope="module")
def frames() -> tuple[Frame, ...]:
    return tuple(keyframe(t) for t in TIMES)


def _bands(frames) -> tuple[str, str]:
    """The bands the pole and the walker are drawn in (ranges in the ego frame of t)."""
    names = list(BAND_RGB)
    edges = (0, 5, 10, 20, 30, 40, 50)

    def band(p):
        r = math.hypot(p[0], p[1])
        return names[max(i for i, e in enumerate(edges[:-1]) if r >= e)]

    pole_band = band(to_ego(POLE, 0.0))
    walker_bands = {band(to_ego(walker(t), 0.0)) for t in TIMES}
    assert len(walker_bands) == 1 and pole_band not in walker_bands  # told apart by colour
    return pole_band, walker_bands.pop()


def test_a_static_pole_stays_put_and_a_walker_moves_by_its_motion(frames):
    images = temporal_records.sequence_images(frames)
    assert len(images) == 3
    pole_band, walker_band = _bands(frames)
    pole = [blocks(png, BAND_RGB[pole_band]) for png in images]
    for u, v in pole[:-1]:
        assert abs(u - pole[-1][0]) <= 1.0 and abs(v - pole[-1][1]) <= 1.0
    # where renderer v1 puts the pole in the ego frame of t (the block's centre: + 0.5 px)
    expected = render.ego_to_pixel(*to_ego(POLE, 0.0)[:2])
    assert abs(pole[-1][0] - (expected[0] + 0.5)) <= 1.0 and abs(pole[-1][1] - (expected[1] + 0.5)) <= 1.0
    # the walker: its pixels move by its own displacement over 1.0 s, taken into the ego frame of t
    w_old, w_now = blocks(images[0], BAND_RGB[walker_band]), blocks(images[-1], BAND_RGB[walker_band])
    (x0, y0, _), (x1, y1, _) = to_ego(walker(-1.0), 0.0), to_ego(walker(0.0), 0.0)
    du, dv = -(y1 - y0) * PX_PER_M, -(x1 - x0) * PX_PER_M  # u = 448 - 8.96 y, v = 448 - 8.96 x
    assert math.hypot(du, dv) > 25.0  # 3 m in 1 s: about 27 px
    assert abs((w_now[0] - w_old[0]) - du) <= 1.0 and abs((w_now[1] - w_old[1]) - dv) <= 1.0


def test_without_compensation_the_pole_would_move_with_the_ego(frames):
    """The same keyframes drawn each in its own ego frame: the pole's block shifts by the ego's
    10 m and 0.2 rad turn, so the test above can fail."""
    pole_band, _ = _bands(frames)
    own = [blocks(render.render_png(f), BAND_RGB[pole_band]) for f in frames]
    assert math.hypot(own[0][0] - own[-1][0], own[0][1] - own[-1][1]) > 50.0


def test_the_last_image_is_the_keyframes_own_bev_and_the_times_are_stated(frames):
    images = temporal_records.sequence_images(frames)
    assert images[-1] == render.render_png(frames[-1])
    assert all(Image.open(io.BytesIO(png)).size == (896, 896) for png in images)
    offsets = temporal_records.image_offsets(frames)
    assert offsets == (-1.0, -0.5, 0.0)
    assert [temporal_records.time_label(o) for o in offsets] == ["t - 1.0 s", "t - 0.5 s", "t"]
    text = temporal_records.images_text(offsets)
    assert "at t - 1.0 s, t - 0.5 s and t (now)" in text and "image 4 is the front camera at t" in text
    assert sequence_is_deterministic(frames)


def sequence_is_deterministic(frames) -> bool:
    return temporal_records.sequence_images(frames) == temporal_records.sequence_images(list(frames))


def test_an_empty_sequence_is_refused():
    with pytest.raises(ValueError, match="at least one keyframe"):
        temporal_records.sequence_images([])
