"""`moral-bench import-log LOG --out PREDS`: a harness run (inspect_ai log, lmms-eval samples) as a
predictions file and its sidecar (baselines/harnesses/logs.py, docs/harnesses.md)."""

from __future__ import annotations

import click

from moral_bench.cli.options import out_option


@click.command("import-log")
@click.argument("log", type=click.Path(dir_okay=False))
@out_option("Predictions JSON Lines to write (its sidecar <out>.run.json beside it).")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["inspect", "lmms-eval"]),
    help="The harness that wrote LOG. Default: inspect for .eval/.json, lmms-eval for .jsonl.",
)
@click.option(
    "--dataset",
    type=click.Path(file_okay=False),
    help="The dataset folder, when it is not where the run read it (the log records that path).",
)
@click.option("--allow-missing", is_flag=True, help="Import a run of part of the split (e.g. --limit).")
def command(log, out, fmt, dataset, allow_missing):
    """Write the predictions of an inspect_ai log (.eval or .json) of moral_bench/stage1, stage2 or
    stage2_temporal, or of an lmms-eval samples file (--log_samples) of a `moral-bench lmms-task` folder.

    The record ids are kept and the lines come in dataset order; the sidecar names the condition,
    model, provider, decoding and the harness (its version, the log's SHA-256, the task, the
    generation settings). A log of another task, a sample id given twice, an id the split does not
    hold, an errored sample or a record without a sample is bad input (exit 2), each named.
    """
    from moral_bench.baselines.harnesses.logs import import_log
    from moral_bench.outputs import check_output
    from moral_bench.results import sidecar_path

    check_output(out, "--out", inputs=[log], datasets=[dataset] if dataset else [])
    path, run = import_log(log, out, fmt=fmt, dataset=dataset, allow_missing=allow_missing)
    click.echo(
        f"wrote {path} and {sidecar_path(path)} ({len(run.lines)} samples of {run.harness.task}, "
        f"{run.config}/{run.split}, condition {run.condition}, model {run.model})"
    )
