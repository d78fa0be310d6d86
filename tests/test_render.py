"""Renderer v1 (SPEC section 2): pixel-exact golden tests with hand-computed expectations.

Pixel of an ego point: u = floor(448 - y * 8.96), v = floor(448 - x * 8.96). Every expected
pixel below is written with that arithmetic in a comment.
"""

from __future__ import annotations

import hashlib
import io
import math
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from moral_bench import geometry, render
from moral_bench.cli import main
from moral_bench.records import Frame, RadarDetection, Telemetry
from moral_bench.spec import RENDERER_V1
from tests import handmade_frames

BLACK = (0, 0, 0)
RING = (90, 90, 90)
WHITE = (255, 255, 255)
YELLOW, ORANGE, GREEN, CYAN, BLUE, PURPLE = RENDERER_V1.band_rgb
RED_WEDGE, BLUE_WEDGE, YELLOW_WEDGE = (230, 30, 30), (30, 100, 255), (255, 220, 0)


def make_frame(points=(), radar=(), speed: float = 0.0) -> Frame:
    lidar = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return Frame(
        sample_token="render-test",
        scene="scene-0001",
        timestamp_us=0,
        telemetry=Telemetry(speed, 0.0, 0.0, 0.0, "can_bus"),
        lidar=lidar,
        radar=tuple(radar),
        objects=(),
    )


def det(x, y, vx, vy, *, invalid=0, ambig=3, pdh0=1) -> RadarDetection:
    return RadarDetection("RADAR_FRONT", x, y, vx, vy, 0, invalid, ambig, pdh0)


def colour_mask(image: np.ndarray, rgb) -> np.ndarray:
    return np.all(image == np.asarray(rgb, dtype=np.uint8), axis=2)


def colours(image: np.ndarray) -> set[tuple[int, int, int]]:
    packed = image.astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)
    return {(int(p >> 16), int(p >> 8 & 255), int(p & 255)) for p in np.unique(packed)}


def polygon_mask(vertices) -> np.ndarray:
    canvas = np.zeros((896, 896), dtype=np.uint8)
    cv2.fillPoly(canvas, np.array([vertices], dtype=np.int32), 1, lineType=cv2.LINE_8)
    return canvas.astype(bool)


@pytest.fixture(scope="module")
def empty_image() -> np.ndarray:
    return render.render_bev(make_frame())


@pytest.mark.parametrize(
    ("x", "y", "uv"),
    [
        (0.0, 0.0, (448, 448)),
        (25.0, 0.0, (448, 224)),  # v = 448 - 224 exactly (naive floating point gives 223.99999999999997)
        (10.0, 0.0, (448, 358)),  # v = floor(448 - 89.6) = floor(358.4)
        (0.0, 12.5, (336, 448)),  # u = 448 - 112
        (-25.0, -25.0, (672, 672)),  # u = v = 448 + 224
        (0.05, -0.05, (448, 447)),  # u = floor(448.448), v = floor(447.552)
        (-49.99, 0.0, (448, 895)),  # v = floor(448 + 447.9104)
    ],
)
def test_ego_to_pixel(x, y, uv):
    assert render.ego_to_pixel(x, y) == uv
    u, v = render.ego_to_pixels(np.array([x]), np.array([y]))
    assert (int(u[0]), int(v[0])) == uv


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50))
def test_scalar_and_vector_pixel_mapping_agree(x, y):
    u, v = render.ego_to_pixels(np.array([x]), np.array([y]))
    assert render.ego_to_pixel(x, y) == (int(u[0]), int(v[0]))
    # within one pixel of the naive formula, which differs only at exact integers
    assert abs(render.ego_to_pixel(x, y)[0] - math.floor(448 - y * 8.96)) <= 1


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-45, 45),
    st.floats(-45, 45),
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(0, 15),
)
def test_wedge_geometry_properties(x, y, vx, vy, speed):
    frame = make_frame(radar=[det(x, y, vx, vy)], speed=speed)
    wedges = render.drawn_wedges(frame)
    if math.hypot(vx, vy) < 0.5:
        assert wedges == []
        return
    (w,) = wedges
    (au, av), (bu, bv), (cu, cv) = w.vertices_px
    # the rounded vertices' centroid is within half a pixel of the detection pixel
    assert abs((au + bu + cu) / 3 - w.centroid_px[0]) <= 0.5
    assert abs((av + bv + cv) / 3 - w.centroid_px[1]) <= 0.5
    # the apex lies ahead of the base along the image direction of v_rel
    if w.speed_rel_mps > 0:
        du, dv = -w.v_rel[1] / w.speed_rel_mps, -w.v_rel[0] / w.speed_rel_mps
        assert w.direction_px == pytest.approx((du, dv))
        base_u, base_v = (bu + cu) / 2, (bv + cv) / 2
        assert (au - base_u) * du + (av - base_v) * dv == pytest.approx(w.height_px, abs=1.5)
    assert math.hypot(bu - cu, bv - cv) == pytest.approx(0.6 * w.height_px, abs=1.5)
    assert w.label == geometry.motion_label(x, y, vx, vy, speed)


