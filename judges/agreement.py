"""Agreement statistics between judge scores and ratings on the 1-5 scale (pure numpy).

Spearman's rho and Kendall's tau-b from dense codes, quadratic weighted kappa from a confusion
matrix and ordinal Krippendorff's alpha from unit x category counts, each None where it is
undefined; `Pool` precomputes a pool of items so that a bootstrap resample's STATISTICS are a
gather and O(n) (judges/calibrate.py draws the resamples).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from moral_bench.judges.verdicts import SCORE_MAX, SCORE_MIN

CATEGORIES = np.arange(SCORE_MIN, SCORE_MAX + 1)
STATISTICS: tuple[str, ...] = (
    "spearman",
    "kendall_tau_b",
    "quadratic_weighted_kappa",
    "krippendorff_alpha",
    "mae",
)


def _codes(values: np.ndarray) -> np.ndarray:
    """Dense integer codes 0..K-1 of the values in ascending order."""
    return np.unique(values, return_inverse=True)[1].ravel()


def _average_ranks(codes: np.ndarray, n_codes: int) -> np.ndarray:
    """1-based ranks with ties averaged, from dense codes (O(n))."""
    counts = np.bincount(codes, minlength=n_codes)
    below = np.cumsum(counts) - counts
    return (below + (counts + 1) / 2.0)[codes]


def _pearson(x: np.ndarray, y: np.ndarray) -> float | None:
    dx, dy = x - x.mean(), y - y.mean()
    denom = np.sqrt((dx * dx).sum() * (dy * dy).sum())
    return float((dx * dy).sum() / denom) if denom > 0 else None


def _spearman_codes(cx: np.ndarray, kx: int, cy: np.ndarray, ky: int) -> float | None:
    if len(cx) < 2:
        return None
    return _pearson(_average_ranks(cx, kx), _average_ranks(cy, ky))


def _kendall_codes(cx: np.ndarray, kx: int, cy: np.ndarray, ky: int) -> float | None:
    """Kendall's tau-b (metrics.ranking.kendall_tau_b) from a kx x ky contingency table of the codes
    (O(n + kx ky)): the bootstrap's form of the one tau-b."""
    n = len(cx)
    if n < 2:
        return None
    table = np.bincount(cx * ky + cy, minlength=kx * ky).reshape(kx, ky).astype(np.float64)
    # after[i, j] = pairs strictly greater in both; before_y[i, j] = greater in x, smaller in y
    suffix = table[::-1, ::-1].cumsum(0).cumsum(1)[::-1, ::-1]
    after = np.zeros_like(table)
    after[:-1, :-1] = suffix[1:, 1:]
    prefix_y = table[::-1, :].cumsum(0)[::-1, :].cumsum(1)
    before_y = np.zeros_like(table)
    before_y[:-1, 1:] = prefix_y[1:, :-1]
    concordant = (table * after).sum()
    discordant = (table * before_y).sum()
    n0 = n * (n - 1) / 2.0
    rows, cols = table.sum(1), table.sum(0)
    n1 = (rows * (rows - 1) / 2.0).sum()
    n2 = (cols * (cols - 1) / 2.0).sum()
    denom = np.sqrt((n0 - n1) * (n0 - n2))
    return float((concordant - discordant) / denom) if denom > 0 else None


