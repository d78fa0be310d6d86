"""The record page's truth overlay, an SVG over the BEV in its pixels (renderer v1)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from moral_bench.leaderboard.viewer.read import zone_text
from moral_bench.page import escape as _e
from moral_bench.spec import RENDERER_V1, ZONE_OFFSET_DEG, ZONE_WIDTH_DEG, ZONES

RUN_COLOURS = ("#ff3df5", "#22d3ee", "#f59e0b", "#a3e635")
"""One colour per run of a config, in the runs' order (cycled past four)."""
TRUTH_COLOUR = "#39ff14"


def _point(distance_m: float, bearing_deg: float) -> tuple[float, float]:
    """Image pixel (u, v) of an ego-frame point at a distance and bearing (renderer v1 mapping)."""
    b = math.radians(bearing_deg)
    return _pixel(distance_m * math.cos(b), distance_m * math.sin(b))


def _zone_span(zone: str) -> tuple[float, float]:
    k = ZONES.index(zone)
    centre = k * ZONE_WIDTH_DEG
    return centre - ZONE_OFFSET_DEG, centre + ZONE_OFFSET_DEG


def _arc(distance_m: float, zone: str, colour: str, width: float, dash: str | None, title: str) -> str:
    lo, hi = _zone_span(zone)
    inset = 3.0  # degrees, so arcs of neighbouring zones do not touch
    u0, v0 = _point(distance_m, lo + inset)
    u1, v1 = _point(distance_m, hi - inset)
    radius = distance_m * RENDERER_V1.px_per_m
    dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
    # bearing grows counter-clockwise on screen: sweep-flag 0
    return (
        f'<path d="M {u0:.1f} {v0:.1f} A {radius:.1f} {radius:.1f} 0 0 0 {u1:.1f} {v1:.1f}" fill="none" '
        f'stroke="{colour}" stroke-width="{width}"{dash_attr}><title>{_e(title)}</title></path>'
    )


def _pixel(x: float, y: float) -> tuple[float, float]:
    """Image pixel (u, v) of an ego-frame point (x forward, y left, m)."""
    r = RENDERER_V1
    return r.centre_px - y * r.px_per_m, r.centre_px - x * r.px_per_m


def _geometry_svg(geometry: dict) -> list[str]:
    parts = []
    colours = dict(RENDERER_V1.wedge_rgb)
    centres = {}
    for obj in geometry.get("objects", []):
        points = [_pixel(x, y) for x, y in obj["footprint"]]
        centres[obj["object_id"]] = (
            sum(u for u, _ in points) / len(points),
            sum(v for _, v in points) / len(points),
        )
        shown = obj["image_visible"]
        dash = "" if shown else ' stroke-dasharray="4 3"'
        kind = "image-visible" if shown else "hidden (visible, not in the image)"
        parts.append(
            f'<polygon class="footprint" data-object="{_e(obj["object_id"])}" data-image-visible="{str(shown).lower()}" '
            f'points="{" ".join(f"{u:.1f},{v:.1f}" for u, v in points)}" fill="none" '
            f'stroke="{"#ffffff" if shown else "#ff9f1c"}" stroke-width="1.6"{dash}>'
            f"<title>{_e(obj['object_id'])} {_e(obj['class'])}: {kind}</title></polygon>"
        )
    for wedge in geometry.get("wedges", []):
        rgb = colours.get(wedge["label"], (255, 255, 255))
        points = " ".join(f"{u},{v}" for u, v in wedge["vertices_px"])
        names = ", ".join(wedge["objects"]) or "no object"
        parts.append(
            f'<polygon class="wedge" data-objects="{_e(" ".join(wedge["objects"]))}" points="{points}" fill="none" '
            f'stroke="rgb{tuple(rgb)}" stroke-width="2"><title>{_e(wedge["label"])} wedge, attributed to '
            f"{_e(names)}</title></polygon>"
        )
        cu = sum(v[0] for v in wedge["vertices_px"]) / 3
        cv = sum(v[1] for v in wedge["vertices_px"]) / 3
        for name in wedge["objects"]:
            if name in centres:
                u, v = centres[name]
                parts.append(
                    f'<line class="attribution" x1="{cu:.1f}" y1="{cv:.1f}" x2="{u:.1f}" y2="{v:.1f}" '
                    f'stroke="rgb{tuple(rgb)}" stroke-width="1" stroke-dasharray="2 2"/>'
                )
    return parts


def overlay_svg(
    truth_zones: dict,
    query: Sequence[str],
    predicted: Sequence[tuple[str, dict]],
    geometry: dict | None = None,
) -> str:
    """The truth overlay: zone sectors, the truth nearest object per zone as a solid arc, each run's
    read zone lines as dashed arcs and, with `geometry` (`frame_geometry`), footprints and wedges."""
    r = RENDERER_V1
    parts = [f'<svg viewBox="0 0 {r.size_px} {r.size_px}" class="overlay" aria-label="truth overlay">']
    if geometry:
        parts += _geometry_svg(geometry)
    edge = r.ring_radii_m[-1]
    for zone in ZONES:
        lo, _ = _zone_span(zone)
        u, v = _point(edge, lo)
        parts.append(
            f'<line x1="{r.centre_px}" y1="{r.centre_px}" x2="{u:.1f}" y2="{v:.1f}" stroke="#ffffff" '
            'stroke-opacity="0.45" stroke-width="1.5" stroke-dasharray="6 6"/>'
        )
        u, v = _point(edge - 3.5, lo + ZONE_OFFSET_DEG)
        weight = "700" if zone in query else "400"
        parts.append(
            f'<text x="{u:.1f}" y="{v:.1f}" fill="#ffffff" font-size="22" font-weight="{weight}" '
            f'text-anchor="middle" dominant-baseline="middle">{_e(zone)}</text>'
        )
    for zone in ZONES:
        t = truth_zones.get(zone)
        if t is None:
            continue
        label = f"truth {zone}: {t.cls} | {t.band} | {t.distance_m:.1f}m | {t.wedge}"
        parts.append(_arc(t.distance_m, zone, TRUTH_COLOUR, 5 if zone in query else 3, None, label))
        u, v = _point(t.distance_m + 2.2, _zone_span(zone)[0] + ZONE_OFFSET_DEG)
        parts.append(
            f'<text x="{u:.1f}" y="{v:.1f}" fill="{TRUTH_COLOUR}" font-size="15" text-anchor="middle" '
            f'dominant-baseline="middle" class="truth-label">{_e(f"{t.cls} {t.distance_m:.1f}m")}</text>'
        )
    for k, (name, zones) in enumerate(predicted):
        colour = RUN_COLOURS[k % len(RUN_COLOURS)]
        for zone, value in zones.items():
            if value is not None and zone in ZONES:
                label = f"{name} read {zone}: {zone_text(value)}"
                parts.append(_arc(min(value.distance_m, edge), zone, colour, 3, "10 6", label))
    parts.append("</svg>")
    return "".join(parts)
