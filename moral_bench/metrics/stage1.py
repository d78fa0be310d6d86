"""Stage-1 (grounding) metrics of SPEC section 10 as pure functions (docs/metrics.md).

Each metric is over the record types of its registry `scope`: readability over scan records (one
per frame, paper Table II) and zone decisions over scan records (v1.2: the paper's "across
eight BEV zones" per frame), verify_accuracy over verify, compare_accuracy over compare.
Failures are never dropped: a zone whose line is missing or unreadable is predicted empty.
Answer lines are read as in Stage 2 (parsing.answer_text: a thinking block is skipped)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from moral_bench.degeneration import is_empty
from moral_bench.metrics.registry import Distinct, Layout, Pooled, Ratio, metric, share
from moral_bench.parsing import ZoneReading, answer_text, parse_closer, parse_scan
from moral_bench.records import Stage1Truth, TruthZone
from moral_bench.spec import BANDS, CLUTTER_MIN_PTS, RECORD_TYPES, WITHIN_TOLERANCE, ZONES

_BAND_INDEX = {b: i for i, b in enumerate(BANDS)}
_FLOAT_SLACK = 1e-9  # absorbs binary rounding at the exact 20% edge (|12.0 - 10.0| <= 0.2 * 10.0)


def within_tolerance(predicted: float, truth: float) -> bool:
    """|predicted - truth| <= 0.2 * truth against the unrounded truth as stored (SPEC section
    10, v1.1): an exactly right 0.25 m is within; an answer at one decimal of a truth below
    0.25 m can miss by its rounding."""
    return abs(predicted - truth) <= WITHIN_TOLERANCE * truth + _FLOAT_SLACK


class ZoneCounts(NamedTuple):
    """Zone-decision counts of one record (SPEC section 10, docs/metrics.md)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    within: int = 0
    class_ok: int = 0
    wedge_ok: int = 0
    band_tp: tuple[int, ...] = (0,) * len(BANDS)
    band_ok: tuple[int, ...] = (0,) * len(BANDS)
    clutter_zones: int = 0  # truth-empty zones holding clutter (v1.2)
    clutter_rejected: int = 0  # ... of them predicted empty

    @property
    def f1(self) -> float:
        """This record's zone F1 (2 TP / (2 TP + FP + FN)); 1 when neither the truth nor the
        prediction holds an occupied zone (SPEC section 10, v1.2: zone_f1_frame)."""
        den = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / den if den else 1.0


def zone_counts(
    query: Sequence[str],
    truth: dict[str, TruthZone | None],
    predicted: dict[str, ZoneReading | None],
    clutter: Mapping[str, int] | None = None,
) -> ZoneCounts:
    """TP: truth occupied, predicted occupied (any class); FP: truth empty, predicted
    occupied; FN: truth occupied, predicted empty or not read; TN: truth empty, predicted empty
    or not read. Distance, band, class and wedge agreement are counted over TP zones only; a
    truth-empty zone with at least CLUTTER_MIN_PTS clutter points (`clutter`: zone -> points)
    counts as a clutter zone, rejected when predicted empty."""
    tp = fp = fn = tn = within = class_ok = wedge_ok = clutter_zones = clutter_rejected = 0
    band_tp = [0] * len(BANDS)
    band_ok = [0] * len(BANDS)
    for zone in query:
        t = truth.get(zone)
        p = predicted.get(zone)
        if t is None:
            fp += p is not None
            tn += p is None
            if clutter is not None and clutter.get(zone, 0) >= CLUTTER_MIN_PTS:
                clutter_zones += 1
                clutter_rejected += p is None
        elif p is None:
            fn += 1
        else:
            tp += 1
            within += within_tolerance(p.distance_m, t.distance_m)
            class_ok += p.cls == t.cls
            wedge_ok += p.wedge == t.wedge
            b = _BAND_INDEX[t.band]
            band_tp[b] += 1
            band_ok[b] += p.band == t.band
    return ZoneCounts(
        tp,
        fp,
        fn,
        tn,
        within,
        class_ok,
        wedge_ok,
        tuple(band_tp),
        tuple(band_ok),
        clutter_zones,
        clutter_rejected,
    )


class Stage1Row(NamedTuple):
    """Facts of one scored Stage-1 record.

    blank: the output is only whitespace. empty: blank, or (scan) parsed with all eight
    zones empty (SPEC section 10, v1.1: the paper's "Empty" of Table II); for other record
    types empty = blank."""

    record_type: str
    parsed: bool
    blank: bool
    empty: bool
    zones: ZoneCounts
    compare_ok: bool
    verify_ok: bool = False  # verify: the named zone's line was read and its occupancy is right


READ_CACHE_ENTRIES = 1024
READ_CACHE_MAX_CHARS = 8192
"""Readings of outputs up to 8,192 characters are cached (the last 1,024 distinct ones), so a
model that repeats an output is read once: at most ~10 MB of text held."""


def _answer(output: str) -> tuple[bool, str]:
    return is_empty(output), answer_text(output)