def test_image_shape_and_background(empty_image):
    assert empty_image.shape == (896, 896, 3) and empty_image.dtype == np.uint8
    assert tuple(empty_image[0, 895]) == BLACK  # a corner outside every ring
    assert colours(empty_image) == {BLACK, RING, WHITE}


def test_rings_at_the_right_radius(empty_image):
    ring = colour_mask(empty_image, RING)
    assert [render.ring_radius_px(r) for r in RENDERER_V1.ring_radii_m] == [90, 179, 269, 358, 448]
    # 10 m -> round(89.6) = 90, 20 -> round(179.2) = 179, 30 -> 269, 40 -> 358, 50 -> 448.
    for r in (90, 179, 269, 358):
        for u, v in ((448, 448 - r), (448, 448 + r), (448 - r, 448), (448 + r, 448)):
            assert ring[v, u], (r, u, v)
    assert ring[0, 448] and ring[448, 0]  # the 50 m ring touches the top and left edges
    vs, us = np.nonzero(ring)
    radius = np.hypot(us - 448, vs - 448)
    nearest = np.min(np.abs(radius[:, None] - np.array([90, 179, 269, 358, 448])[None, :]), axis=1)
    assert nearest.max() <= 1.0  # every grey pixel lies on a ring (1 px, LINE_8)
    for r in (90, 179, 269, 358):  # a closed 8-connected ring has about 8 r / sqrt(2) pixels
        on = np.abs(radius - r) <= 1.0
        assert 5.5 * r <= on.sum() <= 6.0 * r


def test_ego_marker(empty_image):
    white = colour_mask(empty_image, WHITE)
    # centroid (448, 448), apex up: apex v = 448 - 16 * 2/3 = 437.33 -> 437; base v = 448 + 16/3 = 453.33
    # -> 453; base u = 448 -+ 5 -> 443, 453.
    assert render.triangle_vertices((448, 448), (0.0, -1.0), 16, 10) == ((448, 437), (453, 453), (443, 453))
    vs, us = np.nonzero(white)
    assert (us.min(), us.max(), vs.min(), vs.max()) == (443, 453, 437, 453)
    assert white[448, 448] and white[437, 448] and white[453, 443] and white[453, 453]
    assert np.array_equal(white, polygon_mask([(448, 437), (453, 453), (443, 453)]))


def paint_block(image, u, v, rgb):
    for dv in (0, 1):
        for du in (0, 1):
            if 0 <= u + du < 896 and 0 <= v + dv < 896:
                image[v + dv, u + du] = rgb


