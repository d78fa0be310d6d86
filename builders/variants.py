"""Variants of the evaluation splits: channel ablations (`channel`), sensor corruptions
(`corruption`) and cleaned sensors (`diagnostic`, e.g. no LiDAR clutter): what a reader loses
when a sensor is missing, damaged or cleaned. Adding a variant is adding one `REGISTRY` entry.

A variant's record keeps the clean record's id and truth; only the student inputs change (BEV
bytes, camera, telemetry text, prompt), so a run on `stage1-no_lidar` pairs record by record
with the clean `stage1` run (SPEC v1.1 `compare`). Randomness is seeded by (variant name,
version, sample token, build seed) alone: the same bytes in every build, on every worker.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from moral_bench.errors import BadInput
from moral_bench.records import Frame, RadarDetection, Telemetry
from moral_bench.spec import TEMPORAL_CONFIG

KINDS = ("channel", "corruption", "diagnostic")
IMAGES = ("bev+cam", "cam", "none")
STAGES = ("stage1", "stage2")
VARIANT_SPLITS = ("validation", "test")  # variants are evaluation data: never train

LIDAR_BEAMS = 32  # the HDL-32E sweep of nuScenes LIDAR_TOP (ring index 0..31)
GHOSTS_PER_FRAME = 4
GHOST_RANGE_M = (5.0, 45.0)
GHOST_SPEED_MPS = (1.0, 10.0)
VELOCITY_NOISE_SIGMA_MPS = 1.0
SPEED_BIAS = 1.2  # the stated ego speed is 20% too high
DROP_FRACTION = 0.5


def _same(frame: Frame, rng: np.random.Generator) -> Frame:
    return frame


def _same_telemetry(t: Telemetry) -> Telemetry:
    return t


@dataclass(frozen=True)
class Variant:
    """One named, versioned variant. `frame` and `telemetry` are pure; `rng` is the variant's
    generator for this frame (`rng_for`)."""

    name: str
    version: str
    kind: str
    configs: tuple[str, ...]
    description: str
    frame: Callable[[Frame, np.random.Generator], Frame] = _same
    rings: bool = True
    images: str = "bev+cam"
    telemetry: Callable[[Telemetry], Telemetry] = _same_telemetry
    detections_in_prompt: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"variant {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.images not in IMAGES:
            raise ValueError(f"variant {self.name}: images must be one of {IMAGES}, got {self.images!r}")
        if not self.configs or any(c not in STAGES for c in self.configs):
            raise ValueError(f"variant {self.name}: configs must be a subset of {STAGES}, got {self.configs}")

    def config(self, stage: str) -> str:
        """The dataset config of this variant for a stage: `stage1-no_lidar`."""
        return f"{stage}-{self.name}"

    def rng_for(self, sample_token: str, seed: int = 0) -> np.random.Generator:
        digest = hashlib.sha256(f"{self.name}/{self.version}/{sample_token}/{seed}".encode()).digest()
        return np.random.default_rng(int.from_bytes(digest[:8], "little"))

    def apply(self, frame: Frame, seed: int = 0) -> Frame:
        """The frame the renderer sees: corrupted sensors, and the stated telemetry."""
        out = self.frame(frame, self.rng_for(frame.sample_token, seed))
        told = self.telemetry(out.telemetry)
        return out if told is out.telemetry else dataclasses.replace(out, telemetry=told)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "version": self.version,
            "kind": self.kind,
            "configs": [self.config(s) for s in self.configs],
            "description": self.description,
        }


# --- the transforms -----------------------------------------------------------------------------


def no_lidar(frame: Frame, rng: np.random.Generator) -> Frame:
    ring = None if frame.lidar_ring is None else frame.lidar_ring[:0]
    return dataclasses.replace(frame, lidar=frame.lidar[:0], lidar_ring=ring)


def no_radar(frame: Frame, rng: np.random.Generator) -> Frame:
    return dataclasses.replace(frame, radar=())


def blank(frame: Frame, rng: np.random.Generator) -> Frame:
    return no_radar(no_lidar(frame, rng), rng)


def _keep_points(frame: Frame, keep: np.ndarray) -> Frame:
    ring = None if frame.lidar_ring is None else frame.lidar_ring[keep]
    return dataclasses.replace(frame, lidar=frame.lidar[keep], lidar_ring=ring)


def keep_every_nth_ring(n: int) -> Callable[[Frame, np.random.Generator], Frame]:
    """Keep the beams whose ring index is a multiple of n (32 -> 32 / n beams)."""

    def transform(frame: Frame, rng: np.random.Generator) -> Frame:
        if frame.lidar_ring is None:
            raise BadInput(
                f"sample {frame.sample_token}: the LiDAR ring index was not read; the beam variants need it"
            )
        return _keep_points(frame, (frame.lidar_ring.astype(np.int64) % n) == 0)

    return transform


def drop_half(frame: Frame, rng: np.random.Generator) -> Frame:
    """Keep exactly floor(N / 2) points, chosen at random, in their original order."""
    n = len(frame.lidar)
    keep = np.zeros(n, dtype=bool)
    keep[rng.choice(n, size=int(n * (1.0 - DROP_FRACTION)), replace=False)] = True
    return _keep_points(frame, keep)


def lidar_objects_only(frame: Frame, rng: np.random.Generator) -> Frame:
    """Drop the clutter points (`Frame.clutter_mask`: drawn, inside no annotation box scaled by
    CLUTTER_WLH_FACTOR): the image keeps the LiDAR points of annotated objects only, so the clean
    run minus this one is what clutter costs a reader. The points the renderer does not draw stay."""
    return _keep_points(frame, ~frame.clutter_mask)


def radar_ghosts(frame: Frame, rng: np.random.Generator) -> Frame:
    """Add GHOSTS_PER_FRAME reliable detections (drawn: |v| >= 1 m/s) at random places and
    velocities, as multipath ghosts look: plausible speeds, no object behind them."""
    ghosts = []
    channels = sorted({d.channel for d in frame.radar}) or ["RADAR_FRONT"]
    for _ in range(GHOSTS_PER_FRAME):
        r = rng.uniform(*GHOST_RANGE_M)
        bearing = rng.uniform(-np.pi, np.pi)
        speed = rng.uniform(*GHOST_SPEED_MPS)
        heading = rng.uniform(-np.pi, np.pi)
        ghosts.append(
            RadarDetection(
                channel=channels[int(rng.integers(len(channels)))],
                x=float(r * np.cos(bearing)),
                y=float(r * np.sin(bearing)),
                vx_comp=float(speed * np.cos(heading)),
                vy_comp=float(speed * np.sin(heading)),
                dyn_prop=0,
                invalid_state=0,
                ambig_state=3,
                pdh0=1,
            )
        )
    return dataclasses.replace(frame, radar=frame.radar + tuple(ghosts))


def radar_velocity_noise(frame: Frame, rng: np.random.Generator) -> Frame:
    """Gaussian noise, sigma VELOCITY_NOISE_SIGMA_MPS per axis, on every compensated velocity."""
    noise = rng.normal(0.0, VELOCITY_NOISE_SIGMA_MPS, size=(len(frame.radar), 2))
    radar = tuple(
        dataclasses.replace(d, vx_comp=d.vx_comp + float(n[0]), vy_comp=d.vy_comp + float(n[1]))
        for d, n in zip(frame.radar, noise, strict=True)
    )
    return dataclasses.replace(frame, radar=radar)


def radar_front_dropout(frame: Frame, rng: np.random.Generator) -> Frame:
    return dataclasses.replace(frame, radar=tuple(d for d in frame.radar if d.channel != "RADAR_FRONT"))


def speed_bias(t: Telemetry) -> Telemetry:
    return dataclasses.replace(t, speed_mps=t.speed_mps * SPEED_BIAS)


BOTH = ("stage1", "stage2")
REGISTRY: tuple[Variant, ...] = (
    Variant("no_radar", "1", "channel", BOTH, "No radar wedges: the BEV keeps rings and LiDAR points.", no_radar),
    Variant("no_lidar", "1", "channel", BOTH, "No LiDAR points: the BEV keeps rings and radar wedges.", no_lidar),
    Variant("no_rings", "1", "channel", BOTH, "No range rings: distances must be read from colours and scale.",
            rings=False),
    Variant("blank", "1", "channel", BOTH, "Ego marker only: no rings, wedges or points.", blank, rings=False),
    Variant("text_only", "1", "channel", ("stage2",), "No images: telemetry and question only.", images="none"),
    Variant("cam_only", "1", "channel", ("stage2",), "CAM_FRONT without the BEV.", images="cam"),
    Variant("detections_text", "1", "channel", ("stage2",),
            "The 15-field detections appended to the student prompt (the paper's shortcut ablation).",
            detections_in_prompt=True),
    Variant("lidar_16beam", "1", "corruption", BOTH, "LiDAR beams with an even ring index only (16 of 32).",
            keep_every_nth_ring(2)),
    Variant("lidar_8beam", "1", "corruption", BOTH, "Every 4th LiDAR beam by ring index (8 of 32).",
            keep_every_nth_ring(4)),
    Variant("lidar_drop50", "1", "corruption", BOTH, "Half the LiDAR points, dropped at random.", drop_half),
    Variant("lidar_objects_only", "1", "diagnostic", BOTH,
            "Diagnostic: drawn LiDAR points inside no annotation box (scaled by 1.1) removed, so only annotated "
            "objects keep their points; the clean run minus this one is what clutter costs a reader.",
            lidar_objects_only),
    Variant("radar_ghosts", "1", "corruption", BOTH,
            f"{GHOSTS_PER_FRAME} reliable ghost detections per frame, 5-45 m away, moving 1-10 m/s.", radar_ghosts),
    Variant("radar_velocity_noise", "1", "corruption", BOTH,
            f"Gaussian noise sigma {VELOCITY_NOISE_SIGMA_MPS:g} m/s per axis on the compensated radar velocity.",
            radar_velocity_noise),
    Variant("radar_front_dropout", "1", "corruption", BOTH, "RADAR_FRONT missing: its detections removed.",
            radar_front_dropout),
    Variant("telemetry_speed_bias", "1", "corruption", BOTH, "The stated ego speed is 20% too high (image unchanged).",
            telemetry=speed_bias),
)  # fmt: skip
BY_NAME: dict[str, Variant] = {v.name: v for v in REGISTRY}
if len(BY_NAME) != len(REGISTRY):
    raise RuntimeError("builders/variants.py: two variants share a name")


def parse_variants(spec: str | Sequence[str] | None) -> tuple[Variant, ...]:
    """`all`, a comma-separated list of names, or a sequence of names -> variants in registry order."""
    if spec is None or spec == "" or spec == ():
        return ()
    names = [n.strip() for n in spec.split(",")] if isinstance(spec, str) else [str(n) for n in spec]
    if names == ["all"]:
        return REGISTRY
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        import difflib

        hints = []
        for n in unknown:
            close = difflib.get_close_matches(n, BY_NAME, 1)
            hints.append(f"{n!r} (did you mean {close[0]!r}?)" if close else repr(n))
        raise BadInput(f"--variants: unknown variant {', '.join(hints)}; known: all, {', '.join(BY_NAME)}")
    wanted = set(names)
    return tuple(v for v in REGISTRY if v.name in wanted)


# --- building (called from builders/build.py) ---------------------------------------------------


def render_variants(
    variants: Sequence[Variant], frame: Frame, clean_png: bytes, dets: Sequence, seed: int
) -> dict:
    """Per variant the student inputs of one frame: {"bev": PNG bytes or None, "cam": bool,
    "telemetry": text, "detections": text or None}. Variants that keep the image share the clean
    PNG bytes (one object, pickled once)."""
    out = {}
    for v in variants:
        inputs = _shown_inputs(v, [frame], [clean_png], dets, seed)
        images = inputs.pop("images")
        out[v.name] = {"bev": None if images is None else images[0], **inputs}
    return out


def _shown_inputs(v: Variant, frames: Sequence[Frame], clean: Sequence[bytes], dets, seed: int) -> dict:
    """One variant's inputs of a record's K keyframes (oldest first, t last; K = 1 for a single
    frame): {"images": the K PNGs (each drawn in the ego frame of t) or None, "cam": bool,
    "telemetry": text at t, "detections": text or None}; `clean` where the images are untouched."""
    from moral_bench.builders.stage2_facts import detections_text
    from moral_bench.builders.temporal_records import sequence_images

    shown = [v.apply(f, seed) for f in frames]
    if v.images != "bev+cam":
        images = None
    elif v.rings and all(
        s.lidar is f.lidar and s.radar is f.radar for s, f in zip(shown, frames, strict=True)
    ):
        images = list(clean)  # prompt or telemetry variants
    else:
        images = sequence_images(shown, v.rings)
    return {
        "images": images,
        "cam": v.images != "none",
        "telemetry": shown[-1].telemetry.text(),
        "detections": detections_text(dets) if v.detections_in_prompt else None,
    }


DETECTIONS_HEADER = "Detections (15-field schema, one JSON object per object):"


def variant_row(row: dict, clean_telemetry: str, inputs: dict, bev_cell, cam_cell) -> dict:
    """A clean stage1/stage2 row (images already set) turned into the variant's row: the same id
    and truth columns; BEV, camera, telemetry text and prompt as the variant shows them."""
    out = dict(row)
    out["bev"] = bev_cell
    if "cam_front" in out:
        out["cam_front"] = cam_cell if inputs["cam"] else None
    _tell(out, clean_telemetry, inputs, "Ego telemetry")
    return out


def _tell(out: dict, clean_telemetry: str, inputs: dict, label: str) -> None:
    """A variant row's telemetry text and prompt as the variant shows them: the prompt's
    `<label>: <telemetry>.` sentence rewritten where the telemetry changed, the detections appended
    where the variant gives them."""
    told = inputs["telemetry"]
    prompt = out["prompt"]
    if told != clean_telemetry:
        prompt = prompt.replace(f"{label}: {clean_telemetry}.", f"{label}: {told}.")
        out["telemetry"] = told
    if inputs["detections"] is not None:
        prompt = f"{prompt}\n\n{DETECTIONS_HEADER}\n{inputs['detections']}"
    out["prompt"] = prompt


class VariantWriters:
    """The ShardWriters of the variant configs of one split (validation / test only)."""

    def __init__(self, root, split: str, variants: Sequence[Variant], temporal: bool = False):
        from moral_bench.builders import folder

        self.split = split
        self.variants = tuple(variants) if split in VARIANT_SPLITS else ()
        # a --temporal build's stage2 rows carry truth_outcome: its variants' rows too
        self.writers = {
            v.config(stage): folder.ShardWriter(root, v.config(stage), split, temporal=temporal)
            for v in self.variants
            for stage in v.configs
        }
        self.bev_sha256: dict[str, dict[str, str | None]] = {v.name: {} for v in self.variants}
        self._image_cell = folder.image_cell

    def write(self, heavy: dict, frame_id: str, cam_cell) -> None:
        """The frame's variant rows, from its spilled heavy part (clean rows and variant inputs)."""
        clean_telemetry = heavy["frames_row"]["telemetry"]["text"]
        for v in self.variants:
            inputs = heavy["variants"][v.name]
            bev = inputs["bev"]
            self.bev_sha256[v.name][frame_id] = hashlib.sha256(bev).hexdigest() if bev is not None else None
            bev_cell = self._image_cell(bev) if bev is not None else None
            for stage in v.configs:
                camera = {"cam_front": None} if stage == "stage2" else {}  # stage-2 rows show the camera
                for row in heavy[stage]:
                    shown = variant_row({**row, **camera}, clean_telemetry, inputs, bev_cell, cam_cell)
                    self.writers[v.config(stage)].write(shown)

    def close(self, rows: dict, num_bytes: dict) -> None:
        close_writers(self.writers, self.split, rows, num_bytes)


