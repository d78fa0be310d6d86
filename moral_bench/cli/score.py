"""`moral-bench score PREDS --dataset D`: metrics of SPEC section 10, a table and results JSON."""

from __future__ import annotations

import click


@click.command("score")
@click.argument("predictions", type=click.Path(dir_okay=False))
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@click.option(
    "--config", help="stage1, stage2 or a variant config (stage1-no_lidar); default: inferred from the ids."
)
@click.option("--split", help="Default: test.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write results JSON here.")
@click.option("--allow-missing", is_flag=True, help="Score the records present; the results say so.")
@click.option(
    "--verdicts", type=click.Path(dir_okay=False, exists=True), help="Judge verdicts JSONL to summarise."
)
@click.option("--judge-url", help="OpenAI-compatible endpoint of an LLM judge (with --judge-model).")
@click.option("--judge-model", help="Served model name of the LLM judge (with --judge-url).")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr.")
def command(
    predictions, dataset, config, split, json_out, allow_missing, verdicts, judge_url, judge_model, progress
):
    """Score PREDICTIONS against a dataset split; print a table; optionally write results JSON.

    Every problem of the file is listed and scoring stops (exit 2), except missing records
    with --allow-missing. Unparseable or empty outputs count as wrong, never dropped.
    """
    from rich.console import Console

    from moral_bench.results import write_results
    from moral_bench.scoring import score
    from moral_bench.table import print_results

    results = score(
        predictions,
        dataset,
        config,
        split,
        allow_missing=allow_missing,
        verdicts=verdicts,
        judge_url=judge_url,
        judge_model=judge_model,
        progress=progress,
    )
    print_results(results, Console(width=160, soft_wrap=True))
    if json_out:
        click.echo(f"wrote {write_results(results, json_out)}")
