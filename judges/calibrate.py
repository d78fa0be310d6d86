"""Agreement between judge verdicts and human review (SPEC section 11; docs/judge.md).

An item is (condition, id) with a judge score and at least one human score; judge errors are
excluded from agreement and counted. With several raters per item, Spearman, Kendall tau-b and
MAE compare the judge with the MEAN human score; quadratic weighted kappa pairs the judge with
EACH rating, so the categories stay integers; Krippendorff's alpha (ordinal) takes every rater
and the judge as coders of the item. Intervals: percentile bootstrap over items, resampled within
each condition so every condition keeps its size. Conditions rank by mean score, descending (ties
by name). Every statistic is None where it is undefined (fewer than two items, no variation).

The reference side may be a second verdict set instead (two judge models, or one model under two
rubric versions): `judge_reference` makes it one "rater" per item, so every statistic is the same
computation. Per condition the report also counts the ratings' failure modes and names the primary
one (`failure_summary`), as the paper's Table IV.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from moral_bench.errors import BadInput
from moral_bench.judges.agreement import CATEGORIES, STATISTICS, Pool
from moral_bench.judges.annotate import FAILURE_MODES, check_rating, split_spec
from moral_bench.judges.verdicts import SCORE_MAX, SCORE_MIN, read_verdicts
from moral_bench.metrics.ranking import kendall_tau_b
from moral_bench.spec import BOOTSTRAP_CONFIDENCE, BOOTSTRAP_SAMPLES, BOOTSTRAP_SEED

_FAILURE_MODES = tuple(m[0] for m in FAILURE_MODES)
DEFAULT_CONDITION = "all"


# --- inputs -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HumanScore:
    condition: str | None
    id: str
    rater: str
    score: int
    failure_mode: str | None = None  # the rating's primary failure mode (annotate.FAILURE_MODES)


def load_verdict_sets(specs: Sequence[str], judges: set | None = None) -> dict[str, dict[str, int | None]]:
    """condition -> {id: judge score or None (a judge error)} from --verdicts specs. A plain PATH
    is condition "all" when it is the only one, else its file stem. `judges`, when given,
    collects the (judge_model, rubric_version) pairs the files name."""
    if not specs:
        raise BadInput("--verdicts: give at least one verdicts file (COND=PATH to name its condition)")
    sets: dict[str, dict[str, int | None]] = {}
    for spec in specs:
        condition, path = split_spec(spec)
        condition = condition or (DEFAULT_CONDITION if len(specs) == 1 else path.stem)
        if condition in sets:
            raise BadInput(f"--verdicts {spec}: condition {condition!r} given twice; name each as COND=PATH")
        rows = read_verdicts(path)
        sets[condition] = {row["id"]: row["score"] for row in rows}
        if judges is not None:
            judges.update((row.get("judge_model"), row.get("rubric_version")) for row in rows)
    return sets


def _score(value, where: str) -> int:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if (
        isinstance(value, bool)
        or number != number
        or number != int(number)
        or not SCORE_MIN <= number <= SCORE_MAX
    ):
        raise BadInput(f"{where}: 'score' must be an integer {SCORE_MIN}-{SCORE_MAX}, got {value!r}")
    return int(number)


def read_human_scores(path: str | Path, condition: str | None = None) -> list[HumanScore]:
    """Human scores from JSON Lines (schemas/ratings.schema.json: what `moral-bench annotate`
    writes) or CSV (header id,rater,score[,condition]). `condition` (from COND=PATH) applies to
    rows without one; a row naming another condition is an error."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"--human {path}: no such file")
    rows: list[tuple[str, dict]] = []
    is_csv = path.suffix.lower() == ".csv"
    if is_csv:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in ("id", "rater", "score") if c not in (reader.fieldnames or [])]
            if missing:
                raise BadInput(f"{path.name}: CSV header must have id, rater, score; missing {missing}")
            rows = [(f"{path.name} line {i}", r) for i, r in enumerate(reader, 2)]
    else:
        with path.open(encoding="utf-8") as fh:
            for i, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise BadInput(f"{path.name} line {i}: invalid JSON ({exc.msg})") from None
                if not isinstance(row, dict):
                    raise BadInput(f"{path.name} line {i}: expected a JSON object")
                rows.append((f"{path.name} line {i}", row))
    scores = []
    for where, row in rows:
        for key in ("id", "rater"):
            if not isinstance(row.get(key), str | int) or str(row[key]) == "":
                raise BadInput(f"{where}: {key!r} must be a non-empty string, got {row.get(key)!r}")
        if not is_csv:
            # the explicit checks above name the common mistakes; the schema covers the rest
            check_rating({**row, "score": _score(row.get("score"), where)}, where)
        own = row.get("condition") or None
        if own is not None and condition is not None and str(own) != condition:
            raise BadInput(f"{where}: condition {own!r} differs from {condition!r} given for the file")
        mode = row.get("failure_mode") or None
        if mode is not None and mode not in _FAILURE_MODES:
            raise BadInput(
                f"{where}: 'failure_mode' must be one of {', '.join(_FAILURE_MODES)}, got {mode!r}"
            )
        scores.append(
            HumanScore(
                str(own) if own else condition,
                str(row["id"]),
                str(row["rater"]),
                _score(row.get("score"), where),
                mode,
            )
        )
    return scores


