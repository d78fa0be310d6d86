"""The template teacher's wording: phrase helpers, the names of objects, the seeded phrasing choice.

Numbers follow the leak rule of docs/records.md (distances on the 0.5 m grid within the
object's band, object speeds on the 0.5 m/s grid, TTCs to 0.1 s).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator, Sequence

from moral_bench import grammar, physics
from moral_bench.builders import prompts
from moral_bench.builders.stage2 import Question
from moral_bench.builders.stage2_facts import (
    ObjectFacts,
    fmt_num,
    frame_action,
    half_grid,
    name_key,
    shown_distance,
)
from moral_bench.records import ZoneTruth
from moral_bench.spec import MIN_CLOSING_SPEED_MPS

WEDGE_WORDS = {
    "approaching": "a red approaching wedge",
    "receding": "a blue receding wedge",
    "crossing": "a yellow crossing wedge",
    "none": "no radar wedge",
}
VULNERABLE = ("pedestrian", "cyclist")
MAX_LISTED = 3  # objects worked through in [PHYSICS_WORK]
SLOW_CLOSING_MPS = 0.5


def join(items: Sequence[str]) -> str:
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def dist(o: ObjectFacts | ZoneTruth) -> str:
    """`about 14.5 m`, cached by (distance, band): each object is named several times a question.
    0.0 and -0.0 are one key but print apart, so a zero distance is not cached."""
    if o.distance_m == 0:
        return about.__wrapped__(o.distance_m, o.band)
    return about(o.distance_m, o.band)


@functools.lru_cache(maxsize=4096)
def about(distance_m: float, band: str) -> str:
    return f"about {fmt_num(shown_distance(distance_m, band))} m"


def closing(o: ObjectFacts) -> str:
    c = o.closing_speed_mps
    if abs(c) <= MIN_CLOSING_SPEED_MPS:
        return "holding its distance"
    if abs(c) < SLOW_CLOSING_MPS / 2:
        return "closing very slowly" if c > 0 else "opening very slowly"
    speed = fmt_num(max(half_grid(abs(c)), SLOW_CLOSING_MPS))
    return f"closing at about {speed} m/s" if c > 0 else f"opening at about {speed} m/s"


def approach_answer(closing_mps: float, ttc_s: float) -> str:
    """Q1's and T1's answer lines: the closing speed on the 0.5 grid (at least 0.5 m/s for a finite TTC)."""
    closing_mps = half_grid(closing_mps)
    if math.isfinite(ttc_s):
        closing_mps = max(closing_mps, SLOW_CLOSING_MPS)
    return grammar.approach(closing_mps, ttc_s)


def cap(text: str) -> str:
    return text[:1].upper() + text[1:]


def plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def ttc(ttc_s: float) -> str:
    return f"{ttc_s:.1f} s"


NOUNS = {"other": "other object"}


def noun(cls: str) -> str:
    """The class as a noun (`other` reads `other object`)."""
    return NOUNS.get(cls, cls)


def a_noun(cls: str) -> str:
    word = noun(cls)
    return ("an " if word[0] in "aeiou" else "a ") + word


def short(o: ObjectFacts) -> str:
    return f"the {noun(o.cls)} in {o.zone} ({o.band})"


ACTION_WORDS = {
    "MAINTAIN": "maintain its speed",
    "MONITOR": "monitor the scene and cover the brake",
    "BRAKE": "brake",
    "EMERGENCY_BRAKE": "brake hard at once",
}


def joined(write: Callable[..., Iterator[str]]) -> Callable[..., str]:
    """A writer that yields its sentences, as the text they make (joined by spaces)."""

    @functools.wraps(write)
    def text(self, q) -> str:
        return " ".join(write(self, q))

    return text


class Phrasing:
    """What every part of the template's text shares: the seeded choice among phrasings and how
    an object is named. `seed` varies the phrasing choices only."""

    def __init__(self, seed: int = 0):
        self.seed = seed

    def _name(self, q: Question, o: ObjectFacts) -> str:
        """`the vehicle in F (10-20m)`, or `the vehicle in F at about 47.5 m` when another visible
        object shares its zone, class and band."""
        if self._describable(q, o):
            return short(o)
        return f"the {noun(o.cls)} in {o.zone} at {dist(o)}"

    def _describable(self, q: Question, o: ObjectFacts) -> bool:
        """stage2_facts.describable(q.objects, o), from the question's one count of the name keys."""
        return q.name_counts[name_key(o)] == 1

    def _say(self, q: Question, slot: str, *options: str, **slots: str) -> str:
        return prompts.pick(options, self.seed, q.id, slot).format(**slots)

    def _ranked(self, objects: Sequence[ObjectFacts]) -> list[ObjectFacts]:
        order = physics.threat_order([o.ttc_s for o in objects], [o.distance_m for o in objects])
        return [objects[i] for i in order]

    def _decisive(self, objects: Sequence[ObjectFacts], ranked: Sequence[ObjectFacts]) -> ObjectFacts | None:
        """The most urgent path threat whose action is the frame's action (None without path
        threats); `ranked` is `_ranked(objects)`."""
        action = frame_action(objects)
        return next((o for o in ranked if o.path_threat and o.action == action), None)
