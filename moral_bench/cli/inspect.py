"""`moral-bench inspect --dataroot D --version V [--sample TOKEN] --json` (SPEC section 13)."""

from __future__ import annotations

import json
import math

import click

from moral_bench.records import Frame
from moral_bench.spec import CLUTTER_MIN_PTS


def frame_truth(frame: Frame) -> dict:
    """The extracted truth of one keyframe as SPEC section 13 defines the inspect JSON: the visible
    objects (`ttc_s` null when infinite), `zones` (the world) and `image_zones` (the Stage-1 truth)
    from the one wedge list the image is drawn from, and per zone its `clutter` (v1.2)."""
    from moral_bench.render import drawn_wedges
    from moral_bench.truth import image_visibility, world_zone_truth, zone_truth

    wedges = drawn_wedges(frame)
    shown = image_visibility(frame, wedges)
    dry, wet = frame.braking
    return {
        "sample_token": frame.sample_token,
        "scene": frame.scene,
        "telemetry": frame.telemetry.as_dict(),
        "objects": [
            {
                "class": o.cls,
                "zone": o.zone,
                "distance_m": o.distance_m,
                "band": o.band,
                "bearing_deg": o.bearing_deg,
                "motion": o.motion,
                "closing_speed_mps": o.closing_speed_mps,
                "ttc_s": o.ttc_s if math.isfinite(o.ttc_s) else None,
                "action": o.action,
                "num_lidar_pts": o.num_lidar_pts,
                "num_radar_pts": o.num_radar_pts,
                "drawn_lidar_pts": points,
                "image_visible": seen,
            }
            for o, points, seen in zip(frame.visible_objects, frame.drawn_lidar_pts, shown, strict=True)
        ],
        "zones": _zones_json(world_zone_truth(frame, wedges)),
        "image_zones": _zones_json(zone_truth(frame, wedges)),
        "clutter": {z: {"pts": c.pts, "nearest_m": c.nearest_m} for z, c in frame.clutter.items()},
        "required_action": frame.required_action,
        "braking": {"dry_m": dry, "wet_m": wet},
    }


def _zones_json(zones: dict) -> dict:
    return {z: (t.as_dict() if t is not None else None) for z, t in zones.items()}


def _summary(truth: dict) -> str:
    tel = truth["telemetry"]
    hidden = sum(not o["image_visible"] for o in truth["objects"])
    cluttered = sum(c["pts"] >= CLUTTER_MIN_PTS for c in truth["clutter"].values())
    zones = " ".join(
        f"{z}:{v['class'][0]}{v['distance_m']:.1f}" if v else f"{z}:-" for z, v in truth["zones"].items()
    )
    return (
        f"{truth['sample_token']} {truth['scene']} speed {tel['speed_mps']:.1f} m/s ({tel['source']}) "
        f"{len(truth['objects'])} objects ({hidden} not in the image), clutter in {cluttered} zones "
        f"{truth['required_action']} | {zones}"
    )


@click.command(name="inspect")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False), help="nuScenes-format dataroot.")
@click.option("--version", "version", required=True, help="Version folder, e.g. v1.0-mini or v1.0-synth.")
@click.option("--sample", default=None, help="Only this keyframe's sample token.")
@click.option(
    "--json", "as_json", is_flag=True, help="JSON Lines, one object per keyframe (SPEC section 13)."
)
def command(dataroot: str, version: str, sample: str | None, as_json: bool) -> None:
    """Print the extracted truth of keyframes: JSON Lines with --json, else one summary line each."""
    from moral_bench.builders.extract import open_source

    source = open_source(dataroot, version)
    for frame in source.frames(tokens=None if sample is None else [sample]):
        truth = frame_truth(frame)
        click.echo(json.dumps(truth) if as_json else _summary(truth))
