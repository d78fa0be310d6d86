"""`moral-bench calibrate --verdicts [COND=]V (--human [COND=]H | --against [COND=]V2) [--json OUT]`
(SPEC section 11), or a judge against a reference judge."""

from __future__ import annotations

import json
from pathlib import Path

import click

from moral_bench.errors import BadInput
from moral_bench.spec import BOOTSTRAP_SAMPLES, BOOTSTRAP_SEED


@click.command(name="calibrate")
@click.option(
    "--verdicts",
    "verdict_specs",
    multiple=True,
    required=True,
    metavar="[COND=]PATH",
    help="verdicts.jsonl of one condition; repeat for several conditions (COND=PATH names it).",
)
@click.option(
    "--human",
    "human_specs",
    multiple=True,
    metavar="[COND=]PATH",
    help="Human scores: ratings JSONL (moral-bench annotate) or CSV of id, rater, score[, condition]; "
    "COND=PATH sets the condition.",
)
@click.option(
    "--against",
    "against_specs",
    multiple=True,
    metavar="[COND=]PATH",
    help="A second judge's verdicts.jsonl per condition, instead of --human: judge-vs-judge agreement "
    "(two judge models, or one model under two rubric versions).",
)
@click.option(
    "--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), help="Write the report JSON."
)
@click.option("--samples", type=click.IntRange(min=1), default=BOOTSTRAP_SAMPLES)
@click.option("--seed", type=int, default=BOOTSTRAP_SEED)
def command(
    verdict_specs: tuple[str, ...],
    human_specs: tuple[str, ...],
    against_specs: tuple[str, ...],
    json_out: Path | None,
    samples: int,
    seed: int,
) -> None:
    """Agreement between judge verdicts and human scores (--human) or a second judge's verdicts
    (--against): Spearman, Kendall tau-b, quadratic weighted kappa, Krippendorff's alpha
    (ordinal), MAE, per condition and overall, with bootstrap intervals, and whether the
    condition ranking matches."""
    from moral_bench.judges.annotate import split_spec
    from moral_bench.judges.calibrate import (
        calibrate,
        judge_reference,
        load_verdict_sets,
        read_human_scores,
        render_report,
    )

    if bool(human_specs) == bool(against_specs):
        raise BadInput("give the reference side once: --human [COND=]PATH or --against [COND=]PATH")
    judges: set = set()
    verdict_sets = load_verdict_sets(list(verdict_specs), judges)
    judge = _one_judge(judges, "--verdicts")
    reference = None
    humans = []
    if against_specs:
        others: set = set()
        reference_sets = load_verdict_sets(list(against_specs), others)
        ref = _one_judge(others, "--against") or {"model": None, "rubric_version": None}
        if ref == judge:
            raise BadInput(
                f"--against names the same judge and rubric version as --verdicts ({ref}): agreement of a "
                "judge with itself says nothing; compare two models or two rubric versions"
            )
        humans, errors = judge_reference(reference_sets, f"{ref['model']} (rubric v{ref['rubric_version']})")
        reference = {"kind": "judge", **ref, "errors": errors}
    for spec in human_specs:
        condition, path = split_spec(spec)
        humans += read_human_scores(path, condition)
    report = calibrate(verdict_sets, humans, samples=samples, seed=seed, judge=judge, reference=reference)
    render_report(report)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        click.echo(f"wrote {json_out}")


def _one_judge(judges: set, flag: str) -> dict | None:
    """{model, rubric_version} of the one judge a set of verdict files names; BadInput for several."""
    if len(judges) > 1:
        raise BadInput(f"{flag} come from different judges or rubric versions: {sorted(judges, key=str)}")
    return dict(zip(("model", "rubric_version"), next(iter(judges)), strict=True)) if judges else None
