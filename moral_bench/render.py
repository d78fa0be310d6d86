"""Renderer v1 (SPEC section 2): a Frame becomes an 896 x 896 RGB bird's-eye-view image.

The image encodes, forward up and ego-right to the right, 100 m x 100 m around the ego:
range rings every 10 m, one filled triangle ("wedge") per drawn radar detection, coloured
by its motion label and pointing along its relative velocity, and the LiDAR points coloured
by distance band, nearest band on top; a white triangle marks the ego. Every constant comes
from `moral_bench.spec.RENDERER_V1`. Everything here is a pure function of the Frame and
uses only OpenCV LINE_8 primitives and integer pixel writes, so the same frame gives the same
pixels on every run; `encode_png` (zlib-ng deflate, pinned) turns them into the same bytes.

`drawn_wedges` is the single list of what the radar layer draws; image truth
(moral_bench/truth.py) reads the same list, so truth and pixels cannot disagree.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import cv2
import numpy as np
import zlib_ng
from zlib_ng import zlib_ng as zlib_ng_core

from moral_bench.records import Frame, RadarDetection, drawn_lidar_mask
from moral_bench.spec import BAND_EDGES_M, RENDERER_V1

R = RENDERER_V1
_WEDGE_RGB = dict(R.wedge_rgb)
_RGB_ITEM = np.dtype("V3")
_BAND_ITEMS = np.asarray(R.band_rgb, dtype=np.uint8).view(_RGB_ITEM).reshape(-1)


def ego_to_pixel(x: float, y: float) -> tuple[int, int]:
    """Pixel (u, v) of an ego-frame point: u = floor(448 - y * 8.96), v = floor(448 - x * 8.96).

    u is the column (ego-right = image-right), v the row (forward = up). Computed as
    (448 * 100 - 896 * y) / 100 rather than with 8.96, which is not a binary fraction: then
    a position whose exact pixel coordinate is an integer lands on it (448 - 25 * 8.96 is
    223.99999999999997 in floating point, whose floor is one pixel off; this gives 224).
    """
    side = R.metres_per_side
    origin = R.centre_px * side
    # The same IEEE double operations as `ego_to_pixels`, without numpy's per-call overhead.
    u = math.floor((origin - float(y) * R.size_px) / side)
    return u, math.floor((origin - float(x) * R.size_px) / side)


def ego_to_pixels(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised `ego_to_pixel` (float64 in, int64 out); see there for the rounding contract."""
    side = R.metres_per_side
    origin = R.centre_px * side
    u = np.floor((origin - np.asarray(y, dtype=np.float64) * R.size_px) / side).astype(np.int64)
    v = np.floor((origin - np.asarray(x, dtype=np.float64) * R.size_px) / side).astype(np.int64)
    return u, v


def _round_half_up(value: float) -> int:
    """Deterministic rounding of a pixel coordinate (Python's round() is round-half-even)."""
    return math.floor(value + 0.5)


def ring_radius_px(radius_m: float) -> int:
    """Pixel radius of a range ring: round(r * 8.96), halves up."""
    return _round_half_up(radius_m * R.size_px / R.metres_per_side)


def wedge_height_px(speed_rel_mps: float) -> int:
    """Wedge height for |v_rel|: 10 px below 2 m/s, 16 px for 2-6 m/s (both ends), 24 px above 6."""
    low, high = R.wedge_speed_edges_mps
    small, medium, large = R.wedge_heights_px
    if speed_rel_mps < low:
        return small
    return medium if speed_rel_mps <= high else large


def triangle_vertices(
    centroid: tuple[float, float], direction: tuple[float, float], height: float, base: float
) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    """Integer vertices (apex, base left, base right) of an isosceles triangle in image space.

    The centroid lies 2/3 of the height behind the apex along the unit `direction` (du, dv),
    i.e. 1/3 of the height above the base midpoint. Vertices are rounded halves up.
    """
    cu, cv = centroid
    du, dv = direction
    nu, nv = -dv, du  # perpendicular to the direction, in image space
    apex = (cu + du * height * 2.0 / 3.0, cv + dv * height * 2.0 / 3.0)
    mid = (cu - du * height / 3.0, cv - dv * height / 3.0)
    half = base / 2.0
    left = (mid[0] + nu * half, mid[1] + nv * half)
    right = (mid[0] - nu * half, mid[1] - nv * half)
    return tuple((_round_half_up(pu), _round_half_up(pv)) for pu, pv in (apex, left, right))


