"""`moral-bench score PREDS --dataset D`: metrics of SPEC section 10, a table and results JSON."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli.options import group, progress_option, urls_option, workers_option
from moral_bench.errors import BadInput
from moral_bench.outputs import check_output, with_sidecars
from moral_bench.spec import JUDGE_ERROR_POLICIES

JUDGE_ERRORS_HELP = (
    "A record with neither a verdict score (a judge error, or no verdict) nor the fixed score 1 of"
    " broken output: 'null' leaves the composite null, 'min' scores it 1 (recorded in the results)."
)


def judge_errors_option(command):
    """`--judge-errors null|min` (JUDGE_ERROR_POLICIES), shared by `judge` and `score`."""
    return click.option(
        "--judge-errors",
        type=click.Choice(JUDGE_ERROR_POLICIES),
        default=None,
        help=JUDGE_ERRORS_HELP + " Default: null.",
    )(command)


def verdicts_for(
    predictions: str | Path,
    dataset,
    config: str | None = None,
    split: str | None = None,
    *,
    verdicts: str | Path | None = None,
    judge: tuple[str | tuple[str, ...] | None, str | None] = (None, None),
    judge_errors: str | None = None,
    progress: bool = False,
):
    """The judge's verdicts `moral_bench.scoring.score(verdicts=...)` takes: read from `--verdicts F`,
    or judged now by the LLM judge of `--judge-url U --judge-model M` (judge = (url, model)); None
    when neither was given. judge_errors: the `--judge-errors` policy (spec.JUDGE_ERROR_POLICIES;
    None = "null"). BadInput for a bad combination or an installation without the judge."""
    judge_url, judge_model = judge
    if judge_errors is not None and judge_errors not in JUDGE_ERROR_POLICIES:
        raise BadInput(
            f"--judge-errors must be one of {', '.join(JUDGE_ERROR_POLICIES)}, got {judge_errors!r}"
        )
    if verdicts is None and judge_url is None and judge_model is None:
        if judge_errors is not None:
            raise BadInput("--judge-errors needs a judge: --verdicts F or --judge-url U --judge-model M")
        return None
    if verdicts is not None and (judge_url is not None or judge_model is not None):
        raise BadInput("pass either --verdicts F or --judge-url U --judge-model M, not both")
    if verdicts is None and (not judge_url or not judge_model):
        raise BadInput("an LLM judge needs both --judge-url U and --judge-model M")
    try:
        from moral_bench.judges.summary import judge_verdicts
    except ImportError as exc:
        raise BadInput(f"the judge is not available in this installation ({exc})") from exc
    if verdicts is not None:
        from moral_bench.judges.verdicts import read_verdicts

        rows = read_verdicts(verdicts, belonging_to=predictions)  # verdicts of these outputs only
    else:
        from moral_bench.judges.run import judge_file
        from moral_bench.scoring import select

        selection = select(predictions, config, split)
        rows = judge_file(
            predictions,
            dataset,
            config=selection.config,
            split=selection.split,
            judge_model=judge_model,
            judge_url=judge_url,
            progress=progress,
        ).rows()
    return judge_verdicts(rows, judge_errors or "null")


def _judging(verdicts, judge_url, judge_model, judge_errors) -> dict:
    """verdicts_for's keywords from the judge flags."""
    return {"verdicts": verdicts, "judge": (judge_url or None, judge_model), "judge_errors": judge_errors}


@click.command("score")
@click.argument("predictions", type=click.Path(dir_okay=False))
@click.option("--dataset", required=True, type=click.Path(file_okay=False), help="The dataset folder.")
@click.option(
    "--config",
    help="stage1, stage2, stage2-temporal or a variant config (stage1-no_lidar); default: inferred from the ids.",
)
@click.option("--split", help="Default: test.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write results JSON here.")
@click.option("--allow-missing", is_flag=True, help="Score the records present; the results say so.")
@group(
    "judging",
    _judging,
    click.option(
        "--verdicts", type=click.Path(dir_okay=False, exists=True), help="Judge verdicts JSONL to summarise."
    ),
    urls_option("--judge-url", "OpenAI-compatible endpoint of an LLM judge (with --judge-model)."),
    click.option("--judge-model", help="Served model name of the LLM judge (with --judge-url)."),
    judge_errors_option,
)
@workers_option(
    "Processes comparing outputs with the truth while the file is read; the results are the"
    " same for any number. Default: one per CPU (at most 4) for splits of 20,000 records or more, else 1.",
    default=None,
)
@progress_option()
def command(predictions, dataset, config, split, json_out, allow_missing, judging, workers, progress):
    """Score PREDICTIONS against a dataset split; print a table; optionally write results JSON.

    Every problem of the file is listed and scoring stops (exit 2), except missing records
    with --allow-missing. Unparseable or empty outputs count as wrong, never dropped.
    """
    from rich.console import Console

    from moral_bench.results import write_results
    from moral_bench.scoring import ScoreOptions, score
    from moral_bench.table import print_results

    options = ScoreOptions(allow_missing=allow_missing, progress=progress, workers=workers)
    if json_out:  # never over an input (the predictions, their sidecar, the verdicts) or into the dataset
        inputs = with_sidecars([predictions, judging["verdicts"]])
        check_output(json_out, "--json", inputs=inputs, datasets=[dataset])
    judged = verdicts_for(predictions, dataset, config, split, **judging, progress=progress)
    results = score(predictions, dataset, config, split, verdicts=judged, options=options)
    print_results(results, Console(width=160, soft_wrap=True))
    if json_out:
        click.echo(f"wrote {write_results(results, json_out)}")