def test_hand_placed_points_give_exact_pixels(empty_image):
    points = [
        (1.5, 0.0, 1.0),  # range 1.5 kept, 0-5 m: v = floor(448 - 13.44) = 434
        (0.0, 1.49, 1.0),  # range 1.49 < 1.5: dropped
        (
            30.0,
            40.0,
            1.0,
        ),  # range 50 kept, 40-50 m: u = floor(448 - 358.4) = 89, v = floor(448 - 268.8) = 179
        (30.01, 40.0, 1.0),  # range > 50: dropped
        (
            -10.0,
            12.5,
            0.2,
        ),  # z = 0.2 kept, range 16.0 -> 10-20 m: u = 448 - 112 = 336, v = floor(537.6) = 537
        (10.0, -12.5, 3.0),  # z = 3.0 kept: u = 448 + 112 = 560, v = floor(358.4) = 358
        (10.0, -12.5, 3.01),  # z > 3: dropped
        (10.0, 12.5, 0.19),  # z < 0.2: dropped
        (0.0, 25.0, 1.0),  # 20-30 m: u = 448 - 224 = 224, v = 448
        (-25.0, -25.0, 1.0),  # range 35.4, 30-40 m: u = v = 672
        (-49.99, 0.0, 1.0),  # 40-50 m, bottom edge: v = floor(448 + 447.9104) = 895, row 896 clipped
        (0.0, -49.99, 1.0),  # right edge: u = 895, column 896 clipped
    ]
    expected = empty_image.copy()
    for u, v, rgb in [
        (448, 434, YELLOW),
        (89, 179, PURPLE),
        (336, 537, GREEN),
        (560, 358, GREEN),
        (224, 448, CYAN),
        (672, 672, BLUE),
        (448, 895, PURPLE),
        (895, 448, PURPLE),
    ]:
        paint_block(expected, u, v, rgb)
    image = render.render_bev(make_frame(points))
    assert np.array_equal(image, expected)
    assert tuple(image[895, 448]) == PURPLE and tuple(image[448, 895]) == PURPLE
    assert tuple(image[434, 448]) == tuple(image[435, 449]) == YELLOW


@pytest.mark.parametrize("reverse", [False, True])
def test_near_bands_paint_over_far_ones(reverse):
    points = [
        (5.0, 0.0, 1.0),  # 5-10 m orange: v = floor(448 - 44.8) = 403, rows 403-404
        (4.9, 0.0, 1.0),  # 0-5 m yellow: v = floor(448 - 43.904) = 404, rows 404-405
        (4.99, 0.2, 1.0),  # range 4.994, yellow: u = floor(448 - 1.792) = 446, v = floor(403.2896) = 403
        (5.0, 0.2, 1.0),  # range 5.004, orange, on the very same block: u = 446, v = floor(403.2) = 403
    ]
    image = render.render_bev(make_frame(points[::-1] if reverse else points))
    assert tuple(image[403, 448]) == tuple(image[403, 449]) == ORANGE
    for v in (404, 405):
        assert tuple(image[v, 448]) == tuple(image[v, 449]) == YELLOW
    for u, v in ((446, 403), (447, 403), (446, 404), (447, 404)):
        assert tuple(image[v, u]) == YELLOW


def wedge_of(detection, speed=0.0):
    frame = make_frame(radar=[detection], speed=speed)
    (wedge,) = render.drawn_wedges(frame)
    return frame, wedge


@pytest.mark.parametrize(
    ("detection", "speed", "label", "rgb", "height", "vertices"),
    [
        # (20, 0) -> centroid (448, floor(448 - 179.2) = 268).
        # approaching, |v_rel| 3 -> 16 px, apex down (toward the ego): apex v = 268 + 10.67 -> 279,
        # base v = 268 - 5.33 -> 263, half base 4.8: u = 443.2 -> 443, 452.8 -> 453.
        (det(20.0, 0.0, -3.0, 0.0), 0.0, "approaching", RED_WEDGE, 16, ((448, 279), (443, 263), (453, 263))),
        # receding, |v_rel| 1.5 -> 10 px, apex up: apex v = 268 - 6.67 -> 261, base v = 271.33 -> 271, +-3.
        (det(20.0, 0.0, 1.5, 0.0), 0.0, "receding", BLUE_WEDGE, 10, ((448, 261), (451, 271), (445, 271))),
        # crossing to the left, |v_rel| 7 -> 24 px, apex left: apex u = 448 - 16, base u = 448 + 8,
        # half base 7.2: v = 260.8 -> 261, 275.2 -> 275.
        (det(20.0, 0.0, 0.0, 7.0), 0.0, "crossing", YELLOW_WEDGE, 24, ((432, 268), (456, 261), (456, 275))),
        # a car ahead moving forward at 8 m/s, ego at 10 m/s: v_rel = (-2, 0) -> approaching, 16 px.
        (det(20.0, 0.0, 8.0, 0.0), 10.0, "approaching", RED_WEDGE, 16, ((448, 279), (443, 263), (453, 263))),
    ],
)
def test_wedge_colour_orientation_and_size(detection, speed, label, rgb, height, vertices):
    frame, wedge = wedge_of(detection, speed)
    assert wedge.label == label and wedge.rgb == rgb
    assert wedge.height_px == height and wedge.base_px == pytest.approx(0.6 * height)
    assert wedge.centroid_px == (448, 268)
    assert wedge.vertices_px == vertices
    image = render.render_bev(frame)
    mask = colour_mask(image, rgb)
    assert np.array_equal(mask, polygon_mask(vertices))
    assert colours(image) == {BLACK, RING, WHITE, rgb}
    assert mask[268, 448]  # the centroid pixel
    apex_u, apex_v = vertices[0]
    assert mask[apex_v, apex_u]