@dataclass(frozen=True, slots=True)
class Wedge:
    """One drawn radar detection as the renderer draws it.

    `index` is the detection's position in `Frame.radar`; `label` the motion rule of SPEC
    section 1 applied to the detection (approaching | receding | crossing); `v_rel` the
    relative ego-frame velocity (vx_comp - v_ego, vy_comp) in m/s; `centroid_px` the
    detection's pixel (u, v) by `ego_to_pixel`; `direction_px` the unit apex direction
    (du, dv) in image space; `vertices_px` the rounded (apex, base, base) pixel vertices.
    """

    index: int
    detection: RadarDetection
    label: str
    v_rel: tuple[float, float]
    speed_rel_mps: float
    height_px: int
    base_px: float
    centroid_px: tuple[int, int]
    direction_px: tuple[float, float]
    vertices_px: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]

    @property
    def rgb(self) -> tuple[int, int, int]:
        return _WEDGE_RGB[self.label]

    @property
    def range_m(self) -> float:
        return math.hypot(self.detection.x, self.detection.y)


def _wedge(index: int, det: RadarDetection, ego_speed: float) -> Wedge:
    vx_rel, vy_rel = det.vx_comp - ego_speed, det.vy_comp
    speed_rel = math.hypot(vx_rel, vy_rel)
    # The image direction of an ego-frame vector (vx, vy) is (-vy, -vx). A detection moving
    # exactly with the ego has no relative direction; its apex then follows its own
    # (non-zero, since it is drawn) absolute velocity.
    if speed_rel > 0.0:
        direction = (-vy_rel / speed_rel, -vx_rel / speed_rel)
    else:
        direction = (-det.vy_comp / det.speed_mps, -det.vx_comp / det.speed_mps)
    height = wedge_height_px(speed_rel)
    base = R.wedge_base_ratio * height
    centroid = ego_to_pixel(det.x, det.y)
    return Wedge(
        index=index,
        detection=det,
        label=det.motion(ego_speed),
        v_rel=(vx_rel, vy_rel),
        speed_rel_mps=speed_rel,
        height_px=height,
        base_px=base,
        centroid_px=centroid,
        direction_px=direction,
        vertices_px=triangle_vertices(centroid, direction, height, base),
    )


def drawn_wedges(frame: Frame) -> list[Wedge]:
    """The wedges of a frame in draw order: every reliable detection with |v_comp| >= 0.5 m/s.

    Draw order is farthest first (ties by index in Frame.radar), so a near wedge paints over a
    far one, as near LiDAR bands paint over far ones.
    """
    ego_speed = frame.telemetry.speed_mps
    wedges = [_wedge(i, det, ego_speed) for i, det in enumerate(frame.radar) if det.drawn]
    wedges.sort(key=lambda w: (-w.range_m, w.index))
    return wedges


def _fill_triangle(image: np.ndarray, vertices, rgb: tuple[int, int, int]) -> None:
    pts = np.array(vertices, dtype=np.int32).reshape(1, 3, 2)
    cv2.fillPoly(image, pts, rgb, lineType=cv2.LINE_8)


def lidar_pixels(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, band index) of the LiDAR points the renderer keeps, from an (N, >=3) x, y, z array.

    Kept: 0.2 <= z <= 3.0 m and horizontal range in [1.5, 50] m. Band index 0..5 by
    horizontal range, half-open, with 50 m itself in the last band. Ranges are compared
    squared against squared edges, exact for points on an edge such as (30, 40).
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"LiDAR points must be an (N, 3) array of x, y, z, got shape {pts.shape}")
    pts = pts.astype(np.float64)
    kept = np.flatnonzero(drawn_lidar_mask(pts))
    x, y = pts[kept, 0], pts[kept, 1]
    r2 = x * x + y * y
    band = np.zeros(r2.shape, dtype=np.int8)
    for edge in BAND_EDGES_M[1:-1]:
        band += r2 >= edge * edge
    u, v = ego_to_pixels(x, y)
    return u, v, band


def _paint_lidar(image: np.ndarray, points: np.ndarray) -> None:
    u, v, band = lidar_pixels(points)
    size, block = R.size_px, R.point_block_px
    # One 3-byte item per pixel: a colour is written as one item, twice as fast as a row.
    pixels = image.reshape(-1, 3).view(_RGB_ITEM).reshape(-1)
    offsets = [(du, dv) for dv in range(block) for du in range(block)]
    # Blocks wholly inside the image are written without bounds checks; the few touching
    # the right or bottom edge are clipped pixel by pixel.
    interior = (u >= 0) & (v >= 0) & (u <= size - block) & (v <= size - block)
    flat = v * size + u
    # Farthest band first, so nearer bands overwrite it. Each write holds one colour, so
    # repeated pixel indices within a write cannot make the result order-dependent.
    for b in range(len(_BAND_ITEMS) - 1, -1, -1):
        item = _BAND_ITEMS[b]
        in_band = band == b
        inner = flat[in_band & interior]
        for du, dv in offsets:
            pixels[inner + (dv * size + du)] = item
        edge = in_band & ~interior
        if edge.any():
            for du, dv in offsets:
                pu, pv = u[edge] + du, v[edge] + dv
                ok = (pu >= 0) & (pu < size) & (pv >= 0) & (pv < size)
                pixels[pv[ok] * size + pu[ok]] = item


