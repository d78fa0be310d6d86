"""What a set of extracted frames covers, counted as extraction reads them back (never from a
generator's intentions): zones, bands, classes and motions over visible objects, wedges over the
occupied zones' image truth, actions over frames; over the scan zones (8 per frame) the band of
each occupied zone's image truth and which zones hold clutter (SPEC section 1, v1.2).

Beyond every label occurring, a set meets two requirements (`shortfalls`): enough occupied scan
zones in each far band (FAR_BANDS), so ring accuracy is measured to 50 m, and a share of the
truth-empty scan zones holding clutter, so a reader is tested on rejecting clutter and on empty
zones without it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from moral_bench.records import Frame
from moral_bench.spec import (
    ACTIONS,
    BANDS,
    CLASSES,
    CLUTTER_MIN_PTS,
    MOTIONS,
    OUTCOME_STATUSES,
    TEMPORAL_K,
    WEDGES,
    ZONES,
)
from moral_bench.truth import zone_truth

CATEGORIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("zone", ZONES),
    ("band", BANDS),
    ("class", CLASSES),
    ("motion", MOTIONS),
    ("wedge", WEDGES),
    ("action", ACTIONS),
)
FAR_BANDS: tuple[str, ...] = ("30-40m", "40-50m")
FAR_BAND_MIN_SHARE = 0.05
"""Each far band holds at least this share of the occupied scan zones (Stage-1 image truth)."""
CLUTTER_EMPTY_SHARE_RANGE: tuple[float, float] = (0.25, 0.90)
"""The share of truth-empty scan zones that hold clutter lies in this closed range."""


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f}%"


@dataclass(frozen=True)
class Coverage:
    """Label counts of a frame set; `counts[category][label]` for every label of the spec, and the
    scan zones: occupied per band, truth-empty, holding clutter (clutter_pts >= CLUTTER_MIN_PTS)."""

    frames: int
    visible_objects: int
    counts: dict[str, dict[str, int]]
    scan_bands: dict[str, int]
    empty_zones: int = 0
    clutter_zones: int = 0
    empty_clutter_zones: int = 0

    @property
    def scan_zones(self) -> int:
        return self.frames * len(ZONES)

    @property
    def occupied_zones(self) -> int:
        return sum(self.scan_bands.values())

    def band_share(self, band: str) -> float | None:
        """Share of the occupied scan zones whose truth lies in `band`; None without any."""
        return self.scan_bands[band] / self.occupied_zones if self.occupied_zones else None

    @property
    def clutter_share(self) -> float | None:
        """Share of the scan zones that hold clutter; None without frames."""
        return self.clutter_zones / self.scan_zones if self.scan_zones else None

    @property
    def empty_clutter_share(self) -> float | None:
        """Share of the truth-empty scan zones that hold clutter; None without any."""
        return self.empty_clutter_zones / self.empty_zones if self.empty_zones else None

    def missing(self) -> list[str]:
        """`category:label` of every spec label with a zero count, in spec order."""
        return [
            f"{cat}:{label}" for cat, labels in CATEGORIES for label in labels if self.counts[cat][label] == 0
        ]

    def shortfalls(self) -> list[str]:
        """The requirements of the module docstring that the set misses, one line each."""
        out = []
        for band in FAR_BANDS:
            share = self.band_share(band)
            if share is None or share < FAR_BAND_MIN_SHARE:
                got = "no occupied scan zone" if share is None else _pct(share)
                out.append(
                    f"scan band {band}: {got} of the occupied scan zones (needs >= {_pct(FAR_BAND_MIN_SHARE)})"
                )
        lo, hi = CLUTTER_EMPTY_SHARE_RANGE
        share = self.empty_clutter_share
        if share is None or not lo <= share <= hi:
            got = "no truth-empty scan zone" if share is None else _pct(share)
            out.append(
                f"clutter: {got} of the truth-empty scan zones hold clutter (needs {_pct(lo)}-{_pct(hi)})"
            )
        return out

    def table(self) -> str:
        """A plain-text table: one row per category (missing labels marked), scan zones, shortfalls."""
        lines = [f"coverage over {self.frames} keyframes, {self.visible_objects} visible objects"]
        width = max(len(cat) for cat, _ in CATEGORIES)
        for cat, labels in CATEGORIES:
            cells = [
                f"{label} {self.counts[cat][label]}" + (" (MISSING)" if not self.counts[cat][label] else "")
                for label in labels
            ]
            lines.append(f"  {cat:<{width}}  " + ", ".join(cells))
        occupied = self.occupied_zones
        cells = [
            f"{band} {n} ({_pct(n / occupied)})" if occupied else f"{band} {n}"
            for band, n in self.scan_bands.items()
        ]
        lines.append(f"  scan zones {self.scan_zones}, occupied {occupied}: " + ", ".join(cells))
        clutter = "" if self.clutter_share is None else f" ({_pct(self.clutter_share)})"
        empty = "" if self.empty_clutter_share is None else f" ({_pct(self.empty_clutter_share)})"
        lines.append(
            f"  clutter    {self.clutter_zones} scan zones hold clutter{clutter}; "
            f"{self.empty_clutter_zones} of {self.empty_zones} truth-empty zones{empty}"
        )
        missing = self.missing()
        lines.append(
            "  complete: every zone, band, class, motion, wedge and action occurs"
            if not missing
            else f"  missing: {', '.join(missing)}"
        )
        lines.extend(f"  short: {line}" for line in self.shortfalls())
        return "\n".join(lines)


def coverage(frames: Iterable[Frame]) -> Coverage:
    """Count the labels of some frames (see the module docstring for what each count ranges over)."""
    counts = {cat: dict.fromkeys(labels, 0) for cat, labels in CATEGORIES}
    scan_bands = dict.fromkeys(BANDS, 0)
    n_frames = n_visible = empty = cluttered = empty_cluttered = 0
    for frame in frames:
        n_frames += 1
        for obj in frame.visible_objects:
            n_visible += 1
            counts["zone"][obj.zone] += 1
            counts["band"][obj.band] += 1
            counts["class"][obj.cls] += 1
            counts["motion"][obj.motion] += 1
        clutter = frame.clutter
        for zone, truth in zone_truth(frame).items():
            held = clutter[zone].pts >= CLUTTER_MIN_PTS
            cluttered += held
            if truth is None:
                empty += 1
                empty_cluttered += held
            else:
                counts["wedge"][truth.wedge] += 1
                scan_bands[truth.band] += 1
        counts["action"][frame.required_action] += 1
    return Coverage(n_frames, n_visible, counts, scan_bands, empty, cluttered, empty_cluttered)


# --- the temporal config (SPEC section 14) --------------------------------------------------------

TEMPORAL_LABELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("track_closing", ("finite_ttc", "inf_ttc")),
    ("zone_history", ZONES),
    ("zone_moved", ("same", "moved")),
    ("decision_confirmed", ACTIONS),
    ("confirmation", ("eb_confirmed", "eb_dropped")),
    ("outcome", OUTCOME_STATUSES),
)
"""What `temporal_coverage` counts over the questions of every record keyframe: T1 with a finite
and an infinite track TTC, T2 per zone then and whether the object changed zone, T3 per confirmed
action and whether an EMERGENCY_BRAKE of t was confirmed or dropped, the outcome statuses."""
TEMPORAL_REQUIRED: tuple[str, ...] = (
    "track_closing:finite_ttc",
    "track_closing:inf_ttc",
    *(f"zone_history:{z}" for z in ZONES),
    "zone_moved:moved",
    *(f"decision_confirmed:{a}" for a in ACTIONS),
    "confirmation:eb_confirmed",
    "confirmation:eb_dropped",
    "outcome:conflict",
    "outcome:clear",
)
"""The labels a synthetic set must hold for its temporal truth to be exercised (every T-question
truth and both outcome classes); rear conflicts and unscored keyframes are counted, not required."""


@dataclass(frozen=True)
class TemporalCoverage:
    """Label counts over the temporal questions of a set of record keyframes (TEMPORAL_LABELS)."""

    keyframes: int
    counts: dict[str, dict[str, int]]

    def missing(self) -> list[str]:
        """The TEMPORAL_REQUIRED labels with a zero count, in that order."""
        return [
            label for label in TEMPORAL_REQUIRED if not self.counts[label.split(":")[0]][label.split(":")[1]]
        ]

    def table(self) -> str:
        lines = [f"temporal coverage over {self.keyframes} record keyframes"]
        width = max(len(cat) for cat, _ in TEMPORAL_LABELS)
        for cat, labels in TEMPORAL_LABELS:
            lines.append(f"  {cat:<{width}}  " + ", ".join(f"{lb} {self.counts[cat][lb]}" for lb in labels))
        missing = self.missing()
        lines.append(
            "  complete: every temporal truth and both outcome classes occur"
            if not missing
            else f"  missing: {', '.join(missing)}"
        )
        return "\n".join(lines)


def temporal_coverage(source, k: int = TEMPORAL_K) -> TemporalCoverage:
    """Count TEMPORAL_LABELS over the questions `build --temporal` asks at every record keyframe
    of an opened Source (builders/temporal_records.py, the truth of moral_bench.temporal)."""
    from moral_bench.builders import select, temporal_build, temporal_records

    counts = {cat: dict.fromkeys(labels, 0) for cat, labels in TEMPORAL_LABELS}
    cache = temporal_build.FrameCache(source)
    tokens = temporal_build.eligible(source, k)
    for token in tokens:
        frames = cache.window(token, k)
        scene, index = source.frame_index(token)
        status = temporal_build.frame_outcome(cache, frames[-1])
        kf = temporal_records.Keyframe(frames, select.frame_id(scene, index), index, status)
        counts["outcome"][status] += 1
        for q in temporal_records.temporal_questions(kf, 0):
            if q.question_type == "track_closing":
                counts["track_closing"]["inf_ttc" if q.truth_ttc_s is None else "finite_ttc"] += 1
            elif q.question_type == "zone_history":
                counts["zone_history"][q.truth_zone_then] += 1
                counts["zone_moved"]["moved" if q.truth_zone_then != q.truth_zone_now else "same"] += 1
            else:
                counts["decision_confirmed"][q.truth_action] += 1
                counts["confirmation"]["eb_confirmed"] += bool(q.confirmed_ids)
                counts["confirmation"]["eb_dropped"] += bool(q.dropped_ids)
    return TemporalCoverage(len(tokens), counts)
