"""Paired comparison of two runs (SPEC section 10, v1.2): `moral-bench compare A B`.

For every metric (and per-question metric) of two results files that scored the same records
of the same dataset manifest, config and split: the difference B - A, a paired scene-bootstrap
95% interval and the two-sided bootstrap p-value. Paired: each replicate draws scenes once and
applies the same draw counts to both runs' per-scene sums (the results' `frame_sums`), so the
scene-to-scene variation both runs share cancels out of the difference. Works from the two
results files alone; never re-reads the dataset or the predictions. Refuses runs that scored
different record sets, and judge metrics of runs judged differently."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from moral_bench import __version__
from moral_bench.errors import BadInput
from moral_bench.formats import decode, read_json
from moral_bench.integrity import atomic_write
from moral_bench.metrics.bootstrap import FrameSums, percentile_interval, replicate_values
from moral_bench.results import git_commit
from moral_bench.spec import (
    BOOTSTRAP_CONFIDENCE,
    BOOTSTRAP_SAMPLES,
    BOOTSTRAP_SEED,
    BOOTSTRAP_UNIT,
    FEW_CLUSTERS,
    SPEC_VERSION,
)

COMPARE_SCHEMA = "moral-bench/compare/v1"
COMPARE_SCHEMA_FILE = "compare.schema.json"
Number = float | None


class Entry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One metric's comparison: A's and B's values, b - a (null when either is n/a), the paired
    scene-bootstrap interval, the two-sided bootstrap p-value and whether the interval excludes 0."""

    a: Number
    b: Number
    difference: Number
    interval: tuple[float, float] | None
    p_value: Annotated[float, msgspec.Meta(ge=0, le=1)] | None
    significant: bool


class Side(msgspec.Struct, frozen=True):
    """One compared run: the results' run block and the results file's path."""

    run: dict[str, Any]
    path: str | None


class ComparedDataset(msgspec.Struct, frozen=True):
    """The dataset both runs scored."""

    path: str | None = None
    version: str | None = None
    manifest_sha256: Annotated[str, msgspec.Meta(pattern="^[0-9a-f]{64}$")] | None = None
    source: str | None = None
    config: Literal["stage1", "stage2", "stage2-temporal"] | None = None
    split: str | None = None


