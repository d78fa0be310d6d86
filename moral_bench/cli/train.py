"""`moral-bench train stage1|stage2`: the reference two-stage MoRAL LoRA training."""

from __future__ import annotations

import click

from moral_bench.cli.options import group, out_option, seed_option
from moral_bench.spec import STAGE_CONFIGS


@click.command("train")
@click.argument("stage", type=click.Choice(STAGE_CONFIGS))
@click.option(
    "--model", required=True, help="Base checkpoint folder or hub id (e.g. nvidia/Cosmos-Reason2-2B)."
)
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@out_option("Output folder.", folder=True)
@click.option(
    "--stage1", "stage1_dir", type=click.Path(file_okay=False), help="Stage-1 out folder (stage2 only)."
)
@group(
    "schedule",
    dict,
    click.option("--epochs", type=click.IntRange(min=1), default=1),
    click.option("--max-steps", type=click.IntRange(min=1), help="Cap on optimiser steps over all epochs."),
    click.option("--lr", type=float, help="Learning rate (default: 2e-4 stage1, 1e-4 stage2; cosine)."),
    click.option("--batch-size", type=click.IntRange(min=1), default=1),
    click.option("--grad-accum", type=click.IntRange(min=1), default=1),
    click.option("--max-length", type=click.IntRange(min=16), default=4096),
    click.option(
        "--val-limit", type=click.IntRange(min=1), help="Stage 1: validate each epoch on the first N records."
    ),
    seed_option("Seed of the data order and the LoRA initialisation."),
)
def command(stage, model, dataset, out, stage1_dir, schedule):
    """Train a LoRA stage; prints and records (out/train.json) the actual trainable parameters."""
    from moral_bench.baselines.train import TrainConfig, train

    result = train(TrainConfig(stage, model, dataset, out, stage1=stage1_dir, **schedule))
    report = result.report
    click.echo(f"{stage}: {report['trainable_params']:,} trainable of {report['total_params']:,} parameters")
    for key, info in report["ranks"].items():
        click.echo(f"  {key}: r={info['rank']} x {info['modules']}")
    click.echo(report["note"])
    losses = f"{result.losses[0]:.4f} -> {result.losses[-1]:.4f}" if result.losses else "n/a"
    click.echo(
        f"{result.steps} steps, loss {losses}, kept epoch {result.best_epoch}; adapter {result.adapter}"
    )
    if result.merged:
        click.echo(f"merged checkpoint (condition C): {result.merged}")
