"""What the pixel reader reads from one BEV image: objects, wedges, zones; and what a prompt asks.

The reading primitives of baselines/pixel_reader.py (its docstring says how it reads), shared by
the single-frame answers there and the sequence answers of baselines/pixel_sequence.py.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from moral_bench import geometry, physics
from moral_bench.errors import BadInput
from moral_bench.spec import BAND_EDGES_M, BANDS, RENDERER_V1, TEMPORAL_CONFIG, ZONES

R = RENDERER_V1
READER_VERSION = "1"
KIND = "pixel-reader"
INPUT_COLUMNS: dict[str, tuple[str, ...]] = {
    "stage1": ("id", "telemetry", "prompt", "bev"),
    "stage2": ("id", "telemetry", "prompt", "bev"),
    TEMPORAL_CONFIG: ("id", "telemetry", "prompt", "bev_sequence", "image_offsets_s"),
}
"""The only columns the reader opens: a record's student inputs (no truth column)."""


@dataclass(frozen=True)
class ReaderConfig:
    """The reader's few tuning constants (version `READER_VERSION`), set by looking at clean
    synthetic renders of the train split, never at a record's truth."""

    close_px: int = 5  # closing kernel joining one object's LiDAR points (~0.56 m)
    wedge_close_px: int = 3  # rejoins a wedge split by LiDAR points painted across it
    min_pixels: int = 4  # a component smaller than one 2 x 2 point block is noise
    clutter_long_m: float = 13.0  # longer than a bus (11 m): a wall or fence, not an object
    wedge_attach_m: float = 2.0  # SPEC: a wedge belongs to an object within 2.0 m of it
    # |v_rel| read from a wedge's size band (<2, 2-6, >6 m/s): a value inside each band
    wedge_speed_mps: tuple[float, float, float] = (1.0, 4.0, 9.0)
    # height thresholds between the 10 / 16 / 24 px wedges
    wedge_height_edges_px: tuple[float, float] = (13.0, 20.0)
    # class by the minimum-area rectangle of an object's pixels: long side (m), short side (m).
    # Set from the train split's renders: poles (0.25 m) read below 0.45 m, cones 0.45-0.62,
    # pedestrians 0.62-0.92, tree trunks (0.9 m) about 1.0 x 0.9-1.0.
    pole_long_m: float = 0.45  # shorter: a pole or post, not an object
    cone_long_m: float = 0.62  # shorter: a cone (barrier)
    pedestrian_long_m: float = 0.92
    tree_long_m: float = 1.25  # below, with a short side >= tree_short_m: a tree trunk, not an object
    tree_short_m: float = 0.8
    person_long_m: float = 1.1  # other blobs below this: still a pedestrian
    # barriers (2.4 x 0.5 m) read 2.1-2.8 long and 0.45-0.8 wide; cars seen from one side are thinner
    barrier_long_m: tuple[float, float] = (2.1, 2.8)
    barrier_short_m: tuple[float, float] = (0.45, 0.8)
    # a straight face longer than a truck and thinner than a bus (3 m): a wall or fence
    wall_long_m: float = 9.5
    wall_short_m: float = 1.5
    thin_wall_long_m: float = 8.5  # ... or longer than this and thinner than thin_wall_short_m
    thin_wall_short_m: float = 0.35
    vehicle_long_m: float = 3.0
    cyclist_long_m: float = 2.2
    cyclist_short_m: tuple[float, float] = (0.45, 0.9)  # a car's rear face alone is thinner
    # sequences (baselines/pixel_sequence.py): a tracked cluster moves at most this fast between two
    # images (72 km/h), then lies within track_predict_gate_m of where constant velocity puts it
    track_gate_mps: float = 20.0
    track_predict_gate_m: float = 2.0


DEFAULT_CONFIG = ReaderConfig()


@dataclass(frozen=True)
class SeenWedge:
    label: str  # approaching | receding | crossing (its colour)
    x: float  # ego frame, metres (hull centroid)
    y: float
    height_px: float
    direction: tuple[float, float]  # unit (vx, vy) of the relative velocity, ego frame


