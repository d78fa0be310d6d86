"""Rank agreement of zone rankings (Q3): top-1 and Kendall's tau-b (docs/metrics.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence


def kendall_tau_b(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Kendall's tau-b of two paired score vectors; None when undefined (a constant vector
    or fewer than two items). Matches scipy.stats.kendalltau(x, y, variant="b")."""
    n = len(x)
    concordant = discordant = ties_x = ties_y = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx = x[i] - x[j]
            dy = y[i] - y[j]
            if dx == 0 and dy == 0:
                continue
            if dx == 0:
                ties_x += 1
            elif dy == 0:
                ties_y += 1
            elif (dx > 0) == (dy > 0):
                concordant += 1
            else:
                discordant += 1
    denom = math.sqrt((concordant + discordant + ties_x) * (concordant + discordant + ties_y))
    return (concordant - discordant) / denom if denom > 0 else None


def completed_order(predicted: Sequence[str] | None, truth: Sequence[str]) -> list[str]:
    """The predicted order of the truth's zones (SPEC section 10, v1.2): the truth zones as listed
    (a zone listed twice at its first place; listed zones outside the truth ignored), then the
    unlisted truth zones in reverse truth order, the worst completion."""
    wanted = set(truth)
    listed = [z for z in dict.fromkeys(predicted or ()) if z in wanted]
    placed = set(listed)
    return listed + [z for z in reversed(truth) if z not in placed]


def ranking_tau(predicted: Sequence[str] | None, truth: Sequence[str]) -> float | None:
    """Per-record Kendall tau-b between the truth ranking and the completed predicted order of its
    zones; None when the truth has fewer than two zones (tau undefined; Q3 is asked only of frames
    with two or more). An unread or empty ranking gets the reverse order: -1. Both orders are
    permutations of the truth's zones, so tau-b has no ties here."""
    if len(truth) < 2:
        return None
    order = completed_order(predicted, truth)
    position = {z: i for i, z in enumerate(order)}
    return kendall_tau_b(list(range(len(truth))), [position[z] for z in truth])


def top1_correct(predicted: Sequence[str] | None, truth: Sequence[str]) -> bool:
    """The first predicted zone is the truth's first; an empty truth needs an empty prediction."""
    if predicted is None:
        return False
    if not truth:
        return len(predicted) == 0
    return len(predicted) > 0 and predicted[0] == truth[0]