@pytest.mark.parametrize(
    ("speed_rel", "height"), [(0.0, 10), (1.99, 10), (2.0, 16), (6.0, 16), (6.01, 24), (30.0, 24)]
)
def test_wedge_size_classes(speed_rel, height):
    assert render.wedge_height_px(speed_rel) == height


def test_wedge_size_from_relative_speed():
    # 1.8 m/s receding relative to a stationary ego -> 10 px; 4 m/s -> 16; 9 m/s -> 24.
    for vx, height in ((1.8, 10), (4.0, 16), (9.0, 24)):
        _, wedge = wedge_of(det(0.0, 20.0, vx, 0.0))
        assert wedge.height_px == height


def test_wedge_moving_with_the_ego_points_along_its_own_velocity():
    # v_comp = (5, 0), ego 5 m/s: v_rel = 0, label receding (r = 0 is not < 0), apex up (forward).
    _, wedge = wedge_of(det(20.0, 0.0, 5.0, 0.0), speed=5.0)
    assert wedge.label == "receding" and wedge.height_px == 10
    assert wedge.direction_px == (-0.0, -1.0)


@pytest.mark.parametrize(
    "detection",
    [
        det(20.0, 0.0, -5.0, 0.0, invalid=1),
        det(20.0, 0.0, -5.0, 0.0, ambig=2),
        det(20.0, 0.0, -5.0, 0.0, pdh0=2),
        det(20.0, 0.0, 0.3, -0.39),  # reliable, |v_comp| = 0.492 < 0.5
    ],
)
def test_unreliable_or_slow_detections_are_not_drawn(detection, empty_image):
    frame = make_frame(radar=[detection], speed=5.0)
    assert render.drawn_wedges(frame) == []
    assert np.array_equal(render.render_bev(frame), empty_image)


def test_reliable_detection_at_the_speed_threshold_is_drawn():
    frame = make_frame(radar=[det(20.0, 0.0, 0.3, -0.4)])  # |v_comp| = 0.5 exactly
    assert len(render.drawn_wedges(frame)) == 1


def test_lidar_paints_over_wedges_and_near_wedges_over_far_ones():
    far = det(20.0, 0.0, 0.0, 7.0)  # crossing, 24 px, covers (448, 268)
    near = det(19.5, 0.0, -3.0, 0.0)  # approaching, centroid v = floor(448 - 174.72) = 273
    point = (19.9, 0.5, 1.0)  # range 19.906, green: u = floor(448 - 4.48) = 443, v = floor(269.696) = 269
    frame = make_frame(points=[point], radar=[near, far])
    wedges = render.drawn_wedges(frame)
    assert [w.label for w in wedges] == ["crossing", "approaching"]  # farthest first
    image = render.render_bev(frame, wedges)
    # far: ((432, 268), (456, 261), (456, 275)); near: ((448, 284), (443, 268), (453, 268)).
    assert render.drawn_wedges(frame)[1].vertices_px == ((448, 284), (443, 268), (453, 268))
    assert tuple(image[270, 448]) == RED_WEDGE  # inside both: the near wedge wins
    assert tuple(image[265, 452]) == YELLOW_WEDGE  # far wedge only
    assert tuple(image[269, 443]) == GREEN and tuple(image[270, 444]) == GREEN  # LiDAR on top


def random_frame(seed: int) -> Frame:
    rng = np.random.default_rng(seed)
    points = np.column_stack(
        [rng.uniform(-55, 55, 5000), rng.uniform(-55, 55, 5000), rng.uniform(0.0, 3.2, 5000)]
    )
    radar = [
        det(float(x), float(y), float(vx), float(vy), pdh0=int(p))
        for x, y, vx, vy, p in zip(
            rng.uniform(-45, 45, 60),
            rng.uniform(-45, 45, 60),
            rng.uniform(-12, 12, 60),
            rng.uniform(-12, 12, 60),
            rng.integers(0, 3, 60),
            strict=True,
        )
    ]
    return make_frame(points, radar, speed=7.5)