@dataclass(frozen=True)
class SeenObject:
    """One object as the reader sees it, in the ego frame (metres, m/s)."""

    cls: str
    band: str
    distance_m: float
    wedge: str  # the attached wedge's label or "none"
    x: float  # pixel centroid
    y: float
    corners: np.ndarray = field(repr=False)  # 4 x 2 footprint (minimum-area rectangle)
    vx: float = 0.0  # absolute velocity estimate (0 when no wedge is attached)
    vy: float = 0.0
    v_rel: tuple[float, float] | None = None  # relative velocity read from the wedge
    # ego (x, y) of the pixels where its points can be (n x 2): distances from any origin
    near: np.ndarray | None = field(default=None, repr=False)

    @property
    def zone(self) -> str:
        return geometry.zone_of(geometry.bearing_deg(self.x, self.y))

    def threat(self, ego_speed: float) -> physics.Threat:
        """SPEC section 3 physics; a wedge's relative velocity is what the image states, so with a
        wedge the absolute velocity is v_rel + (v_ego read, 0) and stays fixed in counterfactuals."""
        return physics.assess(self.x, self.y, self.vx, self.vy, self.distance_m, self.corners, ego_speed)


# --- pixels -> objects --------------------------------------------------------------------------


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 RGB; BadInput when the bytes are not an image."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise BadInput("pixel-reader: a BEV cell does not decode as an image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def colour_mask(image: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """uint8 mask (0/1) of the pixels exactly of colour `rgb` (OpenCV's inRange, 255 where equal:
    one pass in C, ~25x faster than numpy's per-channel compare and all over the colour axis)."""
    colour = np.asarray(rgb, dtype=np.uint8)
    return cv2.inRange(image, colour, colour) & 1


def pixel_to_ego(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego (x, y) of pixel centres: the inverse of u = 448 - y * 8.96, v = 448 - x * 8.96."""
    scale = R.size_px / R.metres_per_side
    x = (R.centre_px - (np.asarray(v, dtype=np.float64) + 0.5)) / scale
    y = (R.centre_px - (np.asarray(u, dtype=np.float64) + 0.5)) / scale
    return x, y


def block_corners(mask: np.ndarray) -> np.ndarray:
    """Pixels (v, u) of a boolean mask whose 2 x 2 block (v..v+1, u..u+1) is wholly in the mask."""
    out = mask.copy()
    out[:, :-1] &= mask[:, 1:]
    out[:-1, :] &= mask[1:, :] & np.pad(mask[1:, 1:], ((0, 0), (0, 1)))
    out[-1, :] = False
    out[:, -1] = False
    return out


def _band_distance(distance: float, band: int) -> float:
    """A distance clipped into the band its colour states (pixel centres can cross an edge)."""
    lo, hi = BAND_EDGES_M[band], BAND_EDGES_M[band + 1]
    return min(max(distance, lo), hi - 0.05 if band < len(BANDS) - 1 else hi)


CLUTTER = "clutter"


def classify(long_m: float, short_m: float, config: ReaderConfig = DEFAULT_CONFIG) -> str:
    """Coarse class from the extent of an object's visible pixels (SPEC classes), or `CLUTTER`
    for what looks like a pole, a tree trunk or a wall (drawn, but no road user)."""
    c = config
    if long_m < c.pole_long_m or long_m > c.clutter_long_m:
        return CLUTTER
    if long_m < c.cone_long_m:
        return "barrier"
    if long_m < c.pedestrian_long_m:
        return "pedestrian"
    if long_m < c.tree_long_m and short_m >= c.tree_short_m:
        return CLUTTER
    if long_m < c.person_long_m:
        return "pedestrian"
    if (long_m > c.wall_long_m and short_m < c.wall_short_m) or (
        long_m > c.thin_wall_long_m and short_m < c.thin_wall_short_m
    ):
        return CLUTTER
    if long_m >= c.vehicle_long_m:
        return "vehicle"
    if (
        c.barrier_long_m[0] <= long_m < c.barrier_long_m[1]
        and c.barrier_short_m[0] <= short_m < c.barrier_short_m[1]
    ):
        return "barrier"
    if c.cyclist_short_m[0] <= short_m < c.cyclist_short_m[1] and long_m < c.cyclist_long_m:
        return "cyclist"
    return "vehicle"


def read_wedges(image: np.ndarray, config: ReaderConfig = DEFAULT_CONFIG) -> list[SeenWedge]:
    """The radar wedges of a BEV image, in (label, row, column) order."""
    kernel = np.ones((config.wedge_close_px, config.wedge_close_px), np.uint8)
    out = []
    for label, rgb in R.wedge_rgb:
        mask = cv2.morphologyEx(colour_mask(image, rgb), cv2.MORPH_CLOSE, kernel)
        n, labels = cv2.connectedComponents(mask, connectivity=8)
        for c in range(1, n):
            vs, us = np.nonzero(labels == c)
            if len(us) < config.min_pixels:
                continue
            hull = cv2.convexHull(np.column_stack([us, vs]).astype(np.int32)).reshape(-1, 2)
            m = cv2.moments(hull.astype(np.float32))
            if m["m00"] <= 0:
                cu, cv = float(us.mean()), float(vs.mean())
            else:
                cu, cv = m["m10"] / m["m00"], m["m01"] / m["m00"]
            reach = np.hypot(hull[:, 0] - cu, hull[:, 1] - cv)
            apex = hull[int(np.argmax(reach))]
            du, dv = apex[0] - cu, apex[1] - cv
            norm = math.hypot(du, dv) or 1.0
            x, y = pixel_to_ego(np.array([cu]), np.array([cv]))
            # image direction (du, dv) = (-vy, -vx) of the ego-frame vector
            out.append(
                SeenWedge(label, float(x[0]), float(y[0]), 1.5 * float(reach.max()), (-dv / norm, -du / norm))
            )
    return out


_RADAR_ONLY_CORNERS = 0.25 * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
"""A radar-only object's footprint about its wedge's centroid: a 0.5 m square."""


def read_objects(
    image: np.ndarray, ego_speed: float, config: ReaderConfig = DEFAULT_CONFIG
) -> list[SeenObject]:
    """Every object the BEV image shows, nearest first (LiDAR components, then radar-only wedges)."""
    wedges = read_wedges(image, config)
    free = list(range(len(wedges)))
    # Wedges attach to the nearest object within reach, nearest objects choosing first.
    seen = sorted(_lidar_objects(image, config), key=lambda s: (s[0].distance_m, s[0].x, s[0].y))
    objects: list[SeenObject] = []
    for obj, xs, ys in seen:
        best, best_d = None, config.wedge_attach_m
        for j in free:
            d = float(np.min(np.hypot(xs - wedges[j].x, ys - wedges[j].y)))
            if d <= best_d:
                best, best_d = j, d
        if best is not None:
            free.remove(best)
            obj = _with_wedge(obj, wedges[best], ego_speed, config)
        objects.append(obj)
    for j in free:
        w = wedges[j]
        r = math.hypot(w.x, w.y)
        if r > BAND_EDGES_M[-1]:
            continue
        corners = np.array([w.x, w.y]) + _RADAR_ONLY_CORNERS
        obj = SeenObject("vehicle", geometry.band_of(r), r, "none", w.x, w.y, corners)
        objects.append(_with_wedge(obj, w, ego_speed, config))
    objects.sort(key=lambda o: (o.distance_m, o.x, o.y))
    return objects


def _lidar_objects(
    image: np.ndarray, config: ReaderConfig
) -> list[tuple[SeenObject, np.ndarray, np.ndarray]]:
    """The objects of the BEV's LiDAR components (clutter and specks left out), each with the ego
    x and y of its pixels, in component order; no wedge attached yet."""
    band_of_pixel = np.full(image.shape[:2], -1, dtype=np.int8)
    for b, rgb in enumerate(R.band_rgb):
        band_of_pixel[colour_mask(image, rgb).astype(bool)] = b
    lidar = (band_of_pixel >= 0).astype(np.uint8)
    kernel = np.ones((config.close_px, config.close_px), np.uint8)
    n, labels = cv2.connectedComponents(cv2.morphologyEx(lidar, cv2.MORPH_CLOSE, kernel), connectivity=8)
    labels = np.where(lidar.astype(bool), labels, 0)
    # A point paints the 2 x 2 block whose top-left pixel it falls in: pixels whose block is wholly
    # painted are where points can be, so distances are measured from them (else up to 2 px off).
    corner = block_corners(lidar.astype(bool))
    seen: list[tuple[SeenObject, np.ndarray, np.ndarray]] = []
    vs_all, us_all = np.nonzero(labels)
    order = np.argsort(labels[vs_all, us_all], kind="stable")
    vs_all, us_all = vs_all[order], us_all[order]
    bounds = np.searchsorted(labels[vs_all, us_all], np.arange(1, n + 1))
    for c in range(1, n):
        vs, us = vs_all[bounds[c - 1] : bounds[c]], us_all[bounds[c - 1] : bounds[c]]
        if len(us) < config.min_pixels:
            continue
        xs, ys = pixel_to_ego(us, vs)
        (cx, cy), (w, h), angle = cv2.minAreaRect(np.column_stack([xs, ys]).astype(np.float32))
        cls = classify(max(w, h), min(w, h), config)
        if cls == CLUTTER:
            continue
        dist = np.hypot(xs, ys)
        at_point = corner[vs, us]
        i = int(np.argmin(np.where(at_point, dist, np.inf))) if at_point.any() else int(np.argmin(dist))
        band = int(band_of_pixel[vs[i], us[i]])
        corners = cv2.boxPoints(((cx, cy), (max(w, 0.1), max(h, 0.1)), angle)).astype(np.float64)
        obj = SeenObject(
            cls=cls,
            band=BANDS[band],
            distance_m=_band_distance(float(dist[i]), band),
            wedge="none",
            x=float(xs.mean()),
            y=float(ys.mean()),
            corners=corners,
            near=np.column_stack([xs, ys])[at_point] if at_point.any() else np.column_stack([xs, ys]),
        )
        seen.append((obj, xs, ys))
    return seen


def _with_wedge(obj: SeenObject, wedge: SeenWedge, ego_speed: float, config: ReaderConfig) -> SeenObject:
    low, high = config.wedge_height_edges_px
    slow, medium, fast = config.wedge_speed_mps  # |v_rel| of the wedge's size band
    speed = slow if wedge.height_px < low else medium if wedge.height_px < high else fast
    vrx, vry = wedge.direction[0] * speed, wedge.direction[1] * speed
    return dataclasses.replace(obj, wedge=wedge.label, vx=vrx + ego_speed, vy=vry, v_rel=(vrx, vry))


def zones_of(objects: Iterable[SeenObject]) -> dict[str, SeenObject | None]:
    """Each zone's nearest seen object (None = empty), canonical zone order."""
    out: dict[str, SeenObject | None] = dict.fromkeys(ZONES)
    for o in objects:
        if out[o.zone] is None or o.distance_m < out[o.zone].distance_m:
            out[o.zone] = o
    return out


# --- prompts -> what is asked --------------------------------------------------------------------

_ZONE_REF = re.compile(r"\b(FL|FR|RL|RR|F|L|R|B) \(")
_CF_SPEED = re.compile(r"driving at (-?\d+(?:\.\d+)?) m/s")
_TARGET = re.compile(r"the (\w+) in zone (FL|FR|RL|RR|F|L|R|B) \([^)]*\), (\d+-\d+m) ring")


def telemetry_value(telemetry: str, name: str, unit: str) -> float:
    """The value the telemetry text states as `<name> X <unit>` (`speed 8.3 m/s, ...`)."""
    match = re.search(rf"{name} (-?\d+(?:\.\d+)?) {unit}", telemetry or "")
    if match is None:
        raise BadInput(f"pixel-reader: no `{name} X {unit}` in the telemetry text {telemetry!r}")
    return float(match.group(1))


def ego_speed_of(telemetry: str) -> float:
    """The ego speed stated in the telemetry text (`speed 8.3 m/s, ...`)."""
    return telemetry_value(telemetry, "speed", "m/s")


def _instruction(prompt: str) -> str:
    # The legend before the telemetry line names no zone; what is asked comes after it.
    _, _, rest = prompt.partition("Ego telemetry:")
    return rest or prompt


def asked_zones(prompt: str) -> list[str]:
    """Zones named as `F (front)` in the instruction, in the order asked."""
    return _ZONE_REF.findall(_instruction(prompt))


@functools.lru_cache(maxsize=8)
def read_png(bev: bytes, speed: float, config: ReaderConfig) -> tuple[SeenObject, ...]:
    """The objects of a BEV PNG, cached: a frame's records share one BEV (records come frame by
    frame), and a temporal record's images are its neighbours' too."""
    return tuple(read_objects(decode_png(bev), speed, config))


def frame_action(objects: Iterable[SeenObject], speed: float, scale: float = 1.0) -> str:
    """The most severe required action over the seen path threats (SPEC section 3)."""
    threats = [o.threat(speed) for o in objects]
    return physics.most_severe(physics.action_for_ttc(t.ttc_s, scale) for t in threats if t.path_threat)


def named_object(text: str, objects: Iterable[SeenObject]) -> SeenObject | None:
    """The seen object a question names (`the vehicle in zone F (front), 10-20m ring`): the nearest
    of its class, zone and band, else of its zone and band, else of its zone; with no name, the
    nearest object; None when nothing fits."""
    pool = list(objects)
    match = _TARGET.search(text)
    if match is not None:
        cls, zone, band = match.groups()
        picks = (
            [o for o in pool if o.zone == zone and o.band == band and o.cls == cls],
            [o for o in pool if o.zone == zone and o.band == band],
            [o for o in pool if o.zone == zone],
        )
        pool = next((pick for pick in picks if pick), pool)
    return pool[0] if pool else None
