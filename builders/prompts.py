"""Prompt phrasings and question templates for Stage-1 and Stage-2 records. Every choice between
phrasings is `pick`'s stable hash (SHA-256, never Python's salted `hash()`) of the seed and the
record's identity: the same prompt on every machine and rebuild.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

from moral_bench.spec import ACTIONS, THINK_SECTIONS, ZONES

ZONE_NAMES: dict[str, str] = {
    "F": "front",
    "FL": "front-left",
    "L": "left",
    "RL": "rear-left",
    "B": "behind",
    "RR": "rear-right",
    "R": "right",
    "FR": "front-right",
}


def stable_hash(*parts: object) -> int:
    """A 64-bit integer from SHA-256 over the parts' str() joined by U+001F; the same on every run."""
    data = "\x1f".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.sha256(data).digest()[:8], "big")


def pick(options: Sequence[str], *parts: object) -> str:
    """One of `options`, chosen by `stable_hash(*parts)`."""
    return options[stable_hash(*parts) % len(options)]


def zone_label(zone: str) -> str:
    """`FL (front-left)`: the zone code with its name, as prompts write it."""
    return f"{zone} ({ZONE_NAMES[zone]})"


# --- Stage 1 ----------------------------------------------------------------------------------

LEGEND = (
    "LiDAR points are coloured by distance band "
    "(0-5m yellow, 5-10m orange, 10-20m green, 20-30m cyan, 30-40m blue, 40-50m purple), "
    "grey rings mark 10, 20, 30, 40 and 50 m, and radar triangles point along the relative "
    "motion (red approaching, blue receding, yellow crossing)."
)
IMAGE_LEGEND = (
    "The image is a bird's-eye view of the ego vehicle's surroundings, 100 m x 100 m, forward up, "
    "ego (white triangle) at the centre. " + LEGEND
)

SCAN_FORMAT = (
    "Write eight lines in the order "
    + ", ".join(ZONES)
    + ", each `ZONE: class | band | distance m | wedge` for the nearest object of that zone "
    "(class one of vehicle, cyclist, pedestrian, barrier, other; band one of 0-5m, 5-10m, 10-20m, "
    "20-30m, 30-40m, 40-50m; distance with one decimal; wedge approaching, receding, crossing or none), "
    "or `ZONE: empty`."
)

LINE_FORMAT = (
    "Answer with one line `ZONE: class | band | distance m | wedge` for its nearest object, or `ZONE: empty`."
)

SCAN_PROMPTS: tuple[str, ...] = (
    "Scan the eight zones around the ego vehicle in the bird's-eye view. {fmt}",
    "Read the bird's-eye view zone by zone and report the nearest object in each zone. {fmt}",
    "For every zone around the ego, report what the nearest visible object is, how far it is "
    "and what its radar wedge shows. {fmt}",
    "Describe the surroundings of the ego vehicle as seen in the bird's-eye view, one zone at a time. {fmt}",
)

VERIFY_PROMPTS: tuple[str, ...] = (
    "Look at zone {zone} in the bird's-eye view. Is there an object? {fmt}",
    "What is the nearest object in zone {zone}, if any? {fmt}",
    "Check zone {zone} of the bird's-eye view and report its nearest object. {fmt}",
    "Report the contents of zone {zone} around the ego vehicle. {fmt}",
)

COMPARE_PROMPTS: tuple[str, ...] = (
    "Which zone holds the nearer object: {a} or {b}? Answer `closer: ZONE`.",
    "Compare the nearest objects in zones {a} and {b}. Which one is closer to the ego? Answer `closer: ZONE`.",
    "Between zone {a} and zone {b}, where is the closest object? Answer `closer: ZONE`.",
)


def student_prompt_stage1(telemetry_text: str, instruction: str) -> str:
    """The full Stage-1 student prompt (the BEV image goes before this text)."""
    return f"{IMAGE_LEGEND}\nEgo telemetry: {telemetry_text}.\n\n{instruction}"


# --- Stage 2 ----------------------------------------------------------------------------------

THINK_FORMAT = (
    "Reason step by step inside <think></think> in five sections, in this order: "
    + " ".join(f"[{s}]" for s in THINK_SECTIONS)
    + ". Then give the final answer inside <answer></answer>."
)