def test_lidar_painting_matches_a_point_by_point_reference():
    frame = random_frame(3)
    # Independent rasteriser: loop over bands far to near, point by point, 2 x 2 blocks.
    expected = render.render_bev(make_frame())
    pts = frame.lidar.astype(np.float64)
    edges = (5.0, 10.0, 20.0, 30.0, 40.0)
    for band in range(5, -1, -1):
        for x, y, z in pts:
            rng = math.hypot(x, y)
            if not (0.2 <= z <= 3.0 and 1.5 <= rng <= 50.0) or sum(rng >= e for e in edges) != band:
                continue
            u, v = render.ego_to_pixel(x, y)
            paint_block(expected, u, v, RENDERER_V1.band_rgb[band])
    ego = render.triangle_vertices((448, 448), (0.0, -1.0), 16, 10)
    cv2.fillPoly(expected, np.array([ego], dtype=np.int32), WHITE, lineType=cv2.LINE_8)
    assert np.array_equal(render.render_bev(make_frame(frame.lidar)), expected)


def test_png_round_trips_as_rgb():
    frame = random_frame(4)
    image = render.render_bev(frame)
    png = render.render_png(frame)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    decoded = Image.open(io.BytesIO(png))
    assert decoded.mode == "RGB" and decoded.size == (896, 896)
    assert np.array_equal(np.asarray(decoded), image)


def test_render_is_pure(empty_image):
    frame = random_frame(5)
    before = frame.lidar.copy()
    assert np.array_equal(render.render_bev(frame), render.render_bev(frame))
    assert np.array_equal(frame.lidar, before)


_CHILD = """
import hashlib, sys
sys.path.insert(0, {root!r})
from tests.test_render import random_frame
from moral_bench.render import render_png
sys.stdout.write(hashlib.sha256(render_png(random_frame(11))).hexdigest())
"""


def test_two_processes_render_byte_identical_pngs(tmp_path):
    import pathlib

    code = _CHILD.format(root=str(pathlib.Path(__file__).parent.parent))
    digests = [
        subprocess.run(
            [sys.executable, "-c", code],
            check=True,
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env={"PYTHONHASHSEED": str(seed), "PATH": "/usr/bin:/bin"},
        ).stdout
        for seed in (1, 2)
    ]
    assert digests[0] == digests[1] == hashlib.sha256(render.render_png(random_frame(11))).hexdigest()


# --- renderer v1 golden: SHA-256 of the pixels of fixed frames ------------------------------------
# Every frame below is built from integer arithmetic and hand-written values only (no random
# generator), so the pixels depend on nothing but renderer v1 and OpenCV's LINE_8 rasteriser.


def _lattice(n: int, mult: int, mod: int, low: float, step: float) -> np.ndarray:
    """n values low + step * ((i * mult) mod `mod`): a fixed, well-spread pseudo-random sequence."""
    return low + step * ((np.arange(n, dtype=np.int64) * mult) % mod)


def golden_dense_frame() -> Frame:
    """34,000 LiDAR points over the whole 110 m square and z -0.3..3.2 m (some outside every
    filter), and 100 radar detections of every reliability, speed class and motion label."""
    n = 34_000
    points = np.column_stack(
        [
            _lattice(n, 7919, 11_001, -55.0, 0.01),
            _lattice(n, 40_503, 11_003, -55.01, 0.01),
            _lattice(n, 9973, 351, -0.3, 0.01),
        ]
    )
    radar = [
        det(
            float((k * 37) % 91 - 45),
            float((k * 53) % 89 - 44),
            float((k * 17) % 25 - 12),
            float((k * 29) % 19 - 9),
            invalid=int(k % 11 == 0),
            ambig=2 if k % 7 == 0 else 3,
            pdh0=k % 3,
        )
        for k in range(100)
    ]
    return make_frame(points, radar, speed=7.5)