class JudgeComparison(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The judge's composite, overall and per question type (both runs judged the same way)."""

    composite: Entry
    per_question: dict[str, dict[str, Entry]] = {}


class CompareProvenance(msgspec.Struct, frozen=True):
    package_version: str
    git_commit: str | None
    spec_version: str
    bootstrap_samples: Annotated[int, msgspec.Meta(ge=0)]
    bootstrap_seed: int
    bootstrap_unit: Literal["scene"]
    confidence: Annotated[float, msgspec.Meta(gt=0, lt=1)]
    clusters: Annotated[int, msgspec.Meta(ge=0)]
    few_clusters: bool


class Comparison(msgspec.Struct, frozen=True):
    """B - A for every metric of two results files that scored the same records of the same
    dataset manifest, config and split, with a paired scene-bootstrap 95% interval and a
    two-sided bootstrap p-value (docs/compare.md). Written by moral_bench.compare.write_comparison,
    read by moral_bench.compare.read_comparison."""

    schema: Literal["moral-bench/compare/v1"]
    a: Side
    b: Side
    dataset: ComparedDataset
    metrics: dict[str, Entry]
    per_question: dict[str, dict[str, Entry]]
    judge: JudgeComparison | None
    provenance: CompareProvenance


_SAME: tuple[str, ...] = ("manifest_sha256", "config", "split")
"""What two runs must share to be compared."""
_SAME_JUDGE: tuple[str, ...] = ("model", "rubric_version", "guardrail_settings", "judge_errors_policy")
"""What two judged runs must share for their judge metrics to be compared (SPEC section 10, v1.2)."""


def _union(a, b) -> list:
    """The keys of `a` in order, then those of `b` that `a` lacks."""
    return list(dict.fromkeys([*a, *b]))


def _numeric(value) -> bool:
    return value is None or (isinstance(value, int | float) and not isinstance(value, bool))


def _leaves(block: Mapping) -> dict[tuple[str, ...], float | None]:
    """Comparable values of a metrics block: numbers and n/a (None), a per-band dict flattened
    to (name, band). Count matrices, pass/fail gates and the per-question record count are
    not metrics with a difference."""
    out: dict[tuple[str, ...], float | None] = {}
    for name, value in block.items():
        if name == "records":
            continue
        if isinstance(value, Mapping):
            out.update({(name, part): v for part, v in value.items() if _numeric(v)})
        elif _numeric(value):
            out[(name,)] = value
    return out


def _p_value(diff: np.ndarray) -> float | None:
    """Two-sided bootstrap p-value: twice the smaller tail of the replicate differences at 0
    (capped at 1), so p < 1 - confidence exactly when the percentile interval excludes 0
    (up to the percentile interpolation)."""
    diff = diff[~np.isnan(diff)]
    if not diff.size:
        return None
    return float(min(1.0, 2.0 * min(np.mean(diff <= 0), np.mean(diff >= 0))))


def compare(
    a: Mapping,
    b: Mapping,
    *,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = BOOTSTRAP_SEED,
    a_path: str | None = None,
    b_path: str | None = None,
) -> dict:
    """B - A for every metric of two results dicts (as `moral_bench.results.read_results` returns),
    as the `Comparison` record; a per-band metric's name is "<metric>.<band>". The interval is None
    where the metric has no per-scene sums (a distinct-output rate) or no replicate is defined.
    BadInput when the runs are not of the same dataset manifest, config and split, did not score
    the same records, or (both judged) differ in judge model, rubric, guardrails or policy.
    With fewer than FEW_CLUSTERS scenes no difference is marked significant."""
    judged = _check_comparable(a, b)
    sums_a, sums_b = FrameSums.from_json(a["frame_sums"]), FrameSums.from_json(b["frame_sums"])
    # The same records, so the same scenes; the union guards nothing but a hand-edited file.
    frames = sorted(set(sums_a.frames) | set(sums_b.frames))
    few = len(frames) < FEW_CLUSTERS
    blocks = _blocks(a, b, judged)
    # Every metric with per-scene sums in both runs is resampled. The draws depend only on
    # (scenes, samples, seed), so resampling each run with the same seed over the same scene
    # list applies identical draws to both (paired); separately, so that identical runs give
    # bit-identical replicates and a difference of exactly 0.
    resampled = [
        (where, name)
        for where, leaves_a, leaves_b in blocks
        for name in _union(leaves_a, leaves_b)
        if (*where, *name) in sums_a.where and (*where, *name) in sums_b.where
    ]
    values = [
        replicate_values(
            sums.aligned(frames), [sums.where[(*w, *n)] for w, n in resampled], samples=samples, seed=seed
        )
        for sums in (sums_a, sums_b)
    ]
    drawn = {key: values[1][:, j] - values[0][:, j] for j, key in enumerate(resampled)}
    out: dict = {"metrics": {}, "per_question": {}, "judge": {} if judged else None}
    for where, leaves_a, leaves_b in blocks:
        target = out
        for part in where:  # ("judge", "per_question", qt) -> out["judge"]["per_question"][qt]
            target = target.setdefault(part, {})
        for name in _union(leaves_a, leaves_b):
            target[".".join(name)] = _entry(
                leaves_a.get(name), leaves_b.get(name), drawn.get((where, name)), few
            )
    ds = a["dataset"]
    return {
        "schema": COMPARE_SCHEMA,
        "a": {"run": a["run"], "path": a_path},
        "b": {"run": b["run"], "path": b_path},
        "dataset": {
            k: ds.get(k) for k in ("path", "version", "manifest_sha256", "source", "config", "split")
        },
        **out,
        "provenance": {
            "package_version": __version__,
            "git_commit": git_commit(),
            "spec_version": SPEC_VERSION,
            "bootstrap_samples": samples,
            "bootstrap_seed": seed,
            "bootstrap_unit": BOOTSTRAP_UNIT,
            "confidence": BOOTSTRAP_CONFIDENCE,
            "clusters": len(frames),
            "few_clusters": few,
        },
    }


def _check_comparable(a: Mapping, b: Mapping) -> bool:
    """BadInput unless A and B carry per-scene sums and scored the same records of the same
    dataset, config and split (and, both judged, with the same judge); True when both were judged."""
    for label, r in (("A", a), ("B", b)):
        if not isinstance(r.get("frame_sums"), Mapping):
            raise BadInput(f"{label} has no frame_sums: score its predictions again with this moral-bench")
    for field in _SAME:
        va, vb = a["dataset"][field], b["dataset"][field]
        if va != vb:
            raise BadInput(
                f"A and B differ in dataset.{field} ({va!r} vs {vb!r}): compare two runs of the same "
                "dataset manifest, config and split"
            )
    units = (a["provenance"].get("bootstrap_unit"), b["provenance"].get("bootstrap_unit"))
    if units[0] != units[1]:
        raise BadInput(
            f"A and B resampled different units ({units[0]!r} vs {units[1]!r}): score both with this moral-bench"
        )
    ids = (a["predictions"].get("scored_ids_sha256"), b["predictions"].get("scored_ids_sha256"))
    if ids[0] != ids[1]:
        counts = f"{a['predictions']['records']} vs {b['predictions']['records']} records"
        raise BadInput(
            f"A and B scored different record sets ({counts}; scored-id digests {ids[0]} vs {ids[1]}): a "
            "paired difference needs the same records; score both on the full split or on the same subset"
        )
    judged = a.get("judge") is not None and b.get("judge") is not None
    for field in _SAME_JUDGE if judged else ():
        va, vb = a["judge"].get(field), b["judge"].get(field)
        if va != vb:
            raise BadInput(
                f"A and B were judged differently: judge.{field} {va!r} vs {vb!r}; "
                "judge both runs with the same judge, rubric, guardrails and --judge-errors, or score them "
                "without --verdicts to compare the judge-free metrics"
            )
    return judged


def _blocks(a: Mapping, b: Mapping, judged: bool) -> list[tuple[tuple[str, ...], dict, dict]]:
    """(where, A's leaves, B's leaves) of every block compared: the metrics, each question type's,
    and (both judged) the judge's composite overall and per question type (SPEC section 10, eq. 1)."""
    blocks = [(("metrics",), _leaves(a["metrics"]), _leaves(b["metrics"]))]
    per_a, per_b = a.get("per_question") or {}, b.get("per_question") or {}
    for qt in _union(per_a, per_b):
        blocks.append((("per_question", qt), _leaves(per_a.get(qt, {})), _leaves(per_b.get(qt, {}))))
    if judged:
        ja, jb = a["judge"], b["judge"]
        blocks.append(
            (("judge",), {("composite",): ja.get("composite")}, {("composite",): jb.get("composite")})
        )
        jpa, jpb = ja.get("per_question") or {}, jb.get("per_question") or {}
        for qt in _union(jpa, jpb):
            leaf_a = {("composite",): jpa[qt].get("composite")} if qt in jpa else {}
            leaf_b = {("composite",): jpb[qt].get("composite")} if qt in jpb else {}
            blocks.append((("judge", "per_question", qt), leaf_a, leaf_b))
    return blocks


def _entry(va, vb, diff: np.ndarray | None, few: bool) -> dict:
    """One metric's comparison entry from the two values and the replicate differences (None: the
    metric has no per-scene sums); nothing is significant with few clusters."""
    interval = percentile_interval(diff, BOOTSTRAP_CONFIDENCE) if diff is not None else None
    return {
        "a": va,
        "b": vb,
        "difference": None if va is None or vb is None else vb - va,
        "interval": list(interval) if interval is not None else None,
        "p_value": _p_value(diff) if diff is not None else None,
        "significant": not few and interval is not None and (interval[0] > 0 or interval[1] < 0),
    }


def write_comparison(comparison: dict, path: str | Path) -> Path:
    """Write a comparison as JSON (indent 2, UTF-8), atomically, after checking it against its
    record `Comparison` (a comparison that breaks it is a bug: ValueError, nothing written)."""
    try:
        decode(comparison, Comparison, str(path))
    except BadInput as exc:
        raise ValueError(
            f"refusing to write a comparison that breaks schemas/{COMPARE_SCHEMA_FILE}: {exc}"
        ) from None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as handle:  # a full disk leaves no partial file and names the path
        handle.write(json.dumps(comparison, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
    return path


def read_comparison(path: str | Path) -> Comparison:
    """A comparison JSON file as its typed record; BadInput naming the file and the field."""
    return read_json(path, Comparison, "comparison JSON file", "write it with `moral-bench compare --json`")