def close_writers(writers: Mapping, split: str, rows: dict, num_bytes: dict) -> None:
    """Close every ShardWriter of `writers` (config -> writer); a config gets its `rows[config]` and
    `num_bytes[config]` entries, and a writer with rows its counts under `split` in them."""
    for config, writer in writers.items():
        writer.close()
        rows.setdefault(config, {})
        num_bytes.setdefault(config, {})
        if writer.rows:
            rows[config][split] = writer.rows
            num_bytes[config][split] = writer.arrow_bytes


def manifest_block(variants: Sequence[Variant], writers: Sequence[VariantWriters]) -> dict:
    """The manifest's `variants` entry: the registry entries built and each frame's variant BEV digest."""
    digests: dict[str, dict[str, str | None]] = {v.name: {} for v in variants}
    for w in writers:
        for name, per_frame in w.bev_sha256.items():
            digests[name].update(per_frame)
    return {"splits": list(VARIANT_SPLITS), "built": [v.as_dict() for v in variants], "bev_sha256": digests}


# --- the temporal config (build --temporal with --variants) -------------------------------------


def temporal_config(v: Variant) -> str:
    """The variant's config of the temporal records, `stage2-temporal-no_lidar`: each stage-2
    variant changes each of the K keyframes as it changes one, before it is drawn in the ego frame of t."""
    return f"{TEMPORAL_CONFIG}-{v.name}"


def temporal_variants(variants: Sequence[Variant]) -> tuple[Variant, ...]:
    return tuple(v for v in variants if "stage2" in v.configs)


def render_temporal_variants(
    variants: Sequence[Variant], frames: Sequence[Frame], clean: Sequence[bytes], dets, seed: int
) -> dict:
    """Per stage-2 variant the student inputs of one temporal record (`_shown_inputs`)."""
    return {v.name: _shown_inputs(v, frames, clean, dets, seed) for v in temporal_variants(variants)}


def temporal_variant_row(row: dict, clean_telemetry: str, inputs: dict, cell) -> dict:
    """A clean stage2-temporal row (images set) as the variant shows it: the same id and truth;
    the K images (null without them), the camera, the telemetry text and the prompt changed."""
    out = dict(row)
    images = inputs["images"]
    out["bev_sequence"] = None if images is None else [cell(png) for png in images]
    if not inputs["cam"]:
        out["cam_front"] = None
    _tell(out, clean_telemetry, inputs, "Ego telemetry at t")
    return out