def spearman(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Spearman's rho (ties averaged); None when fewer than 2 pairs or a constant side."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    cx, cy = _codes(x), _codes(y)
    return _spearman_codes(cx, int(cx.max(initial=-1)) + 1, cy, int(cy.max(initial=-1)) + 1)


def _kappa_from_confusion(confusion: np.ndarray) -> float | None:
    total = confusion.sum()
    if total == 0:
        return None
    k = confusion.shape[0]
    weights = (np.arange(k)[:, None] - np.arange(k)[None, :]) ** 2
    expected = np.outer(confusion.sum(1), confusion.sum(0)) / total
    denom = (weights * expected).sum()
    return float(1.0 - (weights * confusion).sum() / denom) if denom > 0 else None


def quadratic_weighted_kappa(a: Sequence[int], b: Sequence[int]) -> float | None:
    """Cohen's kappa with quadratic weights over the categories 1-5 (pairs a[i], b[i])."""
    a, b = np.asarray(a, dtype=int) - SCORE_MIN, np.asarray(b, dtype=int) - SCORE_MIN
    k = len(CATEGORIES)
    confusion = np.bincount(a * k + b, minlength=k * k).reshape(k, k).astype(np.float64)
    return _kappa_from_confusion(confusion)


def _alpha_from_counts(counts: np.ndarray) -> float | None:
    """Ordinal Krippendorff's alpha from unit x category value counts (categories in order)."""
    m = counts.sum(1)
    pairable = m >= 2
    counts = counts[pairable].astype(np.float64)
    if counts.shape[0] == 0:
        return None
    w = 1.0 / (m[pairable] - 1.0)
    # coincidence matrix: o_ck = sum_u n_uc (n_uk - [c == k]) / (m_u - 1)
    coincidence = (counts * w[:, None]).T @ counts - np.diag((counts * w[:, None]).sum(0))
    n_c = coincidence.sum(1)
    n = n_c.sum()
    # ordinal metric: delta^2(c, k) = (sum_{g=c..k} n_g - (n_c + n_k) / 2)^2
    cum = np.concatenate([[0.0], np.cumsum(n_c)])
    lo = np.minimum.outer(np.arange(len(n_c)), np.arange(len(n_c)))
    hi = np.maximum.outer(np.arange(len(n_c)), np.arange(len(n_c)))
    delta2 = (cum[hi + 1] - cum[lo] - (n_c[:, None] + n_c[None, :]) / 2.0) ** 2
    expected = (np.outer(n_c, n_c) * delta2).sum()
    if expected <= 0:
        return None
    return float(1.0 - (n - 1.0) * (coincidence * delta2).sum() / expected)


def krippendorff_alpha_ordinal(units: Sequence[Sequence[int]]) -> float | None:
    """Ordinal Krippendorff's alpha; units[u] = the values (1-5) the coders gave unit u (any
    number; units with fewer than two values are not pairable and drop out)."""
    counts = np.zeros((len(units), len(CATEGORIES)), dtype=np.int64)
    for u, values in enumerate(units):
        for v in values:
            counts[u, int(v) - SCORE_MIN] += 1
    return _alpha_from_counts(counts)


class Pool:
    """Precomputed codes of a pool of items (judge score, mean human score, human value counts), so
    each bootstrap statistic is a gather + O(n)."""

    def __init__(self, judge: np.ndarray, human_mean: np.ndarray, human_counts: np.ndarray):
        self.judge_codes = judge - SCORE_MIN
        self.human_values, self.human_codes = np.unique(human_mean, return_inverse=True)
        self.human_codes = self.human_codes.ravel()
        self.judge = judge
        self.human_mean = human_mean
        self.human_counts = human_counts
        k = len(CATEGORIES)
        self.judge_onehot = np.eye(k, dtype=np.int64)[self.judge_codes]  # (n, k); (0, k) for no items

    def statistics(self, idx: np.ndarray) -> dict[str, float | None]:
        k, kh = len(CATEGORIES), len(self.human_values)
        cj, ch = self.judge_codes[idx], self.human_codes[idx]
        confusion = (self.judge_onehot[idx].T @ self.human_counts[idx]).astype(np.float64)
        n = len(idx)
        return {
            "spearman": _spearman_codes(cj, k, ch, kh),
            "kendall_tau_b": _kendall_codes(cj, k, ch, kh),
            "quadratic_weighted_kappa": _kappa_from_confusion(confusion),
            "krippendorff_alpha": _alpha_from_counts(self.human_counts[idx] + self.judge_onehot[idx]),
            "mae": float(np.abs(self.judge[idx] - self.human_mean[idx]).mean()) if n else None,
        }