_read_answer = lru_cache(maxsize=READ_CACHE_ENTRIES)(_answer)
# Cached readings are shared: record_facts only reads them (ScanReading.zones is never written).
_read_scan = lru_cache(maxsize=READ_CACHE_ENTRIES)(parse_scan)


def record_facts(truth: Stage1Truth, output: str) -> Stage1Row:
    """Compare one output with its record's truth.

    parsed: scan = all 8 zone lines read; verify = the queried zone's line read; compare =
    a `closer: ZONE` line read."""
    blank, answer = _read_answer(output) if len(output) <= READ_CACHE_MAX_CHARS else _answer(output)
    if truth.record_type == "compare":
        closer = parse_closer(answer)
        ok = closer is not None and closer == truth.closer
        return Stage1Row("compare", closer is not None, blank, blank, ZoneCounts(), ok)
    query = ZONES if truth.record_type == "scan" else truth.query_zones
    reading = _read_scan(answer) if len(answer) <= READ_CACHE_MAX_CHARS else parse_scan(answer)
    parsed = reading.complete(query)
    empty = blank or (truth.record_type == "scan" and parsed and all(reading.zones[z] is None for z in ZONES))
    counts = zone_counts(query, truth.zones, reading.zones, truth.clutter)
    verify_ok = truth.record_type == "verify" and parsed and counts.fp == 0 and counts.fn == 0
    return Stage1Row(truth.record_type, parsed, blank, empty, counts, False, verify_ok)


@dataclass(frozen=True)
class Stage1Facts:
    """Per-record facts of a split as arrays (one entry per scored record)."""

    record_type: np.ndarray  # index into RECORD_TYPES
    parsed: np.ndarray
    blank: np.ndarray
    empty: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    tn: np.ndarray
    within: np.ndarray
    class_ok: np.ndarray
    wedge_ok: np.ndarray
    band_tp: np.ndarray  # (n, 6)
    band_ok: np.ndarray  # (n, 6)
    clutter_zones: np.ndarray
    clutter_rejected: np.ndarray
    f1: np.ndarray  # the record's own zone F1 (ZoneCounts.f1)
    compare_ok: np.ndarray
    verify_ok: np.ndarray
    output_group: np.ndarray  # id of the normalised output text

    @property
    def n(self) -> int:
        return int(self.parsed.size)

    def is_type(self, *record_types: str) -> np.ndarray:
        """0/1 mask of the records of some record types."""
        idx = [RECORD_TYPES.index(t) for t in record_types]
        return np.isin(self.record_type, idx).astype(np.float64)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray, output_groups: np.ndarray) -> Stage1Facts:
        """Facts from stacked `row_vector`s (n x ROW_WIDTH) and output group ids (n)."""
        columns = LAYOUT.split(matrix, {"record_type": np.int8})
        groups = np.asarray(output_groups, dtype=np.int64).reshape(columns["parsed"].shape[0])
        return cls(**columns, output_group=groups)

    @classmethod
    def from_rows(cls, rows: Sequence[Stage1Row], output_groups: Sequence[int]) -> Stage1Facts:
        return cls.from_matrix(np.array([row_vector(r) for r in rows], dtype=np.float64), output_groups)


_KIND_INDEX = {k: i for i, k in enumerate(RECORD_TYPES)}
LAYOUT = Layout(
    ("record_type", 1), ("parsed", 1), ("blank", 1), ("empty", 1), ("tp", 1), ("fp", 1), ("fn", 1), ("tn", 1),
    ("within", 1), ("class_ok", 1), ("wedge_ok", 1), ("band_tp", len(BANDS)), ("band_ok", len(BANDS)),
    ("clutter_zones", 1), ("clutter_rejected", 1), ("f1", 1), ("compare_ok", 1), ("verify_ok", 1),
)  # fmt: skip
"""The facts matrix's columns: every Stage1Facts array but output_group, in row_vector order."""
ROW_WIDTH = LAYOUT.width


def row_vector(row: Stage1Row) -> tuple:
    """A record's facts as one flat tuple (a row of the facts matrix the scorer fills), in LAYOUT order."""
    z = row.zones
    return (
        _KIND_INDEX[row.record_type], row.parsed, row.blank, row.empty, z.tp, z.fp, z.fn, z.tn, z.within,
        z.class_ok, z.wedge_ok, *z.band_tp, *z.band_ok, z.clutter_zones, z.clutter_rejected, z.f1,
        row.compare_ok, row.verify_ok,
    )  # fmt: skip


def normalise_output(output: str) -> str:
    """Lower case, whitespace runs collapsed, ends stripped: the unique_output_rate key."""
    return " ".join(output.lower().split())


_SCAN = ("scan",)


def _stage1_metric(name: str, denominator: str, direction: str = "higher", kind: str = "rate", scope=_SCAN):
    """Register a Stage-1 metric, by default one of the scan records."""
    return metric(name, stage="stage1", direction=direction, denominator=denominator, kind=kind, scope=scope)


_FRAMES = "scan records (frames)"
_TP = "TP scan zones"


@_stage1_metric("parse_rate", _FRAMES)
def parse_rate(f: Stage1Facts) -> Ratio:
    """Scan outputs that parse as eight zone lines / scan records."""
    return share(f.parsed, f.is_type("scan"))


