"""`moral-bench lmms-task --dataset D --out DIR`: an lmms-eval task folder (baselines/harnesses/lmms.py,
docs/harnesses.md)."""

from __future__ import annotations

import click

from moral_bench.cli.options import out_option


@click.command("lmms-task")
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@out_option("The task folder to write (lmms-eval --include_path DIR).", folder=True)
@click.option(
    "--config",
    "configs",
    multiple=True,
    help="stage1, stage2, stage2-temporal or any variant config the dataset holds; repeat for several tasks. "
    "Default: stage1 and stage2.",
)
@click.option("--split", default="test")
@click.option(
    "--condition",
    type=click.Choice(["A", "B", "C", "D"], case_sensitive=False),
    default="B",
    help="The inputs, as predict --condition: A the six cameras, B/C/D BEV + CAM_FRONT + telemetry.",
)
def command(dataset, out, configs, split, condition):
    """Write a task YAML and its utils module per config into --out: lmms-eval loads them with
    `--include_path DIR --tasks moral_bench_<config>_<split>_<condition>`.

    The prompt and images are predict's for the condition, process_results and the metrics'
    aggregation are moral-bench's scorer (point estimates; `moral-bench import-log` of the samples
    file, then `score`, gives the intervals). Decoding: greedy, repetition penalty 1.3.
    """
    from moral_bench.baselines.harnesses.lmms import write_task_folder
    from moral_bench.outputs import check_output

    check_output(out, "--out", datasets=[dataset], folder=True)
    paths = write_task_folder(dataset, out, list(configs) or ["stage1", "stage2"], split, condition.upper())
    for path in paths:
        click.echo(f"wrote {path} (lmms-eval task {path.stem})")