def golden_basic_frame() -> Frame:
    """tests/handmade_frames.basic_frame's four objects (ego at 10 m/s) made visible to the sensors:
    a 8 x 4 x 3 lattice of LiDAR points over each box (z 0.1 dropped, 0.9 and 1.7 kept) and one
    reliable radar detection at each box centre with the object's velocity; the static car and
    barrier are below 0.5 m/s and not drawn. One more detection moves exactly with the ego
    (v_rel = 0), so its wedge points along its own velocity."""
    base = handmade_frames.basic_frame()
    points = [
        (o.x + o.length * (i / 7 - 0.5), o.y + o.width * (j / 3 - 0.5), z)
        for o in base.objects
        for i in range(8)
        for j in range(4)
        for z in (0.1, 0.9, 1.7)
    ]
    radar = [det(o.x, o.y, o.vx, o.vy) for o in base.objects] + [det(30.0, -5.0, 10.0, 0.0)]
    return make_frame(points, radar, speed=base.telemetry.speed_mps)


def golden_edge_frame() -> Frame:
    """Points on every filter and band edge and on the four image borders (blocks clipped there),
    and overlapping wedges of all three sizes near the ego."""
    points = [
        (1.5, 0.0, 1.0),
        (0.0, 1.49, 1.0),
        (30.0, 40.0, 1.0),
        (30.01, 40.0, 1.0),  # range 1.5 / 50 edges
        (-10.0, 12.5, 0.2),
        (10.0, -12.5, 3.0),
        (10.0, -12.5, 3.01),
        (10.0, 12.5, 0.19),  # z edges
        (5.0, 0.0, 1.0),
        (4.9, 0.0, 1.0),
        (4.99, 0.2, 1.0),
        (5.0, 0.2, 1.0),  # the 5 m band edge
        (10.0, 0.0, 1.0),
        (0.0, 20.0, 1.0),
        (-30.0, 0.0, 1.0),
        (0.0, -40.0, 1.0),  # 10..40 m edges
        (50.0, 0.0, 1.0),
        (-50.0, 0.0, 1.0),
        (0.0, 50.0, 1.0),
        (0.0, -50.0, 1.0),  # top, (off) bottom, left, (off) right
        (-49.99, 0.0, 1.0),
        (0.0, -49.99, 1.0),
        (35.35, 35.35, 1.0),
        (-35.35, -35.35, 1.0),
    ]
    radar = [
        det(8.0, 0.0, -1.0, 0.0),  # approaching, 10 px
        det(8.5, 0.5, 4.0, 0.0),  # receding, 16 px, overlaps the first
        det(9.0, -0.5, 0.0, 9.0),  # crossing, 24 px
        det(-6.0, 3.0, 0.0, -0.4, pdh0=0),  # 0.4 m/s: not drawn
        det(48.0, -48.0, 7.0, 7.0),  # a wedge on the image corner, clipped
    ]
    return make_frame(points, radar, speed=3.0)


GOLDEN_FRAMES = {
    "empty": make_frame,
    "basic": golden_basic_frame,
    "edges": golden_edge_frame,
    "dense": golden_dense_frame,
}


# SHA-256 of render_bev(frame).tobytes() (896 x 896 x 3 RGB, row-major) computed with renderer v1
# on OpenCV 4.11 before the zlib-ng encoder and the vectorised painter: a change of any pixel of
# renderer v1 (an OpenCV upgrade that rasterises a triangle or circle differently, a changed
# constant) fails here, and must come with a new renderer version.
GOLDEN_PIXEL_SHA256 = {
    "empty": "7fd97c582c55563022246c661f8c1719f7359b0809fd45b4e2bbc9c7b88de503",
    "basic": "08b7e6ed31fe43c718845d8d8e6dec182a7503e688296c75ee33c01bb4f575e0",
    "edges": "d3026b681095c4070331813f37acf00f55d3c1651f68c4110989b4e173911f1c",
    "dense": "988db30e0b715baeb701390145ce4ff225346c92b1a259c5c827b5b5e82673c6",
}