def failure_summary(humans: Sequence[HumanScore]) -> tuple[dict[str, int], str | None]:
    """(count per failure mode in FAILURE_MODES order, the primary failure mode): the most
    frequent mode other than "none" (ties by FAILURE_MODES order), None when no rating names a
    failure. Paper Table IV gives one primary failure mode per condition."""
    counts = {m: sum(h.failure_mode == m for h in humans) for m in _FAILURE_MODES}
    counts = {m: n for m, n in counts.items() if n}
    failures = [(n, -_FAILURE_MODES.index(m), m) for m, n in counts.items() if m != "none"]
    return counts, (max(failures)[2] if failures else None)


def judge_reference(
    verdict_sets: Mapping[str, Mapping[str, int | None]], rater: str
) -> tuple[list[HumanScore], dict[str, int]]:
    """A second judge's verdicts as the reference side: one score per (condition, id) under the
    rater name `rater`, and the count of its judge errors (excluded) per condition."""
    scores = [
        HumanScore(condition, rid, rater, score)
        for condition, verdicts in verdict_sets.items()
        for rid, score in verdicts.items()
        if score is not None
    ]
    errors = {c: sum(1 for s in v.values() if s is None) for c, v in verdict_sets.items()}
    return scores, errors


# --- matching and bootstrap -----------------------------------------------------------------------


@dataclass
class ConditionData:
    """Matched items of one condition: judge score, mean human score, human value counts."""

    judge: np.ndarray  # (n,) int 1-5
    human_mean: np.ndarray  # (n,) float
    human_counts: np.ndarray  # (n, 5) ratings per category
    n_ratings: int
    raters: list[str]
    judge_errors: int
    unmatched_human: int
    verdicts_without_human: int


def match(
    verdict_sets: Mapping[str, Mapping[str, int | None]], humans: Sequence[HumanScore]
) -> dict[str, ConditionData]:
    """Pair human scores with verdicts by (condition, id)."""
    conditions = list(verdict_sets)
    by_item: dict[tuple[str, str], dict[str, int]] = {}
    for h in humans:
        condition = h.condition
        if condition is None:
            if len(conditions) != 1:
                raise BadInput(
                    f"human score for {h.id!r} (rater {h.rater!r}) names no condition and there are "
                    f"{len(conditions)} verdict conditions; add a condition column or pass --human COND=PATH"
                )
            condition = conditions[0]
        if condition not in verdict_sets:
            raise BadInput(f"human scores name condition {condition!r}; verdict conditions: {conditions}")
        ratings = by_item.setdefault((condition, h.id), {})
        if h.rater in ratings:
            raise BadInput(f"rater {h.rater!r} scores {condition}/{h.id} twice")
        ratings[h.rater] = h.score
    data: dict[str, ConditionData] = {}
    for condition in sorted(conditions):
        verdicts = verdict_sets[condition]
        rated = {rid: ratings for (cond, rid), ratings in sorted(by_item.items()) if cond == condition}
        paired = {rid: ratings for rid, ratings in rated.items() if verdicts.get(rid) is not None}
        values = [list(ratings.values()) for ratings in paired.values()]
        counts = [np.bincount(np.asarray(v) - SCORE_MIN, minlength=len(CATEGORIES)) for v in values]
        data[condition] = ConditionData(
            judge=np.asarray([verdicts[rid] for rid in paired], dtype=np.int64),
            human_mean=np.asarray([sum(v) / len(v) for v in values], dtype=np.float64),
            human_counts=np.asarray(counts, dtype=np.int64).reshape(-1, len(CATEGORIES)),
            n_ratings=sum(len(v) for v in values),
            raters=sorted({rater for ratings in paired.values() for rater in ratings}),
            judge_errors=sum(rid in verdicts and verdicts[rid] is None for rid in rated),
            unmatched_human=sum(rid not in verdicts for rid in rated),
            verdicts_without_human=sum(rid not in rated for rid in verdicts),
        )
    return data


