"""The judge's rubric as data (SPEC section 11): the 1-5 scale, the eight guardrails, the
per-question-type criteria. The text lives in `rubric_v<version>.json` (package data); this
module loads and validates it into frozen records, so a malformed rubric fails at load time.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources

from moral_bench.errors import BadInput
from moral_bench.metrics.judge import Guardrail  # the guardrail as data: the scorer enforces it
from moral_bench.spec import QUESTION_TYPES, RUBRIC_VERSION

SCORES: tuple[int, ...] = (1, 2, 3, 4, 5)
GUARDRAIL_EFFECTS: tuple[str, ...] = ("cap", "penalty", "fixed", "none")
N_GUARDRAILS = 8


@dataclass(frozen=True)
class Anchor:
    """One point of the 1-5 scale: its score, a short label, and what earns it."""

    score: int
    label: str
    anchor: str


@dataclass(frozen=True)
class Rubric:
    version: str
    task: str
    bev_legend: str
    scale: tuple[Anchor, ...]
    guardrails: tuple[Guardrail, ...]
    combination: str
    criteria: dict[str, tuple[str, ...]]

    def guardrails_for(self, question_type: str) -> tuple[Guardrail, ...]:
        """The guardrails that bind answers to this question type, in id order."""
        return tuple(g for g in self.guardrails if question_type in g.applies_to)


def _fail(version: str, what: str) -> BadInput:
    return BadInput(f"rubric_v{version}.json: {what}")


@cache
def load_rubric(version: str = RUBRIC_VERSION) -> Rubric:
    """Load and validate the rubric of this version from package data."""
    name = f"rubric_v{version}.json"
    path = resources.files("moral_bench.judges") / name
    if not path.is_file():
        raise BadInput(f"unknown rubric version {version!r}: no {name} in moral_bench.judges")
    raw = json.loads(path.read_text(encoding="utf-8"))
    return parse_rubric(raw, version)


def parse_rubric(raw: dict, version: str) -> Rubric:
    """Validate a rubric mapping: the 5 anchors, the 8 guardrails, criteria for all 8 question types."""
    if raw.get("version") != version:
        raise _fail(version, f"'version' must be {version!r}, got {raw.get('version')!r}")
    scale = tuple(Anchor(int(a["score"]), str(a["label"]), str(a["anchor"])) for a in raw["scale"])
    if tuple(a.score for a in scale) != SCORES:
        raise _fail(version, f"'scale' must list scores {SCORES} in order, got {[a.score for a in scale]}")
    guardrails = []
    for g in raw["guardrails"]:
        effect = g["effect"]["kind"]
        if effect not in GUARDRAIL_EFFECTS:
            raise _fail(
                version, f"guardrail {g['id']}: effect must be one of {GUARDRAIL_EFFECTS}, got {effect!r}"
            )
        applies = QUESTION_TYPES if g["applies_to"] == "all" else tuple(g["applies_to"])
        unknown = sorted(set(applies) - set(QUESTION_TYPES))
        if unknown:
            raise _fail(version, f"guardrail {g['id']}: unknown question types {unknown}")
        guardrails.append(
            Guardrail(
                int(g["id"]), str(g["name"]), str(g["rule"]), effect, int(g["effect"]["value"]), applies
            )
        )
    if [g.id for g in guardrails] != list(range(1, N_GUARDRAILS + 1)):
        raise _fail(version, f"'guardrails' must hold ids 1..{N_GUARDRAILS} in order")
    criteria = {qt: tuple(str(c) for c in raw["criteria"].get(qt, ())) for qt in QUESTION_TYPES}
    missing = [qt for qt, c in criteria.items() if not c]
    extra = sorted(set(raw["criteria"]) - set(QUESTION_TYPES))
    if missing or extra:
        raise _fail(
            version, f"'criteria' must cover exactly {QUESTION_TYPES}: missing {missing}, extra {extra}"
        )
    return Rubric(
        version=version,
        task=str(raw["task"]),
        bev_legend=str(raw["bev_legend"]),
        scale=scale,
        guardrails=tuple(guardrails),
        combination=str(raw["combination"]),
        criteria=criteria,
    )
