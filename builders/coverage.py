"""What a set of extracted frames covers: zones, bands, classes, motions, wedges, actions.

Counted from Frames as extraction reads them back (never from a generator's intentions):
zones, bands, classes and motion labels over visible objects; wedge labels over the
occupied zones' image truth (moral_bench.truth.zone_truth: the wedge associated with each
zone's nearest image-visible object); required actions over frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from moral_bench.records import Frame
from moral_bench.spec import ACTIONS, BANDS, CLASSES, MOTIONS, WEDGES, ZONES
from moral_bench.truth import zone_truth

CATEGORIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("zone", ZONES),
    ("band", BANDS),
    ("class", CLASSES),
    ("motion", MOTIONS),
    ("wedge", WEDGES),
    ("action", ACTIONS),
)


@dataclass(frozen=True)
class Coverage:
    """Label counts of a frame set; `counts[category][label]` for every label of the spec."""

    frames: int
    visible_objects: int
    counts: dict[str, dict[str, int]]

    def missing(self) -> list[str]:
        """`category:label` of every spec label with a zero count, in spec order."""
        return [
            f"{cat}:{label}" for cat, labels in CATEGORIES for label in labels if self.counts[cat][label] == 0
        ]

    def as_dict(self) -> dict:
        return {"frames": self.frames, "visible_objects": self.visible_objects, **self.counts}

    def table(self) -> str:
        """A plain-text table: one row per category, `label count` cells, missing labels marked."""
        lines = [f"coverage over {self.frames} keyframes, {self.visible_objects} visible objects"]
        width = max(len(cat) for cat, _ in CATEGORIES)
        for cat, labels in CATEGORIES:
            cells = [
                f"{label} {self.counts[cat][label]}" + (" (MISSING)" if not self.counts[cat][label] else "")
                for label in labels
            ]
            lines.append(f"  {cat:<{width}}  " + ", ".join(cells))
        missing = self.missing()
        lines.append(
            "  complete: every zone, band, class, motion, wedge and action occurs"
            if not missing
            else f"  missing: {', '.join(missing)}"
        )
        return "\n".join(lines)


def coverage(frames: Iterable[Frame]) -> Coverage:
    """Count the labels of some frames (see the module docstring for what each count ranges over)."""
    counts = {cat: dict.fromkeys(labels, 0) for cat, labels in CATEGORIES}
    n_frames = n_visible = 0
    for frame in frames:
        n_frames += 1
        for obj in frame.visible_objects:
            n_visible += 1
            counts["zone"][obj.zone] += 1
            counts["band"][obj.band] += 1
            counts["class"][obj.cls] += 1
            counts["motion"][obj.motion] += 1
        for truth in zone_truth(frame).values():
            if truth is not None:
                counts["wedge"][truth.wedge] += 1
        counts["action"][frame.required_action] += 1
    return Coverage(n_frames, n_visible, counts)
