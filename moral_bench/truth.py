"""Zone truth (SPEC sections 1 and 6): per zone, what the BEV image shows, and the world.

Image truth (`zone_truth`, the Stage-1 and Q2 truth) is each zone's nearest IMAGE-VISIBLE
object (v1.1): a visible object with at least one drawn LiDAR point inside its box
(`Frame.drawn_lidar_pts`) or a drawn radar wedge attributed to it. The world
(`world_zone_truth`, inspect's `zones` and the frames config's `world_zones`) is each zone's
nearest visible object, image-visible or not; physics, actions, TTC, threats and detections
stay over visible objects. The wedges come from the very list the renderer draws
(`render.drawn_wedges`), so truth and pixels cannot disagree. What the image draws outside every
annotation box is clutter (`Frame.clutter`, v1.2): stored beside the truth, never part of it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from moral_bench.detections import nearest_within
from moral_bench.records import Frame, Object, ZoneTruth
from moral_bench.render import Wedge, drawn_wedges
from moral_bench.spec import WEDGE_ASSOCIATION_M, WEDGES, ZONES

__all__ = ["associated_wedge", "image_visibility", "world_zone_truth", "zone_truth"]

NO_WEDGE = WEDGES[-1]  # "none"


def associated_wedge(obj: Object, wedges: Sequence[Wedge]) -> Wedge | None:
    """The nearest drawn wedge whose centroid (the detection's ego-frame position) lies within
    2.0 m (inclusive) of the object's footprint; ties by the lower index in Frame.radar."""
    ordered = sorted(wedges, key=lambda w: w.index)
    nearest = nearest_within(obj, [(w.detection.x, w.detection.y) for w in ordered], WEDGE_ASSOCIATION_M)
    return None if nearest is None else ordered[nearest]


def image_visibility(frame: Frame, wedges: Sequence[Wedge] | None = None) -> tuple[bool, ...]:
    """Per visible object (`Frame.visible_objects` order): is it image-visible (SPEC section 1),
    i.e. has a drawn LiDAR point inside its box or an associated drawn wedge? The wedge search
    runs only for objects without a drawn point."""
    wedges = drawn_wedges(frame) if wedges is None else wedges
    return tuple(
        points >= 1 or associated_wedge(obj, wedges) is not None
        for obj, points in zip(frame.visible_objects, frame.drawn_lidar_pts, strict=True)
    )


def _nearest_per_zone(objects: Iterable[Object], wedges: Sequence[Wedge]) -> dict[str, ZoneTruth | None]:
    """All eight zones in canonical order: the first object of each zone (callers pass objects
    nearest first), or None when none falls in the zone."""
    nearest: dict[str, Object] = {}
    for obj in objects:
        nearest.setdefault(obj.zone, obj)
    return {zone: _zone_truth(nearest[zone], wedges) if zone in nearest else None for zone in ZONES}


def _zone_truth(obj: Object, wedges: Sequence[Wedge]) -> ZoneTruth:
    wedge = associated_wedge(obj, wedges)
    label = NO_WEDGE if wedge is None else wedge.label
    return ZoneTruth(obj.cls, obj.band, obj.distance_m, obj.motion, label, obj.token)


def zone_truth(frame: Frame, wedges: Sequence[Wedge] | None = None) -> dict[str, ZoneTruth | None]:
    """Image truth of all eight zones in canonical order: the Stage-1 and Q2 truth (SPEC section
    6, v1.1). A zone's truth is its nearest image-visible object (distance ties to the lower
    annotation token), or None when the image shows nothing there, even if a visible object (seen
    only by radar without a drawn wedge, or only by LiDAR points the renderer drops) lies in it.
    `wedges` defaults to `render.drawn_wedges(frame)`; pass the list the image was drawn from.
    """
    wedges = drawn_wedges(frame) if wedges is None else wedges
    shown = image_visibility(frame, wedges)
    return _nearest_per_zone(
        (obj for obj, seen in zip(frame.visible_objects, shown, strict=True) if seen), wedges
    )


def world_zone_truth(frame: Frame, wedges: Sequence[Wedge] | None = None) -> dict[str, ZoneTruth | None]:
    """The world per zone, all eight zones in canonical order: the nearest VISIBLE object
    (image-visible or not), or None. Same fields and tie rule as `zone_truth`; the wedge label
    is that object's associated drawn wedge (`none` when it has none)."""
    wedges = drawn_wedges(frame) if wedges is None else wedges
    return _nearest_per_zone(frame.visible_objects, wedges)