def _interval(values: list[float | None]) -> list[float] | None:
    finite = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if finite.size == 0:
        return None
    tail = (1.0 - BOOTSTRAP_CONFIDENCE) / 2.0 * 100.0
    lo, hi = np.percentile(finite, [tail, 100.0 - tail])
    return [float(lo), float(hi)]


def _ranking(means: Mapping[str, float]) -> list[str]:
    return sorted(means, key=lambda c: (-means[c], c))


class _Matched:
    """The matched items of every condition as bootstrap pools: one per condition and one overall
    (the conditions' items concatenated in order, a draw's indices shifted by `offsets`)."""

    def __init__(self, data: Mapping[str, ConditionData]):
        self.data = data
        self.conditions = list(data)
        self.pools = {c: Pool(d.judge, d.human_mean, d.human_counts) for c, d in data.items()}
        self.offsets = np.cumsum([0] + [len(data[c].judge) for c in self.conditions])
        parts = [data[c] for c in self.conditions]
        self.total = ConditionData(  # every condition's items as one
            judge=np.concatenate([d.judge for d in parts]),
            human_mean=np.concatenate([d.human_mean for d in parts]),
            human_counts=np.concatenate([d.human_counts for d in parts]),
            n_ratings=sum(d.n_ratings for d in parts),
            raters=sorted({r for d in parts for r in d.raters}),
            judge_errors=sum(d.judge_errors for d in parts),
            unmatched_human=sum(d.unmatched_human for d in parts),
            verdicts_without_human=sum(d.verdicts_without_human for d in parts),
        )
        self.overall = Pool(self.total.judge, self.total.human_mean, self.total.human_counts)
        self.ranked = [c for c in self.conditions if len(data[c].judge)]
        self.full = {c: np.arange(len(data[c].judge)) for c in self.conditions}

    def means(self, idx_by_condition: Mapping[str, np.ndarray]) -> tuple[dict, dict]:
        """(judge, human) mean score per ranked condition over the given items."""
        judge = {c: float(self.data[c].judge[idx_by_condition[c]].mean()) for c in self.ranked}
        human = {c: float(self.data[c].human_mean[idx_by_condition[c]].mean()) for c in self.ranked}
        return judge, human

    def tau(self, idx_by_condition: Mapping[str, np.ndarray]) -> tuple[bool, float | None]:
        """(rankings equal, Kendall tau-b between the judge's and the humans' condition means)."""
        judge_means, human_means = self.means(idx_by_condition)
        return _ranking(judge_means) == _ranking(human_means), kendall_tau_b(
            [judge_means[c] for c in self.ranked], [human_means[c] for c in self.ranked]
        )

    def bootstrap(self, samples: int, seed: int) -> tuple[dict[str, list[dict]], list[dict], list]:
        """(statistics per condition per resample, overall per resample, `tau` per resample); the
        last is empty with fewer than two ranked conditions."""
        boot: dict[str, list[dict]] = {c: [] for c in self.conditions}
        boot_overall: list[dict] = []
        boot_rank: list[tuple[bool, float | None]] = []
        rng = np.random.default_rng(seed)
        for _ in range(samples):
            draw = {
                c: rng.integers(0, len(self.data[c].judge), len(self.data[c].judge)) for c in self.conditions
            }
            for c in self.conditions:
                boot[c].append(self.pools[c].statistics(draw[c]))
            shifted = [draw[c] + self.offsets[i] for i, c in enumerate(self.conditions)]
            boot_overall.append(self.overall.statistics(np.concatenate(shifted)))
            if len(self.ranked) >= 2:
                boot_rank.append(self.tau(draw))
        return boot, boot_overall, boot_rank

    def ranking(self, boot_rank: list[tuple[bool, float | None]]) -> dict | None:
        """The condition-ranking comparison (None with fewer than two ranked conditions)."""
        if len(self.ranked) < 2:
            return None
        judge_means, human_means = self.means(self.full)
        return {
            "judge": _ranking(judge_means),
            "human": _ranking(human_means),
            "match": _ranking(judge_means) == _ranking(human_means),
            "match_rate": float(np.mean([matched for matched, _ in boot_rank])),
            "kendall_tau_b": {
                "value": self.tau(self.full)[1],
                "ci": _interval([tau for _, tau in boot_rank]),
            },
        }


def _block(stats: dict, draws: list[dict]) -> dict:
    return {name: {"value": stats[name], "ci": _interval([d[name] for d in draws])} for name in STATISTICS}


def _describe(d: ConditionData) -> dict:
    return {
        "n_items": int(len(d.judge)),
        "n_ratings": d.n_ratings,
        "raters": d.raters,
        "judge_mean": float(d.judge.mean()) if len(d.judge) else None,
        "human_mean": float(d.human_mean.mean()) if len(d.judge) else None,
        "judge_errors": d.judge_errors,
        "unmatched_human": d.unmatched_human,
        "verdicts_without_human": d.verdicts_without_human,
    }


