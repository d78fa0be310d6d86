"""The end-to-end demo (`moral-bench demo`, `make demo`) on a small synthetic source.

synth -> build (with variants no_lidar and lidar_8beam, and --temporal) -> predict (oracle, blind,
the tiny random Qwen3-VL model as condition B) -> score -> judge (only when $MORAL_JUDGE_URL is
set) -> leaderboard -> robustness (the pixel reader on the clean and variant configs). The
stage2-temporal config is predicted by the oracle, blind and the pixel reader (the solvability
check of the temporal truth), not the tiny model (K + 1 images a record: minutes on CPU for random
text). Every step is the public Python API the CLI commands call; each prints one timed line.
"""

from __future__ import annotations

import io
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.errors import BadInput
from moral_bench.spec import DATASET_VERSION, STAGE_CONFIGS, TEMPORAL_CONFIG

MARKER = ".moral-bench-demo"  # marks a folder this demo made, so a rerun may clear it
JUDGE_URL_ENV = "MORAL_JUDGE_URL"
JUDGE_MODEL_ENV = "MORAL_JUDGE_MODEL"
CONFIGS = STAGE_CONFIGS
TINY_RUN = "tiny-B"  # the tiny random model predicting as condition B (BEV + CAM_FRONT)
TEMPORAL_RUNS = ("oracle", "blind", "pixel-reader")
"""The runs of the temporal config: the floors and the pixel reader (its solvability row)."""


@dataclass(frozen=True)
class DemoOptions:
    """Sizes of the demo. The defaults finish in under 5 minutes on 2 CPU cores."""

    out: Path = Path("demo-out")
    scenes: int = 5  # >= 3 scenes give non-empty train / validation / test splits
    samples_per_scene: int = 8  # 8 keyframes per scene cover every action, EMERGENCY_BRAKE in the test split
    seed: int = 0
    workers: int = 2
    dataset_version: str = DATASET_VERSION  # spec v1.1 datasets are 1.1.0
    split: str = "test"
    # The tiny model is random: a few tokens show the pipeline; long outputs only cost time.
    tiny_max_new_tokens: int = 16
    # 8 records a generate call: one decode loop per batch instead of per record (about a quarter
    # less time on CPU); greedy outputs are the same batched or not (tests/test_predict.py).
    tiny_batch_size: int = 8
    judge_url: str | None = None
    judge_model: str | None = None
    progress: bool = True
    # evaluation variants built in the same pass (builders/variants.py); the pixel reader's robustness row
    variants: tuple[str, ...] = ("no_lidar", "lidar_8beam")
    # build --temporal: the stage2-temporal config, scored for the oracle, blind and the pixel reader
    temporal: bool = True


@dataclass
class DemoResult:
    out: Path
    dataset: Path
    results: list[Path] = field(default_factory=list)
    page: Path | None = None
    judged: bool = False
    seconds: dict[str, float] = field(default_factory=dict)
    robustness: list[Path] = field(default_factory=list)  # the pixel reader's results, clean and variants
    robustness_table: str = ""


def options_from_env(out: str | Path = "demo-out", **overrides) -> DemoOptions:
    """Options with the judge taken from $MORAL_JUDGE_URL / $MORAL_JUDGE_MODEL."""
    from moral_bench.judges.backends import DEFAULT_JUDGE_MODEL

    url = os.environ.get(JUDGE_URL_ENV) or None
    model = os.environ.get(JUDGE_MODEL_ENV) or DEFAULT_JUDGE_MODEL
    return DemoOptions(out=Path(out), judge_url=url, judge_model=model if url else None, **overrides)


def _prepare(out: Path) -> None:
    """Create `out`, or clear it when an earlier demo made it; refuse any other folder."""
    if out.exists():
        if not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).is_file()):
            raise BadInput(
                f"{out}: exists and was not made by `moral-bench demo`; pass --out with a new folder"
            )
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("made by moral-bench demo; a rerun deletes this folder\n")


def _results_table(results: dict) -> str:
    """The score table of one results document, as `moral-bench score` prints it."""
    from rich.console import Console

    from moral_bench.table import print_results

    console = Console(file=io.StringIO(), width=110, color_system=None)
    print_results(results, console)
    return console.file.getvalue()


