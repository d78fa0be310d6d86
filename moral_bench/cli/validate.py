"""`moral-bench validate PREDS --dataset D`: strict check of a predictions file (SPEC section 9)."""

from __future__ import annotations

import click


@click.command("validate")
@click.argument("predictions", type=click.Path(dir_okay=False))
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@click.option(
    "--config",
    type=click.Choice(["stage1", "stage2", "stage2-temporal"]),
    help="Default: inferred from the ids (s1-/s2-/s2t-).",
)
@click.option("--split", help="Default: test.")
def command(predictions, dataset, config, split):
    """Report every problem of PREDICTIONS with its line number (exit 2), or confirm it is complete.

    Checks: UTF-8 JSON Lines, one object per line with a string "id" and "output", optional
    "reasoning" (string or null) and "meta" (object or null), no other field, no NaN, no
    duplicate or unknown id, and every id of the split present.
    """
    from moral_bench.scoring import validate

    report, selection = validate(predictions, dataset, config, split)
    report.raise_if_invalid()
    click.echo(
        f"ok: {report.valid} predictions, every record of {selection.label} present ({selection.describe()})"
    )