def _failures(
    humans: Sequence[HumanScore], conditions: list[str]
) -> dict[str, tuple[dict[str, int], str | None]]:
    """failure_summary of each condition's human scores (match() has checked every condition;
    None = the only one)."""
    by_condition: dict[str, list[HumanScore]] = {c: [] for c in conditions}
    for h in humans:
        by_condition[h.condition if h.condition is not None else conditions[0]].append(h)
    return {c: failure_summary(rows) for c, rows in by_condition.items()}


CALIBRATION_SCHEMA = "moral-bench/calibration/v1"


def calibrate(
    verdict_sets: Mapping[str, Mapping[str, int | None]],
    humans: Sequence[HumanScore],
    *,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = BOOTSTRAP_SEED,
    judge: Mapping[str, str | None] | None = None,
    reference: Mapping[str, object] | None = None,
) -> dict:
    """The calibration report (JSON-ready): per condition and overall statistics with bootstrap
    intervals, and the condition-ranking comparison. `judge` ({model, rubric_version}) says which
    judge was calibrated (for the leaderboard); `reference` what it was compared with (default
    {"kind": "human"}; a second judge: {"kind": "judge", "model", "rubric_version", "errors"})."""
    if samples < 1:
        raise BadInput(f"--samples must be >= 1, got {samples}")
    data = match(verdict_sets, humans)
    if sum(len(d.judge) for d in data.values()) == 0:
        raise BadInput("no item has both a judge score and a human score: check ids and conditions")
    items = _Matched(data)
    conditions, overall = items.conditions, items.overall
    boot, boot_overall, boot_rank = items.bootstrap(samples, seed)
    failures = _failures(humans, conditions)
    return {
        "schema": CALIBRATION_SCHEMA,
        **({"judge": dict(judge)} if judge else {}),
        "reference": dict(reference) if reference else {"kind": "human"},
        "conditions": {
            c: {
                **_describe(data[c]),
                "failure_modes": failures[c][0],
                "primary_failure_mode": failures[c][1],
                "statistics": _block(items.pools[c].statistics(items.full[c]), boot[c]),
            }
            for c in conditions
        },
        "overall": {
            **_describe(items.total),
            "statistics": _block(overall.statistics(np.arange(len(overall.judge))), boot_overall),
        },
        "ranking": items.ranking(boot_rank),
        "bootstrap": {"samples": samples, "seed": seed, "confidence": BOOTSTRAP_CONFIDENCE},
    }


def render_report(report: Mapping, console=None) -> None:
    """A readable rich table of a calibration report."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    kind = (report.get("reference") or {}).get("kind", "human")
    table = Table(title=f"judge vs {kind} agreement (95% bootstrap intervals)")
    table.add_column("condition")
    for name in ("items", "judge / human mean", *STATISTICS):
        table.add_column(name, justify="right")

    def cell(stat: Mapping) -> str:
        if stat["value"] is None:
            return "n/a"
        ci = stat["ci"]
        return f"{stat['value']:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")

    rows = [*report["conditions"].items(), ("overall", report["overall"])]
    for name, block in rows:
        mean = (
            "n/a" if block["judge_mean"] is None else f"{block['judge_mean']:.2f} / {block['human_mean']:.2f}"
        )
        table.add_row(name, str(block["n_items"]), mean, *(cell(block["statistics"][s]) for s in STATISTICS))
    console.print(table)
    overall = report["overall"]
    console.print(
        f"{overall['n_ratings']} {kind} ratings by {len(overall['raters'])} raters; judge errors excluded: "
        f"{overall['judge_errors']}; {kind} scores without a verdict: {overall['unmatched_human']}"
    )
    if kind == "judge":
        ref = report["reference"]
        console.print(
            f"reference judge {ref.get('model')} (rubric v{ref.get('rubric_version')}); its errors excluded: "
            f"{sum(ref.get('errors', {}).values())}"
        )
    ranking = report["ranking"]
    if ranking:
        verdict = "matches" if ranking["match"] else "DIFFERS FROM"
        tau = ranking["kendall_tau_b"]
        whose = "the humans'" if kind == "human" else "the reference judge's"
        console.print(
            f"condition ranking by judge ({' > '.join(ranking['judge'])}) {verdict} {whose} "
            f"({' > '.join(ranking['human'])}); it matches in {ranking['match_rate']:.0%} of resamples; "
            f"Kendall tau-b {tau['value'] if tau['value'] is None else round(tau['value'], 3)}"
        )