def _robustness(dataset: Path, where: Path, options: DemoOptions, result: DemoResult) -> str:
    """The pixel reader predicts and is scored on the clean and variant configs of the split (the
    temporal config's too, those the build made); returns its robustness rows (Markdown). Kept apart
    from results/: the leaderboard ranks clean runs."""
    from moral_bench.baselines.pixel_reader import write_pixel_reader_predictions
    from moral_bench.builders.variants import parse_variants, temporal_config, temporal_variants
    from moral_bench.dataset import open_dataset
    from moral_bench.leaderboard.robustness import robustness
    from moral_bench.leaderboard.tables import table_robustness, to_markdown
    from moral_bench.results import write_results
    from moral_bench.scoring import score

    docs = []
    chosen = parse_variants(options.variants)
    stages = [*CONFIGS, TEMPORAL_CONFIG] if options.temporal else list(CONFIGS)
    built = open_dataset(dataset)
    for stage in stages:
        if stage == TEMPORAL_CONFIG:  # every variant of stage 2 applies to the temporal records
            configs = [stage] + [temporal_config(v) for v in temporal_variants(chosen)]
        else:
            configs = [stage] + [v.config(stage) for v in chosen if stage in v.configs]
        for config in (c for c in configs if options.split in built.splits(c)):
            preds = write_pixel_reader_predictions(
                dataset, config, options.split, where / f"pixel-reader.{config}.jsonl"
            )
            doc = score(preds, dataset, config, options.split, progress=False)
            path = where / f"pixel-reader.{config}.json"
            write_results(doc, path)
            result.robustness.append(path)
            docs.append(doc)
    tables = (robustness(docs, stage) for stage in stages)
    return "\n".join(to_markdown(table_robustness(t)) for t in tables if t.runs)


@dataclass
class _Steps:
    """Runs the demo's steps: each is timed into `result.seconds` and logged as one line."""

    result: DemoResult
    log: Callable[[str], None]

    def __call__(self, name: str, what: str, fn: Callable[[], object]):
        t0 = time.perf_counter()
        value = fn()
        self.result.seconds[name] = time.perf_counter() - t0
        self.log(f"[{name:<11}] {what} ({self.result.seconds[name]:.1f} s)")
        return value


def _synth_and_build(options: DemoOptions, dataroot: Path, dataset: Path, step: _Steps) -> None:
    """The synthetic nuScenes-format source, then the dataset folder built from it."""
    from moral_bench.builders.build import BuildConfig, build_dataset
    from moral_bench.builders.synth import synthesize

    synth_report = step(
        "synth",
        f"{options.scenes} scenes x {options.samples_per_scene} samples, nuScenes format, at {dataroot}",
        lambda: synthesize(
            dataroot, options.scenes, options.samples_per_scene, options.seed, progress=options.progress
        ),
    )
    report = step(
        "build",
        f"dataset {options.dataset_version} (template teacher) at {dataset}",
        lambda: build_dataset(
            dataroot,
            "v1.0-synth",
            dataset,
            config=BuildConfig(
                frames=options.scenes * options.samples_per_scene,
                workers=options.workers,
                teacher="template",
                dataset_version=options.dataset_version,
                seed=options.seed,
                progress=options.progress,
                variant_names=tuple(options.variants),
                temporal=options.temporal,
            ),
        ),
    )
    step.log(synth_report.table())
    step.log(report.summary())
    temporal = (
        f"\n    load_dataset({str(dataset)!r}, {TEMPORAL_CONFIG!r}, split='test')" if options.temporal else ""
    )
    step.log(
        "load it with:\n"
        "    from datasets import load_dataset\n"
        f"    load_dataset({str(dataset)!r})                      # stage1\n"
        f"    load_dataset({str(dataset)!r}, 'stage2', split='test'){temporal}"
    )