def render_bev(frame: Frame, wedges: list[Wedge] | None = None, *, rings: bool = True) -> np.ndarray:
    """The BEV image of a frame: (896, 896, 3) uint8, RGB.

    Draw order (SPEC section 2): black background, range rings, radar wedges, LiDAR points
    (farthest band first, 2 x 2 px blocks whose top-left pixel is the point's pixel, clipped
    at the image edge), ego marker. `wedges` defaults to `drawn_wedges(frame)`; pass that
    list when the caller also needs it (truth), so both read one list. `rings=False` leaves the
    range rings out (the no_rings / blank variants of builders/variants.py; renderer v1 draws them).
    """
    wedges = drawn_wedges(frame) if wedges is None else wedges
    image = np.empty((R.size_px, R.size_px, 3), dtype=np.uint8)
    # Filling by whole rows: broadcasting a 3-byte colour pixel by pixel costs ~8 ms.
    image[...] = np.tile(np.asarray(R.background_rgb, dtype=np.uint8), (R.size_px, 1))
    centre = (R.centre_px, R.centre_px)
    for radius in R.ring_radii_m if rings else ():
        cv2.circle(image, centre, ring_radius_px(radius), R.ring_rgb, R.ring_thickness_px, cv2.LINE_8)
    for wedge in wedges:
        _fill_triangle(image, wedge.vertices_px, wedge.rgb)
    _paint_lidar(image, frame.lidar)
    # Ego marker: apex up, centroid on the ego origin pixel, the same triangle rule as wedges.
    ego = triangle_vertices(centre, (0.0, -1.0), R.ego_height_px, R.ego_base_px)
    _fill_triangle(image, ego, R.ego_rgb)
    return image


# --- PNG encoding -------------------------------------------------------------------------------
# A minimal PNG writer (signature, IHDR, one IDAT, IEND) around zlib-ng's deflate. libpng (through
# OpenCV) spent ~80% of a frame's cost choosing a filter per row and deflating with stock zlib;
# here every row uses filter type 2 (Up), which on a mostly black image with sparse colour gave
# the smallest files of None / Sub / Up (benchmarks/render.py), and numpy computes it for all rows
# in one pass. zlib-ng 2.x hashes with one integer hash on every CPU and its SIMD kernels only find
# the same matches faster, so the bytes are a function of the pixels and the pinned zlib-ng.
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_FILTER_UP = 2  # PNG filter type: each byte minus the byte above it (modulo 256)
PNG_ENCODER = {
    "name": "zlib-ng",
    "python_package": f"zlib-ng {zlib_ng.__version__}",
    "library": f"zlib-ng {zlib_ng_core.ZLIBNG_VERSION}",
    "deflate_level": R.png_compression,
    "filter": "up",
}
PNG_ENCODER_LABEL = (
    f"{PNG_ENCODER['library']} (Python {PNG_ENCODER['python_package']}), "
    f"deflate level {PNG_ENCODER['deflate_level']}, filter Up"
)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC-32 of type + data (stdlib zlib's CRC, the PNG one)."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def png_scanlines(image: np.ndarray) -> np.ndarray:
    """The PNG filtered scanlines of an (H, W, 3) uint8 image: (H, 1 + 3 W) uint8, filter Up.

    Row r is [2, image[r] - image[r - 1] (modulo 256)], the row above the first counting as zero
    (PNG section 9.2); uint8 subtraction wraps modulo 256, exactly the filter's arithmetic.
    """
    height, width, channels = image.shape
    rows = image.reshape(height, width * channels)
    lines = np.empty((height, width * channels + 1), dtype=np.uint8)
    lines[:, 0] = PNG_FILTER_UP
    lines[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=lines[1:, 1:])
    return lines


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB uint8 image: 8-bit truecolour, no interlace, filter Up on every row,
    one IDAT deflated by zlib-ng at level `RENDERER_V1.png_compression` (`PNG_ENCODER`).

    Lossless: any PNG decoder returns exactly `image`. Deterministic: the same pixels give the
    same bytes for the pinned zlib-ng. ValueError for anything but a non-empty (H, W, 3) uint8 array.
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise ValueError(f"encode_png needs an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    height, width = image.shape[:2]
    # bit depth 8, colour type 2 (RGB), compression 0 (deflate), filter method 0, no interlace
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib_ng_core.compress(png_scanlines(image), R.png_compression)
    return b"".join(
        (PNG_SIGNATURE, _png_chunk(b"IHDR", header), _png_chunk(b"IDAT", idat), _png_chunk(b"IEND", b""))
    )


def render_png(frame: Frame) -> bytes:
    """PNG bytes of the frame's BEV image."""
    return encode_png(render_bev(frame))
