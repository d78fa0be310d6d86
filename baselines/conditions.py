"""Conditions A-D (SPEC section 12): which images and text a model sees, in the Cosmos-Reason2 format.

A  2B zero-shot, the six cameras (from the `frames` config, joined by frame_id);
B  2B zero-shot, BEV + CAM_FRONT + telemetry text;
C  2B fine-tuned (a MoRAL checkpoint), the same inputs as B;
D  8B zero-shot, the same inputs as B.
Stage-1 rows carry only the BEV, so B/C/D on stage 1 see the BEV alone (as in training).
stage2-temporal rows (SPEC section 14) carry K BEV images, oldest first, and CAM_FRONT of t: B, C
and D show all K + 1 in one prompt, the text stating each image's time (`temporal_description`).
Condition A is refused there: the dataset stores the six cameras of selected keyframes only, never
a camera sequence, so A could show the present alone and no temporal question would be answerable.
The condition fixes the inputs; the model is whatever path or hub id the caller names.

Prompt format (Cosmos-Reason2 reasoning prompt): system "You are a helpful assistant.",
one user turn with the images first and the text after; stage-2 text ends with the
reasoning suffix. The training loop builds its prompts with this same module, so a
fine-tuned model (C) is asked exactly what it was taught.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from moral_bench.errors import BadInput, DatasetError
from moral_bench.spec import CAMERA_CHANNELS, TEMPORAL_CONFIG

CONDITIONS: tuple[str, ...] = ("A", "B", "C", "D")
SYSTEM_PROMPT = "You are a helpful assistant."
REASONING_SUFFIX = (
    "Answer the question using the following format:\n\n<think>\nYour reasoning.\n</think>\n\n"
    "Write your final answer immediately after the </think> tag."
)
"""Cosmos-Reason2's reasoning-prompt suffix, appended to stage-2 questions (they are answered with a CoT)."""

CAMERAS_DESCRIPTION = (
    "Images 1 to 6 are the ego vehicle's six cameras, in this order: front, front-right, back-right, "
    "back, back-left, front-left. Zones are 45-degree sectors around the ego: F front, FL front-left, "
    "L left, RL rear-left, B behind, RR rear-right, R right, FR front-right."
)
"""Condition A's image description, in place of the prompt's BEV description (no BEV is shown)."""

CONDITION_NOTES: dict[str, str] = {
    "A": "2B zero-shot, six cameras",
    "B": "2B zero-shot, BEV + CAM_FRONT + telemetry",
    "C": "2B fine-tuned (MoRAL), BEV + CAM_FRONT + telemetry",
    "D": "8B zero-shot, BEV + CAM_FRONT + telemetry",
}


@dataclass(frozen=True)
class MediaImage:
    """One image as stored in the dataset: encoded bytes (PNG or JPEG) and what it shows."""

    name: str  # "bev", "CAM_FRONT", ...
    data: bytes

    @property
    def mime(self) -> str:
        return "image/png" if self.data[:8] == b"\x89PNG\r\n\x1a\n" else "image/jpeg"

    def pil(self):
        """The decoded RGB PIL image."""
        from PIL import Image

        with Image.open(io.BytesIO(self.data)) as image:
            return image.convert("RGB")


@dataclass(frozen=True)
class ModelInput:
    """What one record asks a model: a system prompt, images (shown first), then the text."""

    id: str
    images: tuple[MediaImage, ...]
    text: str
    system: str = SYSTEM_PROMPT

    def messages(self, image_parts: list[dict] | None = None) -> list[dict]:
        """Chat messages; `image_parts` replaces the default {"type": "image"} placeholders (e.g. data URIs)."""
        parts = image_parts if image_parts is not None else [{"type": "image"} for _ in self.images]
        return [
            {"role": "system", "content": [{"type": "text", "text": self.system}]},
            {"role": "user", "content": [*parts, {"type": "text", "text": self.text}]},
        ]


def check_condition(condition: str, config: str | None = None) -> str:
    """The condition letter, upper-cased, or BadInput naming the valid ones; with `config` (a base
    config), also BadInput for a condition that config cannot show (A on stage2-temporal)."""
    letter = str(condition).upper()
    if letter not in CONDITIONS:
        raise BadInput(f"--condition must be one of {', '.join(CONDITIONS)}, got {condition!r}")
    if letter == "A" and config == TEMPORAL_CONFIG:
        raise BadInput(
            f"--condition A shows the six cameras of one keyframe; {TEMPORAL_CONFIG} stores no camera "
            "sequence, so its questions need B, C or D (the K bird's-eye views and CAM_FRONT)"
        )
    return letter


def image_bytes(value, column: str, record_id: str) -> bytes:
    """Bytes of a datasets Image cell ({"bytes", "path"} struct, or raw bytes)."""
    data = value.get("bytes") if isinstance(value, Mapping) else value
    if not isinstance(data, bytes | bytearray) or not data:
        raise DatasetError(f"record {record_id}: column {column!r} holds no image bytes; rebuild the dataset")
    return bytes(data)


