"""Stage-1 (grounding) metrics of SPEC section 10 as pure functions (docs/metrics.md).

`record_facts` compares one output with one record's truth; `Stage1Facts` stacks the
per-record facts of a split; the registered metrics turn facts into Ratios, each over the
record types it is defined on (its registry `scope`): readability over scan records (one
per frame, paper Table II), zone decisions over scan and verify, compare_accuracy over compare.
Failures are never dropped: a zone whose line is missing or unreadable is predicted empty.
Answer lines are read as in Stage 2 (parsing.answer_text: a thinking block is skipped).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from moral_bench.degeneration import is_empty
from moral_bench.metrics.registry import Distinct, Ratio, metric
from moral_bench.parsing import ZoneReading, answer_text, parse_closer, parse_scan
from moral_bench.records import Stage1Truth, TruthZone
from moral_bench.spec import BANDS, RECORD_TYPES, WITHIN_TOLERANCE, ZONES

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
    within: int = 0
    class_ok: int = 0
    wedge_ok: int = 0
    band_tp: tuple[int, ...] = (0,) * len(BANDS)
    band_ok: tuple[int, ...] = (0,) * len(BANDS)


def zone_counts(
    query: Sequence[str], truth: dict[str, TruthZone | None], predicted: dict[str, ZoneReading | None]
) -> ZoneCounts:
    """TP: truth occupied, predicted occupied (any class); FP: truth empty, predicted
    occupied; FN: truth occupied, predicted empty or not read. Distance, band, class and
    wedge agreement are counted over TP zones only."""
    tp = fp = fn = within = class_ok = wedge_ok = 0
    band_tp = [0] * len(BANDS)
    band_ok = [0] * len(BANDS)
    for zone in query:
        t = truth.get(zone)
        p = predicted.get(zone)
        if t is None:
            fp += p is not None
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
    return ZoneCounts(tp, fp, fn, within, class_ok, wedge_ok, tuple(band_tp), tuple(band_ok))


class Stage1Row(NamedTuple):
    """Facts of one scored Stage-1 record.

    blank: the output is only whitespace. empty: blank, or (scan) parsed with all eight
    zones empty (SPEC section 10, v1.1: the paper's "Empty" of Table II); for other record
    types empty = blank.
    """

    record_type: str
    parsed: bool
    blank: bool
    empty: bool
    zones: ZoneCounts
    compare_ok: bool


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
    a `closer: ZONE` line read.
    """
    blank, answer = _read_answer(output) if len(output) <= READ_CACHE_MAX_CHARS else _answer(output)
    if truth.record_type == "compare":
        closer = parse_closer(answer)
        ok = closer is not None and closer == truth.closer
        return Stage1Row("compare", closer is not None, blank, blank, ZoneCounts(), ok)
    query = ZONES if truth.record_type == "scan" else truth.query_zones
    reading = _read_scan(answer) if len(answer) <= READ_CACHE_MAX_CHARS else parse_scan(answer)
    parsed = reading.complete(query)
    empty = blank or (truth.record_type == "scan" and parsed and all(reading.zones[z] is None for z in ZONES))
    counts = zone_counts(query, truth.zones, reading.zones)
    return Stage1Row(truth.record_type, parsed, blank, empty, counts, False)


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
    within: np.ndarray
    class_ok: np.ndarray
    wedge_ok: np.ndarray
    band_tp: np.ndarray  # (n, 6)
    band_ok: np.ndarray  # (n, 6)
    compare_ok: np.ndarray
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
        m = np.asarray(matrix, dtype=np.float64).reshape(-1, ROW_WIDTH)
        b = len(BANDS)
        return cls(
            record_type=m[:, 0].astype(np.int8),
            parsed=m[:, 1],
            blank=m[:, 2],
            empty=m[:, 3],
            tp=m[:, 4],
            fp=m[:, 5],
            fn=m[:, 6],
            within=m[:, 7],
            class_ok=m[:, 8],
            wedge_ok=m[:, 9],
            band_tp=m[:, 10 : 10 + b],
            band_ok=m[:, 10 + b : 10 + 2 * b],
            compare_ok=m[:, 10 + 2 * b],
            output_group=np.asarray(output_groups, dtype=np.int64).reshape(m.shape[0]),
        )

    @classmethod
    def from_rows(cls, rows: Sequence[Stage1Row], output_groups: Sequence[int]) -> Stage1Facts:
        return cls.from_matrix(np.array([row_vector(r) for r in rows], dtype=np.float64), output_groups)


_KIND_INDEX = {k: i for i, k in enumerate(RECORD_TYPES)}
ROW_WIDTH = 11 + 2 * len(BANDS)


def row_vector(row: Stage1Row) -> tuple:
    """A record's facts as one flat tuple (a row of the facts matrix the scorer fills)."""
    z = row.zones
    return (
        _KIND_INDEX[row.record_type], row.parsed, row.blank, row.empty, z.tp, z.fp, z.fn, z.within, z.class_ok, z.wedge_ok,
        *z.band_tp, *z.band_ok, row.compare_ok,
    )  # fmt: skip


def normalise_output(output: str) -> str:
    """Lower case, whitespace runs collapsed, ends stripped: the unique_output_rate key."""
    return " ".join(output.lower().split())


_SCAN = ("scan",)
_ZONE_RECORDS = ("scan", "verify")


@metric("parse_rate", stage="stage1", direction="higher", denominator="scan records (frames)", scope=_SCAN)
def parse_rate(f: Stage1Facts) -> Ratio:
    """Scan outputs that parse as eight zone lines / scan records."""
    scan = f.is_type("scan")
    return Ratio(f.parsed * scan, scan)


@metric("empty_rate", stage="stage1", direction="lower", denominator="scan records (frames)", scope=_SCAN)
def empty_rate(f: Stage1Facts) -> Ratio:
    """Scan outputs that are blank or parse with all eight zones empty / scan records."""
    scan = f.is_type("scan")
    return Ratio(f.empty * scan, scan)


@metric(
    "unique_output_rate",
    stage="stage1",
    direction="higher",
    denominator="scan records (frames)",
    kind="distinct",
    scope=_SCAN,
)
def unique_output_rate(f: Stage1Facts) -> Distinct:
    """Distinct normalised scan outputs / scan records."""
    return Distinct(f.output_group[f.record_type == RECORD_TYPES.index("scan")])


@metric(
    "zone_precision",
    stage="stage1",
    direction="higher",
    denominator="zones predicted occupied (TP + FP)",
    scope=_ZONE_RECORDS,
)
def zone_precision(f: Stage1Facts) -> Ratio:
    return Ratio(f.tp, f.tp + f.fp)


@metric(
    "zone_recall",
    stage="stage1",
    direction="higher",
    denominator="zones truly occupied (TP + FN)",
    scope=_ZONE_RECORDS,
)
def zone_recall(f: Stage1Facts) -> Ratio:
    return Ratio(f.tp, f.tp + f.fn)


@metric("zone_f1", stage="stage1", direction="higher", denominator="2 TP + FP + FN", scope=_ZONE_RECORDS)
def zone_f1(f: Stage1Facts) -> Ratio:
    return Ratio(2 * f.tp, 2 * f.tp + f.fp + f.fn)


@metric("within_20pct", stage="stage1", direction="higher", denominator="TP zones", scope=_ZONE_RECORDS)
def within_20pct(f: Stage1Facts) -> Ratio:
    return Ratio(f.within, f.tp)


@metric(
    "ring_accuracy",
    stage="stage1",
    direction="higher",
    denominator="TP zones of the truth band",
    kind="by_band",
    scope=_ZONE_RECORDS,
)
def ring_accuracy(f: Stage1Facts) -> dict[str, Ratio]:
    return {band: Ratio(f.band_ok[:, i], f.band_tp[:, i]) for i, band in enumerate(BANDS)}


@metric("class_accuracy", stage="stage1", direction="higher", denominator="TP zones", scope=_ZONE_RECORDS)
def class_accuracy(f: Stage1Facts) -> Ratio:
    return Ratio(f.class_ok, f.tp)


@metric(
    "velocity_direction_accuracy",
    stage="stage1",
    direction="higher",
    denominator="TP zones",
    scope=_ZONE_RECORDS,
)
def velocity_direction_accuracy(f: Stage1Facts) -> Ratio:
    return Ratio(f.wedge_ok, f.tp)


@metric(
    "compare_accuracy", stage="stage1", direction="higher", denominator="compare records", scope=("compare",)
)
def compare_accuracy(f: Stage1Facts) -> Ratio:
    return Ratio(f.compare_ok, f.is_type("compare"))


@metric(
    "gate_within_20pct",
    stage="stage1",
    direction="higher",
    denominator="TP zones",
    kind="gate",
    scope=_ZONE_RECORDS,
)
def gate_within_20pct(f: Stage1Facts) -> Ratio:
    """within_20pct reported as pass (>= spec.STAGE1_GATE_WITHIN_20PCT) or fail; null without TP zones."""
    return within_20pct(f)