def test_golden_frames_exercise_every_layer():
    # what each golden frame draws, so a digest cannot pin an accidentally empty picture
    counts = {
        name: (len(render.drawn_wedges(make())), len(render.lidar_pixels(make().lidar)[0]))
        for name, make in GOLDEN_FRAMES.items()
    }
    # basic: 4 boxes x 8 x 4 lattice x 2 kept heights = 256 points; ped, car-behind and the
    # ego-speed detection drawn. edges: 24 points, 4 dropped by a filter (1.49 m, 50.01 m, z 3.01,
    # z 0.19); 4 of the 5 detections drawn.
    assert counts["empty"] == (0, 0)
    assert counts["basic"] == (3, 4 * 8 * 4 * 2)
    assert counts["edges"] == (4, 24 - 4)
    wedges, kept = counts["dense"]
    assert wedges >= 30 and kept >= 15_000
    labels = {w.label for w in render.drawn_wedges(golden_dense_frame())}
    assert labels == {"approaching", "receding", "crossing"}


@pytest.mark.parametrize("name", sorted(GOLDEN_FRAMES))
def test_renderer_v1_pixels_are_pinned(name):
    image = render.render_bev(GOLDEN_FRAMES[name]())
    assert image.shape == (896, 896, 3) and image.dtype == np.uint8 and image.flags.c_contiguous
    assert hashlib.sha256(image.tobytes()).hexdigest() == GOLDEN_PIXEL_SHA256[name]
    # the PNG carries exactly those pixels, whichever decoder reads it
    png = render.encode_png(image)
    with Image.open(io.BytesIO(png)) as decoded:
        assert hashlib.sha256(decoded.convert("RGB").tobytes()).hexdigest() == GOLDEN_PIXEL_SHA256[name]
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert (
        hashlib.sha256(np.ascontiguousarray(bgr[:, :, ::-1]).tobytes()).hexdigest()
        == GOLDEN_PIXEL_SHA256[name]
    )


# --- PNG encoding --------------------------------------------------------------------------------


def opencv_png(image: np.ndarray) -> bytes:
    """The encoder before zlib-ng (OpenCV / libpng, compression 3): the reference for decoded pixels."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    assert ok
    return buf.tobytes()


def decode_rgb(png: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(png)) as decoded:
        assert decoded.mode == "RGB"
        return np.asarray(decoded)


def png_chunks(png: bytes) -> list[tuple[bytes, bytes]]:
    """(type, data) of every chunk, checking each CRC."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = [], 8
    while at < len(png):
        (length,) = struct.unpack(">I", png[at : at + 4])
        kind, data = png[at + 4 : at + 8], png[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", png[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + data)
        chunks.append((kind, data))
        at += 12 + length
    assert at == len(png)
    return chunks


@pytest.mark.parametrize("name", sorted(GOLDEN_FRAMES))
def test_encoder_decodes_to_the_same_pixels_as_the_opencv_encoder(name):
    image = render.render_bev(GOLDEN_FRAMES[name]())
    assert np.array_equal(decode_rgb(render.encode_png(image)), decode_rgb(opencv_png(image)))
    assert np.array_equal(decode_rgb(render.encode_png(image)), image)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 2**32 - 1))
def test_encoder_is_lossless_on_any_small_image(height, width, seed):
    # arbitrary bytes, so every wrap-around of the Up filter (a - b < 0) occurs
    image = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    png = render.encode_png(image)
    assert np.array_equal(decode_rgb(png), image)
    assert np.array_equal(decode_rgb(png), decode_rgb(opencv_png(image)))


def test_png_layout_and_up_filter_by_hand():
    image = np.array(
        [[(1, 2, 3), (4, 5, 6)], [(0, 2, 9), (4, 5, 6)], [(255, 255, 255), (0, 0, 0)]], dtype=np.uint8
    )
    png = render.encode_png(image)
    chunks = png_chunks(png)
    assert [kind for kind, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    # width 2, height 3, bit depth 8, colour type 2 (RGB), deflate, filter method 0, no interlace
    assert chunks[0][1] == bytes([0, 0, 0, 2, 0, 0, 0, 3, 8, 2, 0, 0, 0])
    assert chunks[2][1] == b"" and png[-12:] == bytes.fromhex("0000000049454e44ae426082")
    # filter byte 2 (Up) on every row; row 0 minus a zero row; then each byte minus the one above,
    # modulo 256: 0 - 1 = 255, 2 - 2 = 0, 9 - 3 = 6; 255 - 0 = 255, 255 - 2 = 253, 255 - 9 = 246,
    # 0 - 4 = 252, 0 - 5 = 251, 0 - 6 = 250
    assert zlib.decompress(chunks[1][1]) == bytes(
        [2, 1, 2, 3, 4, 5, 6, 2, 255, 0, 6, 0, 0, 0, 2, 255, 253, 246, 252, 251, 250]
    )
    assert render.png_scanlines(image).tobytes() == zlib.decompress(chunks[1][1])
    assert np.array_equal(decode_rgb(png), image)


def test_encoder_reads_a_non_contiguous_view():
    image = render.render_bev(golden_edge_frame())
    flipped = image[::-1, ::-1]  # a strided view, as a caller may pass
    assert np.array_equal(decode_rgb(render.encode_png(flipped)), flipped)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((4, 4, 3), dtype=np.uint16),
        np.zeros((4, 4), dtype=np.uint8),
        np.zeros((4, 4, 4), dtype=np.uint8),
        np.zeros((0, 4, 3), dtype=np.uint8),
    ],
)
def test_encoder_refuses_what_is_not_an_rgb_uint8_image(bad):
    with pytest.raises(ValueError, match="encode_png needs an"):
        render.encode_png(bad)