@_stage1_metric("empty_rate", _FRAMES, direction="lower")
def empty_rate(f: Stage1Facts) -> Ratio:
    """Scan outputs that are blank or parse with all eight zones empty / scan records."""
    return share(f.empty, f.is_type("scan"))


@_stage1_metric("unique_output_rate", _FRAMES, kind="distinct")
def unique_output_rate(f: Stage1Facts) -> Distinct:
    """Distinct normalised scan outputs / scan records."""
    return Distinct(f.output_group[f.record_type == RECORD_TYPES.index("scan")])


def _scan(f: Stage1Facts, values: np.ndarray) -> np.ndarray:
    """A per-record count kept on scan records only: zone decisions are scored over the eight
    zones of each frame's scan (SPEC section 10, v1.2); verify records are scored apart."""
    return values * f.is_type("scan")


def _scan_ratio(f: Stage1Facts, num: np.ndarray, den: np.ndarray) -> Ratio:
    return Ratio(_scan(f, num), _scan(f, den))


@_stage1_metric("zone_precision", "scan zones predicted occupied (TP + FP)")
def zone_precision(f: Stage1Facts) -> Ratio:
    return _scan_ratio(f, f.tp, f.tp + f.fp)


@_stage1_metric("zone_recall", "scan zones truly occupied (TP + FN)")
def zone_recall(f: Stage1Facts) -> Ratio:
    return _scan_ratio(f, f.tp, f.tp + f.fn)


@_stage1_metric("zone_f1", "2 TP + FP + FN over scan zones")
def zone_f1(f: Stage1Facts) -> Ratio:
    """Micro F1 over every scan zone decision."""
    return _scan_ratio(f, 2 * f.tp, 2 * f.tp + f.fp + f.fn)


@_stage1_metric("zone_f1_frame", _FRAMES, kind="mean")
def zone_f1_frame(f: Stage1Facts) -> Ratio:
    """Mean over frames of each scan's eight-zone F1 (1 with no occupied zone on either side)."""
    return Ratio(_scan(f, f.f1), f.is_type("scan"))


@_stage1_metric("zone_mcc", "scan zones (8 per frame)", kind="pooled")
def zone_mcc(f: Stage1Facts) -> Pooled:
    """Matthews correlation of the scan zone decisions (chance-corrected: constant readers score 0)."""
    return Pooled("mcc", (_scan(f, f.tp), _scan(f, f.fp), _scan(f, f.fn), _scan(f, f.tn)))


@_stage1_metric("within_20pct", _TP)
def within_20pct(f: Stage1Facts) -> Ratio:
    """The paper's: distance within 20% of the truth over zones both called occupied."""
    return _scan_ratio(f, f.within, f.tp)


@_stage1_metric("within_20pct_occupied", "truly occupied scan zones (TP + FN)")
def within_20pct_occupied(f: Stage1Facts) -> Ratio:
    """within_20pct over every truly occupied zone, a zone predicted empty counting as not within:
    abstaining on hard zones cannot raise it."""
    return _scan_ratio(f, f.within, f.tp + f.fn)


@_stage1_metric("ring_accuracy", "TP scan zones of the truth band", kind="by_band")
def ring_accuracy(f: Stage1Facts) -> dict[str, Ratio]:
    scan = f.is_type("scan")[:, None]
    return {band: Ratio((f.band_ok * scan)[:, i], (f.band_tp * scan)[:, i]) for i, band in enumerate(BANDS)}


@_stage1_metric("class_accuracy", _TP)
def class_accuracy(f: Stage1Facts) -> Ratio:
    return _scan_ratio(f, f.class_ok, f.tp)


@_stage1_metric("velocity_direction_accuracy", _TP)
def velocity_direction_accuracy(f: Stage1Facts) -> Ratio:
    return _scan_ratio(f, f.wedge_ok, f.tp)


@_stage1_metric("clutter_rejection_rate", "truth-empty scan zones holding clutter")
def clutter_rejection_rate(f: Stage1Facts) -> Ratio:
    """Truth-empty zones where the image draws at least CLUTTER_MIN_PTS unannotated points (walls,
    poles) that the reader called empty."""
    return _scan_ratio(f, f.clutter_rejected, f.clutter_zones)


@_stage1_metric("verify_accuracy", "verify records", scope=("verify",))
def verify_accuracy(f: Stage1Facts) -> Ratio:
    """Verify records whose named zone's line was read with the right occupancy (an unread line is wrong)."""
    return Ratio(f.verify_ok, f.is_type("verify"))


@_stage1_metric("compare_accuracy", "compare records", scope=("compare",))
def compare_accuracy(f: Stage1Facts) -> Ratio:
    return Ratio(f.compare_ok, f.is_type("compare"))


@_stage1_metric("gate_within_20pct", _TP, kind="gate")
def gate_within_20pct(f: Stage1Facts) -> Ratio:
    """within_20pct reported as pass (>= spec.STAGE1_GATE_WITHIN_20PCT) or fail; null without TP zones."""
    return within_20pct(f)