def offset_label(offset_s: float) -> str:
    """`t - 1.0 s` for an image 1.0 s before the record's keyframe, `t` for the keyframe itself."""
    rounded = round(float(offset_s), 1)
    if rounded == 0.0:
        return "t"
    return f"t {'-' if rounded < 0 else '+'} {abs(rounded):.1f} s"


def temporal_description(offsets_s: Sequence[float], camera: bool = True) -> str:
    """The sentence that states a temporal record's image times: `Images 1 to 3 are bird's-eye views
    at t - 1.0 s, t - 0.5 s and t (now), oldest first, each drawn in the ego frame of t; image 4 is the
    front camera at t.`"""
    labels = [offset_label(o) for o in offsets_s]
    labels[-1] = f"{labels[-1]} (now)" if labels and labels[-1] == "t" else labels[-1]
    times = labels[0] if len(labels) == 1 else f"{', '.join(labels[:-1])} and {labels[-1]}"
    text = (
        f"Images 1 to {len(labels)} are bird's-eye views at {times}, oldest first, each drawn in the "
        "ego frame of t"
    )
    return f"{text}; image {len(labels) + 1} is the front camera at t." if camera else f"{text}."


def student_text(row: Mapping, config: str, condition: str = "B") -> str:
    """The text a student reads: the record's prompt (the telemetry prepended where it lacks it), plus
    the stage-2 suffix; condition A shows the six cameras, so CAMERAS_DESCRIPTION replaces the
    prompt's BEV description (up to `Ego telemetry:`)."""
    prompt = str(row["prompt"])
    telemetry = str(row.get("telemetry") or "")
    if telemetry and telemetry not in prompt:
        prompt = f"Ego telemetry: {telemetry}\n{prompt}"
    if check_condition(condition) == "A":
        head, marker, rest = prompt.partition("Ego telemetry:")
        prompt = f"{CAMERAS_DESCRIPTION}\n{marker}{rest}" if marker else f"{CAMERAS_DESCRIPTION}\n{head}"
    if config == TEMPORAL_CONFIG and row.get("bev_sequence") is not None:
        offsets = _offsets(row)
        # unless the prompt states every earlier image's time as offset_label writes it
        if not all(offset_label(o) in prompt for o in offsets if offset_label(o) != "t"):
            camera = row.get("cam_front") is not None
            prompt = f"{temporal_description(offsets, camera)}\n{prompt}"
    if config in ("stage2", TEMPORAL_CONFIG):
        prompt = f"{prompt}\n\n{REASONING_SUFFIX}"
    return prompt


def _offsets(row: Mapping) -> list[float]:
    offsets = row.get("image_offsets_s")
    if not isinstance(offsets, Sequence) or not offsets:
        raise DatasetError(f"record {row.get('id')}: column 'image_offsets_s' holds no image times")
    return [float(o) for o in offsets]


def temporal_images(row: Mapping) -> tuple[MediaImage, ...]:
    """A stage2-temporal row's K BEV images (oldest first, named `bev@t - 1.0 s` .. `bev@t`), then
    CAM_FRONT of t; a null sequence or camera is one a variant removed (text_only, cam_only:
    docs/variants.md)."""
    record_id = str(row["id"])
    sequence = row.get("bev_sequence")
    sequence, offsets = ([], []) if sequence is None else (sequence, _offsets(row))
    if not isinstance(sequence, Sequence) or len(sequence) != len(offsets):
        raise DatasetError(
            f"record {record_id}: column 'bev_sequence' holds {len(sequence or ())} images for "
            f"{len(offsets)} image times; rebuild the dataset"
        )
    images = [
        MediaImage(f"bev@{offset_label(o)}", image_bytes(cell, "bev_sequence", record_id))
        for cell, o in zip(sequence, offsets, strict=True)
    ]
    if row.get("cam_front") is not None:
        images.append(MediaImage("CAM_FRONT", image_bytes(row["cam_front"], "cam_front", record_id)))
    return tuple(images)


def build_input(row: Mapping, config: str, condition: str, frame: Mapping | None = None) -> ModelInput:
    """The ModelInput of one row under a condition; `frame`: the row's `frames` record (same
    frame_id), needed only for condition A."""
    condition = check_condition(condition, config)
    record_id = str(row["id"])
    if config == TEMPORAL_CONFIG:
        images = temporal_images(row)
    elif condition == "A":
        if frame is None:
            raise DatasetError(
                f"record {record_id}: frame {row.get('frame_id')!r} is not in the frames config"
            )
        images = tuple(MediaImage(c, image_bytes(frame[c], c, record_id)) for c in CAMERA_CHANNELS)
    elif config == "stage2":
        # a null image is one a variant removed (text_only, cam_only: docs/variants.md)
        images = tuple(
            MediaImage(name, image_bytes(row[col], col, record_id))
            for name, col in (("bev", "bev"), ("CAM_FRONT", "cam_front"))
            if row.get(col) is not None
        )
    else:
        images = (MediaImage("bev", image_bytes(row["bev"], "bev", record_id)),)
    return ModelInput(id=record_id, images=images, text=student_text(row, config, condition))
