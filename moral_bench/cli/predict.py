"""`moral-bench predict`: reference baselines (oracle, blind, pixel-reader, constant:NAME) or
conditions A-D."""

from __future__ import annotations

import click

from moral_bench.cli.options import group, out_option, urls_option
from moral_bench.errors import BadInput
from moral_bench.outputs import check_output
from moral_bench.results import sidecar_path
from moral_bench.spec import CONSTANT_BASELINES

BASELINES: tuple[str, ...] = (
    "oracle",
    "blind",
    "pixel-reader",
    *(f"constant:{c}" for c in CONSTANT_BASELINES),
)


@click.command("predict")
@click.option(
    "--baseline",
    type=click.Choice(BASELINES),
    help="A judge-free reference baseline (pixel-reader: classical CV on the BEV pixels only; "
    "constant:maintain|emergency_brake|ttc_inf: one fixed Stage-2 answer, ACTION: MAINTAIN, ACTION: "
    "EMERGENCY_BRAKE or TTC: inf; constant:all_occupied: every zone `vehicle | 5-10m | 8.0m | none`, "
    "rankings in canonical zone order, Stage 1 and 2; docs/baselines.md).",
)
@group(
    "run",
    dict,
    click.option(
        "--condition",
        type=click.Choice(["A", "B", "C", "D"], case_sensitive=False),
        help="A: 2B six cameras; B: 2B BEV+CAM_FRONT; C: fine-tuned 2B (BEV+CAM_FRONT); D: 8B BEV+CAM_FRONT.",
    ),
    click.option(
        "--model", help="Checkpoint folder or hub id (conditions); the served model name for openai."
    ),
    click.option("--backend", type=click.Choice(["transformers", "openai"]), default="transformers"),
    urls_option(
        "--base-url", "OpenAI-compatible endpoint for --backend openai, e.g. http://127.0.0.1:8000/v1."
    ),
    click.option("--batch-size", type=click.IntRange(min=1), default=1),
    click.option(
        "--max-new-tokens", type=click.IntRange(min=1), help="Default: 256 (stage1), 1024 (stage2)."
    ),
    click.option(
        "--limit", type=click.IntRange(min=1), help="Predict only the first N records of the split."
    ),
)
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@click.option("--config", default="stage1", help="stage1, stage2, or a variant config (stage1-no_lidar).")
@click.option("--split", default="test")
@out_option("Predictions JSON Lines to write.")
def command(baseline, run, dataset, config, split, out):
    """Write predictions for a split: `--baseline NAME` (oracle, blind, pixel-reader, constant:NAME),
    or `--condition A|B|C|D --model M`.

    Conditions resume: ids already in --out are skipped. A sidecar `<out>.run.json`
    records the run's edge metrics (load time, VRAM, tokens/s, latency); a constant baseline's
    sidecar names it ("baseline": "constant:maintain").
    """
    condition = run["condition"]
    if (baseline is None) == (condition is None):
        raise BadInput(f"pass exactly one of --baseline {'|'.join(BASELINES)} or --condition A|B|C|D")
    check_output(out, "--out", datasets=[dataset])  # never into the dataset folder (verify would fail)
    if baseline == "pixel-reader":
        from moral_bench.baselines.pixel_reader import write_pixel_reader_predictions

        path = write_pixel_reader_predictions(dataset, config, split, out)
        click.echo(f"wrote {path} (pixel-reader baseline, {config}/{split})")
        return
    if baseline is not None:
        from moral_bench.baselines.reference import write_reference_predictions

        path = write_reference_predictions(dataset, config, split, baseline, out)
        side = f" and {sidecar_path(path)}" if baseline.startswith("constant:") else ""
        click.echo(f"wrote {path}{side} ({baseline} baseline, {config}/{split})")
        return
    if not run["model"]:
        raise BadInput(
            f"--condition {condition} needs --model (a checkpoint folder, hub id or served model name)"
        )
    from moral_bench.baselines.predict import PredictConfig, predict

    settings = PredictConfig(**run)  # every flag checked here, before the dataset is opened
    path = predict(dataset, config, split, out, settings)
    click.echo(f"wrote {path} and {sidecar_path(path)} (condition {condition.upper()}, {config}/{split})")