# SHA-256 of the PNG bytes of the golden frames for the pinned zlib-ng; a zlib-ng upgrade that
# deflates differently fails here, and then the dataset version must change (SPEC: same frame,
# same PNG bytes).
GOLDEN_PNG_SHA256 = {
    "empty": "be7237be1c528ec1e38670eecc063fa7af554ec59f1a3258cb0985e887111608",
    "dense": "5735f5f554db00935624fcc9c5346c7bb73c01c126537f8626d3d9465eca91da",
}


def test_png_bytes_are_pinned_for_the_pinned_zlib_ng():
    import zlib_ng
    from zlib_ng import zlib_ng as core

    assert (zlib_ng.__version__, core.ZLIBNG_VERSION) == ("1.1.0", "2.3.3")  # pyproject.toml pins it
    assert render.PNG_ENCODER == {
        "name": "zlib-ng",
        "python_package": "zlib-ng 1.1.0",
        "library": "zlib-ng 2.3.3",
        "deflate_level": 3,
        "filter": "up",
    }
    for name, digest in GOLDEN_PNG_SHA256.items():
        png = render.encode_png(render.render_bev(GOLDEN_FRAMES[name]()))
        assert hashlib.sha256(png).hexdigest() == digest, name


# --- moral-bench render ------------------------------------------------------------------------


def test_render_command_writes_the_frames_png(synth_root, tmp_path, capsys):
    from moral_bench.builders.extract import open_source

    source = open_source(synth_root.dataroot, synth_root.version)
    token = source.sample_tokens()[1]
    out = tmp_path / "bev" / "frame.png"
    code = main(
        [
            "render",
            "--dataroot",
            str(synth_root.dataroot),
            "--version",
            synth_root.version,
            "--sample",
            token,
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert f"wrote {out}" in capsys.readouterr().out
    (frame,) = source.frames(tokens=[token])
    assert out.read_bytes() == render.render_png(frame)
    with Image.open(out) as image:
        assert (image.mode, image.size) == ("RGB", (896, 896))


def test_render_command_rejects_an_unknown_sample(synth_root, tmp_path, capsys):

    out = tmp_path / "frame.png"
    args = [
        "render",
        "--dataroot",
        str(synth_root.dataroot),
        "--version",
        synth_root.version,
        "--sample",
        "f" * 32,
        "--out",
        str(out),
    ]
    assert main(args) == 2
    assert "f" * 32 in capsys.readouterr().err
    assert not out.exists()


def test_render_command_rejects_a_missing_dataroot(tmp_path, capsys):

    missing = tmp_path / "nowhere"
    args = [
        "render",
        "--dataroot",
        str(missing),
        "--version",
        "v1.0-mini",
        "--sample",
        "x",
        "--out",
        str(tmp_path / "f.png"),
    ]
    assert main(args) == 2
    assert str(missing) in capsys.readouterr().err


def test_wedges_are_listed_farthest_first_ties_by_index():
    radar = [
        det(20.0, 0.0, 3.0, 0.0),
        det(0.0, 20.0, 3.0, 0.0),
        det(30.0, 0.0, 3.0, 0.0),
        det(-20.0, 0.0, 3.0, 0.0),
    ]
    assert [w.index for w in render.drawn_wedges(make_frame(radar=radar))] == [2, 0, 1, 3]
