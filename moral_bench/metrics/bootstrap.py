"""Percentile bootstrap intervals over clusters of records (SPEC section 10: 95%, fixed seed; the
method in docs/metrics.md, Intervals).

Records of one cluster are correlated, so the cluster is what is resampled: v1.2 clusters by
SCENE (keyframes 0.5 s apart in one scene are as correlated as the records of one frame; the
scorer passes each record's scene), v1.1 by frame; with `frames=None` every record is its own
cluster (the record bootstrap of SPEC v1). Every metric's per-record counts are first summed per
cluster (`frame_sums`); each replicate draws the clusters with replacement and computes the metric
from the drawn sums, all metrics under the same draws. A replicate where the metric is undefined
is skipped and counted; more than BOOTSTRAP_MAX_SKIPPED of them (or none usable) leaves the metric
without an interval. The per-cluster sums are what a results file carries (`FrameSums.to_json`),
so two results files alone are enough for a paired comparison (moral_bench.compare), which applies
one set of draws to both through `replicate_values`."""

from __future__ import annotations

from collections.abc import Hashable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from moral_bench.metrics.registry import COMBINERS, Distinct, Pooled, Ratio
from moral_bench.spec import BOOTSTRAP_CONFIDENCE, BOOTSTRAP_MAX_SKIPPED, BOOTSTRAP_SAMPLES, BOOTSTRAP_SEED

Entry = tuple
"""Where a metric's sums sit in FrameSums.columns: (numerator column, denominator column) for a
Ratio, (combiner name, count column, ...) for a Pooled statistic."""

_CHUNK_ELEMENTS = 2_000_000  # replicates per block x frames: a block of draws is 16 MB, two at a time


@dataclass(frozen=True)
class FrameSums:
    """Per-cluster sums of a set of metrics (Ratios and Pooled statistics).

    `frames`: distinct cluster ids (scenes, or frames), sorted; `columns`: (F, C) float64, one
    column per distinct per-cluster sum (many metrics share a denominator); `where`: metric key ->
    its Entry. Keys are tuples of strings; a trailing None is dropped in JSON."""

    frames: tuple[str, ...]
    columns: np.ndarray
    where: dict[Hashable, Entry]

    def to_json(self) -> dict:
        """{"clusters": [id, ...], "columns": [[sum per cluster], ...], <key path>: entry}, an entry
        [num, den] or [combiner, count, ...].

        A key ("metrics", "ring_accuracy", "0-5m") becomes block["metrics"]["ring_accuracy"]["0-5m"];
        integral sums are written as integers (most are counts), so the block stays compact."""
        columns = []
        for j in range(self.columns.shape[1]):
            column = self.columns[:, j]
            integral = np.array_equal(column, np.round(column)) and np.abs(column).max(initial=0) < 2**53
            columns.append(column.astype(np.int64).tolist() if integral else column.tolist())
        block: dict = {"clusters": list(self.frames), "columns": columns}
        for key, entry in self.where.items():
            path = [p for p in key if p is not None]
            node = block
            for part in path[:-1]:
                node = node.setdefault(part, {})
            node[path[-1]] = list(entry)
        return block

    @classmethod
    def from_json(cls, block: Mapping) -> FrameSums:
        """The inverse of `to_json` (keys come back without their trailing None)."""
        frames = tuple(block["clusters"])
        columns = np.array(block["columns"], dtype=np.float64).reshape(len(block["columns"]), len(frames)).T
        where: dict[Hashable, Entry] = {}

        def walk(node: Mapping, path: tuple[str, ...]) -> None:
            for name, value in node.items():
                if isinstance(value, Mapping):
                    walk(value, (*path, name))
                elif isinstance(value[0], str):
                    where[(*path, name)] = (value[0], *map(int, value[1:]))
                else:
                    where[(*path, name)] = (int(value[0]), int(value[1]))

        walk({k: v for k, v in block.items() if k not in ("clusters", "columns")}, ())
        return cls(frames, np.ascontiguousarray(columns), where)

    def aligned(self, frames: Sequence[str]) -> np.ndarray:
        """The columns re-indexed onto `frames` (a superset of self.frames); absent frames sum to 0."""
        position = {f: i for i, f in enumerate(frames)}
        out = np.zeros((len(frames), self.columns.shape[1]))
        out[[position[f] for f in self.frames]] = self.columns
        return out


