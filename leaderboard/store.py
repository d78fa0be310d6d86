"""The results store: a folder of JSON files, one per scored run (plus calibration files).

Results files (`moral-bench score --json`) are read through `moral_bench.results.read_results`,
which validates them; calibration files (`moral-bench calibrate --json`, the shape in
docs/leaderboard.md) here. Both become typed records, strictly: a malformed file is a BadInput
naming the file, the field and what was expected.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from moral_bench.dataset import base_config
from moral_bench.errors import BadInput
from moral_bench.formats import decode
from moral_bench.judges.calibrate import CALIBRATION_SCHEMA
from moral_bench.leaderboard.paper import MODEL_CONDITIONS, REFERENCE_BASELINES, condition_rank
from moral_bench.results import ABSENT, RESULTS_SCHEMA, ActionMixBlock, JudgeResults, read_results
from moral_bench.spec import CONSTANT_BASELINES, STAGE_CONFIGS, TEMPORAL_CONFIG

_FIX = "write results with `moral-bench score --json`"
RUN_CONFIGS: tuple[str, ...] = (*STAGE_CONFIGS, TEMPORAL_CONFIG)
"""The configs a run is scored on (their variants are the robustness table's)."""


@dataclass(frozen=True)
class Provenance:
    """What a measured row was measured on, and where its numbers came from."""

    results_path: str
    source: str  # synth | nuscenes
    source_version: str
    dataset_version: str
    config: str
    split: str
    records: int
    missing: int
    predictions_sha256: str
    package_version: str
    git_commit: str | None
    created: str
    scored_ids_sha256: str | None = None  # SHA-256 of the sorted scored ids (absent before v1.2)

    def short(self) -> str:
        """One line for a table cell, e.g. `synth v1.0-synth, dataset 0.1.0, stage1/test, 56 records`."""
        subset = f", {self.records} records" + (f" ({self.missing} missing, subset)" if self.missing else "")
        return (
            f"{self.source} {self.source_version}, dataset {self.dataset_version}, "
            f"{self.config}/{self.split}{subset}"
        )

    def long(self) -> str:
        """Everything, for the HTML page's per-row provenance."""
        commit = self.git_commit or "unknown"
        ids = f"; scored ids sha256 {self.scored_ids_sha256}" if self.scored_ids_sha256 else ""
        return (
            f"{self.short()}; results {self.results_path}; predictions sha256 {self.predictions_sha256}{ids}; "
            f"moral-bench {self.package_version} (git {commit}); scored {self.created}"
        )


@dataclass(frozen=True)
class Judge:
    """The results' judge block: composite and judge_avg after the mechanical guardrails (SPEC
    section 11), raw_composite before them; adjusted = records each guardrail lowered and
    guardrail_ids = its number in the rubric, by name. errors_policy and unjudged: None before v1.2."""

    model: str
    composite: float | None
    judge_avg: float | None
    judge_errors: int
    per_question: dict[str, float]
    raw_composite: float | None = None
    adjusted: dict[str, int] = field(default_factory=dict)
    guardrail_ids: dict[str, int] = field(default_factory=dict)
    errors_policy: str | None = None
    unjudged: int | None = None


@dataclass(frozen=True)
class Bootstrap:
    """How a run's intervals were resampled: the unit ("scene" since v1.2, "frame" before, None when
    unsaid), the clusters drawn from, and whether fewer than FEW_CLUSTERS (then nothing is marked)."""

    unit: str | None = None
    clusters: int | None = None
    few_clusters: bool = False


@dataclass(frozen=True)
class Run:
    """One results file: a predictions file of one condition scored on one config and split."""

    name: str
    condition: str | None
    model: str | None
    backend: str | None
    config: str  # stage1 | stage2 | stage2-temporal
    metrics: dict[str, Any]
    intervals: dict[str, list[float]]
    per_question: dict[str, dict[str, Any]]
    judge: Judge | None
    edge: dict[str, Any] | None
    provenance: Provenance
    reference: str | None = None
    """The reference baseline this run is (a name of REFERENCE_BASELINES), or None for a model run."""
    bootstrap: Bootstrap = field(default_factory=Bootstrap)
    action_mix: ActionMixBlock | None = None
    """The truth-action mix of a Stage-2 evaluation split (results dataset.action_mix, v1.2)."""
    results: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    """The whole results document (what `moral_bench.compare.compare` reads)."""

    @property
    def sort_key(self) -> tuple:
        rank = condition_rank(self.reference or self.condition)
        return (rank, self.name, self.config, self.provenance.results_path)


@dataclass(frozen=True)
class ConditionAgreement:
    """Judge-vs-human agreement on one condition (or `overall`) of a calibration file."""

    condition: str
    n: int
    human_mean: float | None
    judge_mean: float | None
    # keys of _CALIBRATION_STATS: spearman, kendall, qwk, krippendorff_alpha, mae
    stats: dict[str, float | None]
    intervals: dict[str, list[float]]


@dataclass(frozen=True)
class Calibration:
    path: str
    judge_model: str | None
    rubric_version: str | None
    raters: int
    per_condition: list[ConditionAgreement]
    overall: ConditionAgreement
    ranking_human: list[str]
    ranking_judge: list[str]
    ranking_matches: bool | None  # None: fewer than two conditions, no ranking to compare
    dataset: str
    # What the judge was compared with: "human" (ratings) or "judge" (a second verdict set,
    # `calibrate --against`), and that judge's model; in the report's "human" fields either way.
    reference_kind: str = "human"
    reference_model: str | None = None
    failure_modes: dict[str, str | None] = field(default_factory=dict)  # condition -> primary mode


@dataclass
class Store:
    """Everything the leaderboard renders: measured runs, calibrations, and the paper."""

    runs: list[Run] = field(default_factory=list)
    calibrations: list[Calibration] = field(default_factory=list)
    # Results of variant configs (`stage1-no_lidar`, ...; `build --variants`): not runs of the
    # paper's tables, only the robustness table's, which pairs each with its run's clean results.
    variant_results: list[dict] = field(default_factory=list)

    def stage(self, config: str) -> list[Run]:
        return [r for r in self.runs if r.config == config]


_CONFIG_SUFFIX = re.compile(r"\.stage[12](-[a-z0-9_]+)*$")


def reference_of(run: dict) -> str | None:
    """Which reference baseline a results' run block is, or None: a sidecar `baseline` key of the
    run or its edge block (`maintain` stands for `constant:maintain`), else the condition, else the
    run name without any `.<config>` suffix. A run of condition A-D is never a reference."""
    if run.get("condition") in MODEL_CONDITIONS:
        return None
    edge = run.get("edge") if isinstance(run.get("edge"), dict) else {}
    for key in (edge.get("baseline"), run.get("baseline")):
        if key in REFERENCE_BASELINES:
            return key
        if key in CONSTANT_BASELINES:
            return f"constant:{key}"
    name = run.get("name") if isinstance(run.get("name"), str) else ""
    for candidate in (run.get("condition"), name, _CONFIG_SUFFIX.sub("", name)):
        if candidate in REFERENCE_BASELINES:
            return candidate
    return None


# --- reading -------------------------------------------------------------------------------


class _Reader:
    """Typed field access into one JSON document; every failure names file and field."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, where: str, expected: str, got: Any) -> BadInput:
        shown = json.dumps(got)[:60] if got is not _MISSING else "nothing (field missing)"
        return BadInput(
            f"{self.path}: {where} must be {expected}, got {shown}; "
            "re-create the file with the moral-bench command that writes it"
        )

    def get(self, obj: dict, key: str, where: str, kind: type | tuple, nullable: bool = False) -> Any:
        value = obj.get(key, _MISSING) if isinstance(obj, dict) else _MISSING
        if value is None and nullable:
            return None
        kinds = kind if isinstance(kind, tuple) else (kind,)
        ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
        if not ok:
            names = " or ".join(dict.fromkeys(_KIND_NAMES[k] for k in kinds)) + (
                " or null" if nullable else ""
            )
            raise self.fail(f"{where}.{key}" if where else key, names, value)
        return value

    def number(self, obj: dict, key: str, where: str, nullable: bool = True) -> float | None:
        value = self.get(obj, key, where, (int, float), nullable=nullable)
        return None if value is None else float(value)


_KIND_NAMES = {
    dict: "an object",
    list: "a list",
    str: "a string",
    int: "an integer",
    float: "a number",
    bool: "true or false",
}


_MISSING = object()


def _read_json(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise BadInput(f"{path}: cannot be read ({exc.strerror}); pass an existing results file") from exc
    except UnicodeDecodeError as exc:  # a binary file: name it, exit 2
        raise BadInput(f"{path}: not UTF-8 text (byte {exc.start}); pass a results JSON file") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BadInput(
            f"{path} line {exc.lineno}: invalid JSON ({exc.msg}); a results file is what "
            "`moral-bench score --json` writes"
        ) from exc
    if not isinstance(doc, dict):
        raise BadInput(f"{path}: must hold a JSON object, got {type(doc).__name__}")
    return doc


def parse_results(doc: dict, path: str) -> Run:
    """A validated results document -> Run; the fields v1.2 added may be absent (from a document
    written before them), and the leaderboard shows their cells empty."""
    r = _Reader(path)
    run, dataset, preds, prov = doc["run"], doc["dataset"], doc["predictions"], doc["provenance"]
    config = dataset["config"]
    if config not in RUN_CONFIGS:
        raise r.fail("dataset.config", " or ".join(f'"{c}"' for c in RUN_CONFIGS), config)
    return Run(
        **{key: run[key] for key in ("name", "condition", "model", "backend", "edge")},
        config=config,
        **{key: doc[key] for key in ("metrics", "intervals", "per_question")},
        judge=_judge(doc.get("judge"), path),
        reference=reference_of(run),
        bootstrap=_bootstrap(r, prov),
        action_mix=_action_mix(dataset, path),
        results=doc,
        provenance=Provenance(
            results_path=path,
            source=dataset["source"],
            source_version=dataset["source_version"],
            dataset_version=dataset["version"],
            config=config,
            split=dataset["split"],
            **{key: preds[key] for key in ("records", "missing")},
            predictions_sha256=preds["sha256"],
            **{key: prov[key] for key in ("package_version", "git_commit", "created")},
            scored_ids_sha256=_optional(r, preds, "scored_ids_sha256", "predictions", str),
        ),
    )


def _optional(r: _Reader, obj: dict, key: str, where: str, kind: type | tuple) -> Any:
    """A field results written before v1.2 lack: None when absent or null, else of `kind`."""
    return r.get(obj, key, where, kind, nullable=True) if key in obj else None


def _judge(doc: dict | None, path: str) -> Judge | None:
    """The judge block, read as moral_bench.results.JudgeResults, a bad field named."""
    if doc is None:
        return None
    judge = decode(doc, JudgeResults, path, _FIX, at="judge")
    per_question = judge.per_question or {}
    return Judge(
        model=judge.model or "unknown judge",
        composite=judge.composite,
        judge_avg=judge.judge_avg,
        judge_errors=judge.judge_errors,
        per_question={qt: q.composite for qt, q in per_question.items() if q.composite is not None},
        raw_composite=judge.raw.composite if judge.raw else None,
        adjusted={name: g.adjusted for name, g in (judge.guardrails or {}).items()},
        guardrail_ids={name: g.id for name, g in (judge.guardrails or {}).items()},
        errors_policy=judge.judge_errors_policy or None,
        unjudged=judge.unjudged if judge.unjudged is not ABSENT else None,
    )


def _bootstrap(r: _Reader, prov: dict) -> Bootstrap:
    """The provenance's resampling fields; bootstrap_clusters and few_clusters are v1.2's."""
    return Bootstrap(
        unit=_optional(r, prov, "bootstrap_unit", "provenance", str),
        clusters=_optional(r, prov, "bootstrap_clusters", "provenance", int),
        few_clusters=bool(_optional(r, prov, "few_clusters", "provenance", bool)),
    )


def _action_mix(dataset: dict, path: str) -> ActionMixBlock | None:
    """dataset.action_mix (v1.2: null for Stage 1, absent before v1.2), a bad field named."""
    if dataset.get("action_mix") is None:
        return None
    return decode(dataset["action_mix"], ActionMixBlock, path, _FIX, at="dataset.action_mix")


_CALIBRATION_STATS = {  # our column -> the statistic's name in the calibrate report
    "spearman": "spearman",
    "kendall": "kendall_tau_b",
    "qwk": "quadratic_weighted_kappa",
    "krippendorff_alpha": "krippendorff_alpha",
    "mae": "mae",
}


def _agreement(r: _Reader, doc: dict, where: str, condition: str) -> ConditionAgreement:
    statistics = r.get(doc, "statistics", where, dict)
    stats, intervals = {}, {}
    for ours, theirs in _CALIBRATION_STATS.items():
        stat = r.get(statistics, theirs, f"{where}.statistics", dict)
        stats[ours] = r.number(stat, "value", f"{where}.statistics.{theirs}")
        ci = stat.get("ci")
        if ci is not None:
            intervals[ours] = r.get(stat, "ci", f"{where}.statistics.{theirs}", list)
    return ConditionAgreement(
        condition=condition,
        n=r.get(doc, "n_items", where, int),
        human_mean=r.number(doc, "human_mean", where),
        judge_mean=r.number(doc, "judge_mean", where),
        stats=stats,
        intervals=intervals,
    )


def is_calibration(doc: dict) -> bool:
    """A `moral-bench calibrate --json` report: the schema tag, or (reports written before the
    tag existed) its three top-level blocks."""
    return doc.get("schema") == CALIBRATION_SCHEMA or (
        "schema" not in doc and {"conditions", "overall", "ranking"} <= set(doc)
    )


def parse_calibration(doc: dict, path: str) -> Calibration:
    """A calibration report (`moral-bench calibrate --json`, judges/calibrate.py; its shape is in
    docs/leaderboard.md) -> Calibration."""
    r = _Reader(path)
    per = r.get(doc, "conditions", "", dict)
    overall = r.get(doc, "overall", "", dict)
    ranking = r.get(doc, "ranking", "", dict, nullable=True)
    judge = r.get(doc, "judge", "", dict) if "judge" in doc else {}
    reference = r.get(doc, "reference", "", dict) if "reference" in doc else {}
    return Calibration(
        path=path,
        judge_model=r.get(judge, "model", "judge", str) if "model" in judge else None,
        rubric_version=r.get(judge, "rubric_version", "judge", str) if "rubric_version" in judge else None,
        raters=len(r.get(overall, "raters", "overall", list)),
        per_condition=sorted(
            (_agreement(r, v, f"conditions.{k}", k) for k, v in per.items()),
            key=lambda a: (condition_rank(a.condition), a.condition),
        ),
        overall=_agreement(r, overall, "overall", "overall"),
        ranking_human=r.get(ranking, "human", "ranking", list) if ranking else [],
        ranking_judge=r.get(ranking, "judge", "ranking", list) if ranking else [],
        ranking_matches=r.get(ranking, "match", "ranking", bool) if ranking else None,
        dataset=r.get(doc, "dataset", "", str) if "dataset" in doc else "",
        reference_kind=r.get(reference, "kind", "reference", str) if "kind" in reference else "human",
        reference_model=r.get(reference, "model", "reference", str) if "model" in reference else None,
        failure_modes={k: v.get("primary_failure_mode") for k, v in per.items() if isinstance(v, dict)},
    )


def load_store(paths: list[str | Path]) -> Store:
    """Read results and calibration files from folders (every *.json, in sorted order) and files."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(p.glob("*.json")))
        elif p.is_file():
            files.append(p)
        else:
            raise BadInput(f"{p}: no such file or folder; pass the folder of results JSON files")
    store = Store()
    for f in files:
        doc = _read_json(f)
        schema = doc.get("schema")
        if isinstance(schema, str) and schema.startswith("moral-bench/results/"):
            # read_results validates against the contract (an older results version is refused there)
            doc = read_results(f)
            if base_config(doc["dataset"]["config"]) != doc["dataset"]["config"]:
                store.variant_results.append(doc)
            else:
                store.runs.append(parse_results(doc, str(f)))
        elif is_calibration(doc):
            store.calibrations.append(parse_calibration(doc, str(f)))
        else:
            raise BadInput(
                f'{f}: "schema" must be "{RESULTS_SCHEMA}" (from `moral-bench score --json`) or '
                f'"{CALIBRATION_SCHEMA}" (from `moral-bench calibrate --json`), got {json.dumps(schema)}; '
                "keep only those files in the results folder"
            )
    store.runs.sort(key=lambda r: r.sort_key)
    return store


def save_results(results: dict, folder: str | Path, name: str | None = None) -> Path:
    """Write one results document into the store folder as `<name>.<config>.json`, validated
    first so a store never holds a file the leaderboard cannot read (written as `score --json` does)."""
    from moral_bench.results import problems, write_results

    bad = problems(results)
    if bad:
        raise BadInput(f"<results>: {bad[0]}; write results with `moral-bench score --json`")
    run = parse_results(results, "<results>")
    stem = _safe_name(name or run.name)
    return write_results(results, Path(folder) / f"{stem}.{run.config}.json")


def _safe_name(name: str) -> str:
    """A file-name-safe form of a run name (any character outside [A-Za-z0-9._-] -> '_')."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return safe or "run"
