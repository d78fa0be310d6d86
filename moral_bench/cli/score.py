"""`moral-bench score PREDS --dataset D`: metrics of SPEC section 10, a table and results JSON."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click

from moral_bench.endpoint import url_option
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


@dataclass(frozen=True)
class _Judge:
    """scoring.Judge over judge verdicts: read from a verdicts file, or judged now by an LLM."""

    verdicts: Path | None
    judge_url: str | tuple[str, ...] | None  # several endpoints share the requests (judges.run)
    judge_model: str | None
    progress: bool
    score_max: int
    judge_errors: str = "null"  # spec.JUDGE_ERROR_POLICIES: what a record without any score gets

    def __call__(self, predictions, dataset, selection, question_types, facts, scores_out) -> dict:
        from moral_bench.judges import summary

        if self.verdicts is not None:
            from moral_bench.judges.verdicts import read_verdicts

            rows = read_verdicts(self.verdicts)
        else:
            from moral_bench.judges.run import judge_file

            rows = judge_file(
                predictions,
                dataset,
                config=selection.config,
                split=selection.split,
                judge_model=self.judge_model,
                judge_url=self.judge_url,
                progress=self.progress,
            ).rows()
        # Stage 2 enforces guardrails 2, 5 and 6 from the scorer's facts (SPEC section 11, v1.2)
        checks = summary.record_checks(list(question_types), facts) if selection.stage == "stage2" else None
        return summary.summarize(
            rows, question_types, checks, scores_out=scores_out, judge_errors=self.judge_errors
        )


def judge_for(
    verdicts: str | Path | None = None,
    judge_url: str | tuple[str, ...] | None = None,
    judge_model: str | None = None,
    progress: bool = False,
    judge_errors: str | None = None,
):
    """The judge `moral_bench.scoring.score(judge=...)` takes for `--verdicts F` or
    `--judge-url U --judge-model M`, or None when neither was given. judge_errors: the
    `--judge-errors` policy (spec.JUDGE_ERROR_POLICIES; None = "null"). BadInput for a bad
    combination or an installation without the judge."""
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
        from moral_bench.judges.verdicts import SCORE_MAX
    except ImportError as exc:
        raise BadInput(f"the judge is not available in this installation ({exc})") from exc
    return _Judge(
        Path(verdicts) if verdicts is not None else None,
        judge_url,
        judge_model,
        progress,
        SCORE_MAX,
        judge_errors or "null",
    )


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
@click.option(
    "--judge-url",
    multiple=True,
    callback=url_option,
    help="OpenAI-compatible endpoint of an LLM judge (with --judge-model)."
    " Repeat the flag, or @FILE (one URL a line), to spread requests over several endpoints.",
)
@click.option("--judge-model", help="Served model name of the LLM judge (with --judge-url).")
@judge_errors_option
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    help="Processes comparing outputs with the truth while the file is read; the results are the"
    " same for any number. Default: one per CPU (at most 4) for splits of 20,000 records or more, else 1.",
)
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr.")
def command(
    predictions,
    dataset,
    config,
    split,
    json_out,
    allow_missing,
    verdicts,
    judge_url,
    judge_model,
    judge_errors,
    workers,
    progress,
):
    """Score PREDICTIONS against a dataset split; print a table; optionally write results JSON.

    Every problem of the file is listed and scoring stops (exit 2), except missing records
    with --allow-missing. Unparseable or empty outputs count as wrong, never dropped.
    """
    from rich.console import Console

    from moral_bench.results import write_results
    from moral_bench.scoring import score
    from moral_bench.table import print_results

    judge = judge_for(verdicts, judge_url, judge_model, progress, judge_errors)
    if json_out:  # never over an input (the predictions, their sidecar, the verdicts) or into the dataset
        check_output(json_out, "--json", inputs=with_sidecars([predictions, verdicts]), datasets=[dataset])
    results = score(
        predictions,
        dataset,
        config,
        split,
        allow_missing=allow_missing,
        judge=judge,
        progress=progress,
        workers=workers,
    )
    print_results(results, Console(width=160, soft_wrap=True))
    if json_out:
        click.echo(f"wrote {write_results(results, json_out)}")