def _frame_codes(frames: Sequence[str] | None, n: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """(frame index per record, sorted distinct frame ids); every record its own frame for None."""
    if frames is None:
        return np.arange(n), tuple(str(i) for i in range(n))
    if len(frames) != n:
        raise ValueError(f"frames: expected one frame id per record ({n}), got {len(frames)}")
    ids = tuple(sorted(set(frames)))
    position = {f: i for i, f in enumerate(ids)}
    return np.fromiter((position[f] for f in frames), dtype=np.int64, count=n), ids


class FrameSumsBuilder:
    """Per-frame sums of Ratios added one by one (`add`), so a caller can drop each Ratio's
    per-record arrays as soon as they are summed: `frame_sums` without holding every metric."""

    def __init__(self, frames: Sequence[str] | None, n: int):
        self.codes, self.ids = _frame_codes(frames, n)
        self._unique: dict[bytes, int] = {}
        self._stacked: list[np.ndarray] = []
        self.where: dict[Hashable, Entry] = {}

    def _column(self, array: np.ndarray) -> int:
        column = np.bincount(self.codes, weights=np.asarray(array, dtype=np.float64), minlength=len(self.ids))
        digest = column.tobytes()
        if digest not in self._unique:
            self._unique[digest] = len(self._stacked)
            self._stacked.append(column)
        return self._unique[digest]

    def add(self, key: Hashable, metric: Ratio | Pooled | Distinct) -> None:
        """Sum a Ratio's numerator and denominator (a Pooled statistic's counts) per cluster (a
        Distinct metric is skipped: it has no interval); a column equal to one already summed is shared."""
        if isinstance(metric, Ratio):
            self.where[key] = (self._column(metric.num), self._column(metric.den))
        elif isinstance(metric, Pooled):
            self.where[key] = (metric.combiner, *map(self._column, metric.counts))

    def result(self) -> FrameSums:
        stacked = self._stacked
        columns = np.stack(stacked, axis=1) if stacked else np.empty((len(self.ids), 0))
        return FrameSums(self.ids, columns, dict(self.where))


def frame_sums(
    metrics: Mapping[Hashable, Ratio | Pooled | Distinct], frames: Sequence[str] | None, n: int
) -> FrameSums:
    """Per-frame sums of every Ratio of `metrics` over n records (Distinct metrics are skipped:
    they have no interval). `frames`: the frame id of each record, or None (one frame each)."""
    builder = FrameSumsBuilder(frames, n)
    for key, metric in metrics.items():
        builder.add(key, metric)
    return builder.result()


def _draws(n_frames: int, samples: int, seed: int) -> Iterator[tuple[int, np.ndarray]]:
    """(first replicate, draws (rows, n_frames) int64) block by block: each replicate draws its
    n_frames frames as one row of the generator's stream, so the draws depend only on
    (n_frames, samples, seed), not on the blocking."""
    rng = np.random.default_rng(seed)
    block = max(1, _CHUNK_ELEMENTS // n_frames)
    for start in range(0, samples, block):
        yield start, rng.integers(0, n_frames, size=(min(block, samples - start), n_frames))


_FLOAT32_EXACT = 2**24
"""Integers below 2**24 are exact in float32: a count-weighted sum of an integer column c over F
frames is at most F * max|c| at every step, so below this bound a float32 product is exact."""


def replicate_values(columns: np.ndarray, pairs: Sequence[Entry], *, samples: int, seed: int) -> np.ndarray:
    """(samples, len(pairs)) replicate values of per-cluster sum `columns` (F, C), every entry under
    the same draws: num / den for a (num column, den column) entry (NaN where den is 0), the
    combiner of the drawn count sums for a (combiner, column, ...) entry (NaN where undefined).

    A column's replicate sums do not depend on where the column sits in `columns`, so two
    runs with the same per-frame sums get bit-identical replicates (a paired difference of
    exactly 0) however their columns are laid out: integer columns (counts, nearly all) go
    through one matrix product, whose integer sums are exact in any order (in float32 when
    every partial sum stays below 2**24, else in float64); any other column is summed on its
    own, by the same call whatever its position."""
    n_frames = columns.shape[0]
    out = np.full((samples, len(pairs)), np.nan)
    if n_frames == 0 or samples <= 0 or not pairs:
        return out
    ratios = [j for j, p in enumerate(pairs) if not isinstance(p[0], str)]
    pooled = [j for j, p in enumerate(pairs) if isinstance(p[0], str)]
    num_idx = np.array([pairs[j][0] for j in ratios], dtype=np.int64)
    den_idx = np.array([pairs[j][1] for j in ratios], dtype=np.int64)
    bound = np.abs(columns).max(axis=0, initial=0)
    # 2**40 leaves room for 1,000s of draws of a frame before a sum leaves float64's exact integers
    exact = np.all(columns == np.round(columns), axis=0) & (bound < 2**40)
    narrow = exact & (bound * n_frames < _FLOAT32_EXACT)
    small, wide, other = np.flatnonzero(narrow), np.flatnonzero(exact & ~narrow), np.flatnonzero(~exact)
    small_columns = np.ascontiguousarray(columns[:, small], dtype=np.float32)

    def summed(start: int, draws: np.ndarray) -> None:
        """Replicates start.. of one block of draws: each frame's draw count, then the sums."""
        counts = np.empty(draws.shape, dtype=np.float32)  # exact: a count is at most n_frames < 2**24
        for row, drawn in zip(counts, draws, strict=True):  # a row's draws stay in cache as they are counted
            row[:] = np.bincount(drawn, minlength=n_frames)
        sums = np.empty((len(counts), columns.shape[1]))
        sums[:, small] = counts @ small_columns
        if wide.size or other.size:
            weights = counts.astype(np.float64)
            sums[:, wide] = weights @ columns[:, wide]
            for j in other:
                sums[:, j] = weights @ np.ascontiguousarray(columns[:, j])
        rows = slice(start, start + len(counts))
        nums, dens = sums[:, num_idx], sums[:, den_idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[rows, ratios] = np.where(dens > 0, nums / dens, np.nan)
        for j in pooled:
            name, *cols = pairs[j]
            out[rows, j] = COMBINERS[name](*(sums[:, c] for c in cols))

    # The generator's stream is sequential; counting and summing a block is not: a second thread
    # sums block k while this one draws block k + 1 (numpy releases the GIL in both), one block
    # in flight at a time, so the draws stay in their order and the result does not depend on it.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="bootstrap") as pool:
        pending = None
        for start, draws in _draws(n_frames, samples, seed):
            if pending is not None:
                pending.result()
            pending = pool.submit(summed, start, draws)
        if pending is not None:
            pending.result()
    return out


def skipped(values: np.ndarray) -> int:
    """Replicates where the metric is undefined (NaN): skipped by `percentile_interval`."""
    return int(np.isnan(values).sum())


def percentile_interval(
    values: np.ndarray, confidence: float = BOOTSTRAP_CONFIDENCE
) -> tuple[float, float] | None:
    """The central `confidence` percentile interval of the defined (non-NaN) replicate values;
    None when none is defined or more than BOOTSTRAP_MAX_SKIPPED of them are not (SPEC section 10,
    v1.2: an interval over the few resamples where a rare denominator happened to be drawn would
    describe those resamples, not the metric)."""
    undefined = skipped(values)
    if undefined == values.size or undefined > BOOTSTRAP_MAX_SKIPPED * values.size:
        return None
    values = values[~np.isnan(values)]
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(values, [tail, 100.0 - tail])
    return float(low), float(high)


class Resampled(NamedTuple):
    """One metric's bootstrap: its percentile interval (None: undefined, see percentile_interval)
    and the replicates where it was undefined."""

    interval: tuple[float, float] | None
    skipped: int


def resample(
    sums: FrameSums,
    keys: Sequence[Hashable] | None = None,
    *,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = BOOTSTRAP_CONFIDENCE,
) -> dict[Hashable, Resampled]:
    """Resampled intervals of the keys of `sums` (all of them for None). With fewer than two
    clusters there is nothing to resample: every interval is None (SPEC section 10, v1.2)."""
    keys = list(sums.where) if keys is None else list(keys)
    if len(sums.frames) < 2 or samples <= 0:
        return {key: Resampled(None, 0) for key in keys}
    values = replicate_values(sums.columns, [sums.where[k] for k in keys], samples=samples, seed=seed)
    return {
        key: Resampled(percentile_interval(values[:, j], confidence), skipped(values[:, j]))
        for j, key in enumerate(keys)
    }


def bootstrap_intervals(
    metrics: Mapping[Hashable, Ratio | Pooled | Distinct | None],
    n: int,
    *,
    frames: Sequence[str] | None = None,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = BOOTSTRAP_CONFIDENCE,
) -> dict[Hashable, tuple[float, float] | None]:
    """(low, high) per metric key over n records, or None where no interval is defined.

    `frames`: the cluster id of each record (its scene under SPEC v1.2, its frame under v1.1);
    None resamples records. A Distinct metric (distinct outputs / records) gets None: resampling
    with replacement duplicates records, so every replicate undercounts (about 63% for
    all-distinct outputs) and the percentile interval would not even contain the estimate."""
    out: dict[Hashable, tuple[float, float] | None] = {key: None for key in metrics}
    if n == 0:
        return out
    drawn = resample(frame_sums(metrics, frames, n), samples=samples, seed=seed, confidence=confidence)
    out.update({key: r.interval for key, r in drawn.items()})
    return out