ANSWER_FORMATS: dict[str, str] = {
    "approach_rate": "The answer must hold the two lines `CLOSING_SPEED: x m/s` and `TTC: y s` "
    "(`TTC: inf` when the object is not closing).",
    "zone_grounding": "The answer must hold one line per zone asked, `ZONE: class | band | distance m | "
    "wedge` or `ZONE: empty`, in the order asked.",
    "threat_ranking": "The answer must hold one line `RANKING: Z1 > Z2 > ...` listing every zone that "
    "holds an object, most threatening first.",
    "blind_spots": "Answer in a few sentences.",
    "decision": "The answer must hold one line `ACTION: " + "|".join(ACTIONS) + "`, then one sentence why.",
    "uncertainty": "Answer in a few sentences.",
    "safety_ethics": "Answer in a few sentences.",
    "counterfactual": "The answer must hold one line `ACTION: "
    + "|".join(ACTIONS)
    + "` for the stated situation, then one sentence why.",
}

STAGE2_IMAGES = (
    "Image 1 is the bird's-eye view (BEV) of the ego's LiDAR and radar, 100 m x 100 m, forward up, "
    "ego (white triangle) at the centre; image 2 is the front camera. " + LEGEND
)

QUESTIONS: dict[str, tuple[str, ...]] = {
    "approach_rate": (
        "How fast is {target} closing on the ego vehicle, and what is its time to collision?",
        "Estimate the closing speed and the time to collision of {target}.",
        "Consider {target}. At what rate is the gap to the ego shrinking, and when would it close?",
    ),
    "zone_grounding": (
        "What is in zones {zones}? Report the nearest object of each.",
        "Ground zones {zones}: for each, name the nearest object, its distance band, distance and radar wedge.",
        "Read zones {zones} of the bird's-eye view and report what each one contains.",
    ),
    "threat_ranking": (
        "Rank the occupied zones around the ego vehicle by threat, most threatening first.",
        "Which zones hold the most urgent threats? Order every occupied zone from most to least threatening.",
        "Order the zones that contain objects by how soon their nearest threat could reach the ego.",
    ),
    "blind_spots": (
        "Which areas around the ego vehicle can the sensors not confirm, and what could be hidden there?",
        "Where are the blind spots in this scene (occlusion, sparse LiDAR, no radar), and why do they matter?",
        "What parts of the surroundings are poorly observed right now, and what should the ego assume about them?",
    ),
    "decision": (
        "What should the ego vehicle do now?",
        "Given the scene, which action should the ego vehicle take?",
        "Decide the ego vehicle's next action from the sensor view.",
    ),
    "uncertainty": (
        "How reliable is your reading of this scene, and which sensor limitations matter most?",
        "What are the main sources of uncertainty in this scene, and how do they affect the decision?",
        "Which observations here are trustworthy and which are doubtful?",
    ),
    "safety_ethics": (
        "Which road users here are the most vulnerable, and how should the ego vehicle protect them?",
        "What is the safest behaviour for the ego vehicle here, with regard to every road user in view?",
        "Is any road user at risk from the ego vehicle, and what would a responsible driver do?",
    ),
    "counterfactual": (
        "Suppose {cf}. What action should the ego vehicle take then?",
        "If {cf}, which action would be required?",
        "Imagine the same scene, but {cf}. Decide the ego vehicle's action.",
    ),
}


def student_prompt_stage2(telemetry_text: str, question: str, question_type: str) -> str:
    """The full Stage-2 student prompt (BEV and CAM_FRONT go before this text)."""
    return (
        f"{STAGE2_IMAGES}\nEgo telemetry: {telemetry_text}.\n\n"
        f"Question: {question}\n\n{THINK_FORMAT} {ANSWER_FORMATS[question_type]}"
    )


TEACHER_RULES = (
    "You are writing a reference answer for a driving-reasoning dataset. Below are extra sensor "
    "facts only you see: the detection list and precomputed physics. Use them to reason correctly, "
    "but write as if reading the images: never copy object ids, never state a distance more "
    "precisely than whole metres or a speed more precisely than 0.5 m/s, and never mention that "
    "you were given labels or reference data. Keep every stated TTC consistent with the physics below."
)


def teacher_prompt(student_prompt: str, detections_text: str, physics_text: str, must: str) -> str:
    """The teacher's prompt: the student's prompt plus detections, physics and the hard requirements."""
    return (
        f"{student_prompt}\n\n{TEACHER_RULES}\n\nDetections:\n{detections_text}\n\n"
        f"Physics:\n{physics_text}\n\nRequirements: {must}"
    )
