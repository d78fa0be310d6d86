"""`moral-bench predict`: reference baselines (oracle, blind) or conditions A-D."""

from __future__ import annotations

import click

from moral_bench.endpoint import url_option
from moral_bench.errors import BadInput


@click.command("predict")
@click.option(
    "--baseline",
    type=click.Choice(["oracle", "blind", "pixel-reader"]),
    help="A judge-free reference baseline (pixel-reader: classical CV on the BEV pixels only).",
)
@click.option(
    "--condition",
    type=click.Choice(["A", "B", "C", "D"], case_sensitive=False),
    help="A: 2B six cameras; B: 2B BEV+CAM_FRONT; C: fine-tuned 2B (BEV+CAM_FRONT); D: 8B BEV+CAM_FRONT.",
)
@click.option("--model", help="Checkpoint folder or hub id (conditions); the served model name for openai.")
@click.option(
    "--backend", type=click.Choice(["transformers", "openai"]), default="transformers", show_default=True
)
@click.option(
    "--base-url",
    multiple=True,
    callback=url_option,
    help="OpenAI-compatible endpoint for --backend openai, e.g. http://127.0.0.1:8000/v1."
    " Repeat the flag, or @FILE (one URL a line), to spread requests over several endpoints.",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--max-new-tokens", type=click.IntRange(min=1), help="Default: 256 (stage1), 1024 (stage2).")
@click.option("--limit", type=click.IntRange(min=1), help="Predict only the first N records of the split.")
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@click.option(
    "--config",
    default="stage1",
    show_default=True,
    help="stage1, stage2, or a variant config (stage1-no_lidar).",
)
@click.option("--split", default="test", show_default=True)
@click.option(
    "--out", required=True, type=click.Path(dir_okay=False), help="Predictions JSON Lines to write."
)
def command(
    baseline,
    condition,
    model,
    backend,
    base_url,
    batch_size,
    max_new_tokens,
    limit,
    dataset,
    config,
    split,
    out,
):
    """Write predictions for a split: `--baseline oracle|blind`, or `--condition A|B|C|D --model M`.

    Conditions resume: ids already in --out are skipped. A sidecar `<out>.run.json`
    records the run's edge metrics (load time, VRAM, tokens/s, latency).
    """
    if (baseline is None) == (condition is None):
        raise BadInput("pass exactly one of --baseline oracle|blind|pixel-reader or --condition A|B|C|D")
    if baseline == "pixel-reader":
        from moral_bench.baselines.pixel_reader import write_pixel_reader_predictions

        path = write_pixel_reader_predictions(dataset, config, split, out)
        click.echo(f"wrote {path} (pixel-reader baseline, {config}/{split})")
        return
    if baseline is not None:
        from moral_bench.baselines.reference import write_reference_predictions

        path = write_reference_predictions(dataset, config, split, baseline, out)
        click.echo(f"wrote {path} ({baseline} baseline, {config}/{split})")
        return
    if not model:
        raise BadInput(
            f"--condition {condition} needs --model (a checkpoint folder, hub id or served model name)"
        )
    from moral_bench.baselines.predict import PredictConfig, predict, sidecar_path

    settings = PredictConfig(  # every flag checked here, before the dataset is opened
        condition=condition, model=model, backend=backend, base_url=base_url, batch_size=batch_size,
        max_new_tokens=max_new_tokens, limit=limit,
    )  # fmt: skip
    path = predict(dataset, config, split, out, settings)
    click.echo(f"wrote {path} and {sidecar_path(path)} (condition {condition.upper()}, {config}/{split})")