def _predict_runs(
    options: DemoOptions, out: Path, dataset: Path, step: _Steps
) -> dict[tuple[str, str], Path]:
    """(run, config) -> predictions: the oracle and blind baselines, the tiny model as condition B,
    then the temporal runs (TEMPORAL_RUNS)."""
    from moral_bench.baselines.pixel_reader import write_pixel_reader_predictions
    from moral_bench.baselines.predict import PredictConfig, predict
    from moral_bench.baselines.reference import write_reference_predictions
    from moral_bench.baselines.tiny import save_tiny_model

    preds: dict[tuple[str, str], Path] = {}

    def baseline(kind: str, config: str, label: str) -> None:
        path = out / "predictions" / config / f"{kind}.jsonl"

        def write() -> Path:
            if kind == "pixel-reader":
                return write_pixel_reader_predictions(dataset, config, options.split, path)
            return write_reference_predictions(dataset, config, options.split, kind, path)

        preds[(kind, config)] = step(
            "predict", f"{label}, {config}/{options.split} -> {path.relative_to(out)}", write
        )

    for config in CONFIGS:
        for kind in ("oracle", "blind"):
            baseline(kind, config, f"{kind} baseline")
    tiny_dir = step(
        "tiny model",
        "random Qwen3-VL (~0.3M parameters)",
        lambda: save_tiny_model(out / "tiny-model", seed=0),
    )
    tiny = PredictConfig(
        condition="B",
        model=str(tiny_dir),
        backend="transformers",
        max_new_tokens=options.tiny_max_new_tokens,
        batch_size=options.tiny_batch_size,
        progress=options.progress,
    )
    for config in CONFIGS:
        path = out / "predictions" / config / f"{TINY_RUN}.jsonl"
        preds[(TINY_RUN, config)] = step(
            "predict",
            f"tiny model as condition B, {config}/{options.split}, <= {options.tiny_max_new_tokens} new tokens "
            f"-> {path.relative_to(out)}",
            lambda config=config, path=path: predict(dataset, config, options.split, path, tiny),
        )
    for kind in TEMPORAL_RUNS if options.temporal else ():
        baseline(kind, TEMPORAL_CONFIG, kind)
    return preds


def _score_runs(
    options: DemoOptions, dataset: Path, preds: dict[tuple[str, str], Path], results_dir: Path, step: _Steps
) -> None:
    """Score every run into `results_dir` (stage 2 judged when a judge URL is set)."""
    from moral_bench.cli.score import verdicts_for
    from moral_bench.leaderboard.store import save_results
    from moral_bench.scoring import score

    result = step.result
    result.judged = options.judge_url is not None
    if not result.judged:
        step.log(
            f"[{'judge':<11}] skipped: ${JUDGE_URL_ENV} is not set (set it to an OpenAI-compatible endpoint, "
            f"and ${JUDGE_MODEL_ENV} to its model, to judge the Stage-2 predictions)"
        )
    for (kind, config), path in preds.items():
        judge = result.judged and config == "stage2"

        def run(path: Path = path, config: str = config, judge: bool = judge) -> dict:
            verdicts = None
            if judge:
                llm = (options.judge_url, options.judge_model)
                verdicts = verdicts_for(
                    path, dataset, config, options.split, judge=llm, progress=options.progress
                )
            return score(path, dataset, config, options.split, verdicts=verdicts, progress=options.progress)

        judged_by = f" with judge {options.judge_model} at {options.judge_url}" if judge else ""
        doc = step("score", f"{kind} {config}{judged_by}", run)
        result.results.append(save_results(doc, results_dir, name=kind))
        if kind in ("oracle", "blind") or config == TEMPORAL_CONFIG:
            step.log(_results_table(doc))


def run_demo(options: DemoOptions, log: Callable[[str], None] = print) -> DemoResult:
    """Run the whole pipeline into `options.out`; return where everything went."""
    from moral_bench.leaderboard.html import write_leaderboard

    out = options.out.absolute()
    _prepare(out)
    dataroot, dataset = out / "dataroot", out / "dataset"
    result = DemoResult(out=out, dataset=dataset)
    step = _Steps(result, log)
    started = time.perf_counter()

    log(f"moral-bench demo -> {out}")
    _synth_and_build(options, dataroot, dataset, step)
    preds = _predict_runs(options, out, dataset, step)
    results_dir = out / "results"
    _score_runs(options, dataset, preds, results_dir, step)
    files = step(
        "leaderboard",
        f"tables, figures and page from {len(result.results)} results files",
        lambda: write_leaderboard([results_dir], out / "leaderboard"),
    )
    result.page = files.html
    if options.variants:
        result.robustness_table = step(
            "robustness",
            f"pixel reader on the clean and {', '.join(options.variants)} configs, paired deltas",
            lambda: _robustness(dataset, out / "robustness", options, result),
        )
        log(result.robustness_table)
    log(f"done in {time.perf_counter() - started:.1f} s")
    log(f"tables:  {files.markdown}")
    log(f"page:    {files.html}  (open it in a browser)")
    return result
