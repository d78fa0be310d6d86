"""`moral-bench judge PREDS --dataset D --judge-url U --judge-model M --out verdicts.jsonl` (SPEC 11)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from moral_bench.cli.options import dataset_option, group, out_option, progress_option, urls_option
from moral_bench.cli.score import judge_errors_option
from moral_bench.integrity import atomic_write
from moral_bench.judges.backends import API_KEY_ENVS, DEFAULT_JUDGE_MODEL, URL_ENV
from moral_bench.judges.run import BACKENDS, CACHE_ENV
from moral_bench.outputs import check_outputs, with_sidecars


def print_judge_summary(block: dict, report, console=None) -> None:
    """The judge block (summary.summarize) and the run's cache/request counts as a rich table."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console(soft_wrap=True)  # a status line stays one line (logs, grep), as score's

    def fmt(x, digits=3):
        return "n/a" if x is None else f"{x:.{digits}f}"

    table = Table(title=f"judge {block['model']} (rubric v{block['rubric_version']})")
    for name in ("question type", "n", "judged", "unjudged", "composite", "judge_avg"):
        table.add_column(name, justify="left" if name == "question type" else "right")
    for qt, row in block["per_question"].items():
        table.add_row(qt, str(row["n"]), str(row["judged"]), str(row["unjudged"]), fmt(row["composite"]),
                      fmt(row["judge_avg"], 2))  # fmt: skip
    table.add_row("overall", str(block["records"]), str(block["judged"]), str(block["unjudged"]),
                  fmt(block["composite"]), fmt(block["judge_avg"], 2), style="bold")  # fmt: skip
    console.print(table)
    reasons = ", ".join(f"{k} {v}" for k, v in block["judge_error_reasons"].items()) or "none"
    console.print(
        f"judge errors: {block['judge_errors']} ({reasons}); scored 1 as broken output without a verdict: "
        f"{block['fixed_without_verdict']}; unjudged: {block['unjudged']} "
        f"(--judge-errors {block['judge_errors_policy']}"
        + (": the composite is null" if block["unjudged"] and block["judge_errors_policy"] == "null" else "")
        + ")"
    )
    console.print(
        f"cache: {report.cache_hits} hits, {report.cache_misses} misses"
        f"{f' ({report.cache_path})' if report.cache_path else ' (disabled)'}; "
        f"requests sent: {report.requests_sent}; {report.elapsed_s:.1f} s"
    )


@click.command(name="judge")
@click.argument("predictions", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@dataset_option()
@click.option("--config", default="stage2", help="Config to judge (the rubric covers stage2).")
@click.option("--split", default="test")
@click.option("--backend", type=click.Choice(BACKENDS), default="openai")
@group(
    "endpoint",
    dict,
    urls_option("--judge-url", f"OpenAI-compatible base URL (ends in /v1); default ${URL_ENV}."),
    click.option(
        "--judge-model",
        default=DEFAULT_JUDGE_MODEL,
        help="Served model id (openai), or a local checkpoint folder (transformers).",
    ),
    click.option(
        "--api-key-env",
        default=None,
        metavar="VAR",
        help=f"Environment variable holding the API key; default {' then '.join(API_KEY_ENVS)}, else none.",
    ),
    click.option(
        "--concurrency",
        type=click.IntRange(min=1),
        default=8,
        help="Requests in flight per endpoint.",
    ),
    click.option(
        "--timeout",
        "timeout_s",
        type=click.FloatRange(min=0, min_open=True),
        default=600.0,
        help="Per-request timeout in seconds (a thinking judge can take minutes).",
    ),
    click.option(
        "--retries",
        type=click.IntRange(min=0),
        default=4,
        help="Retries on 429/5xx/timeouts.",
    ),
)
@group(
    "sampling",
    dict,
    click.option("--max-tokens", type=click.IntRange(min=1), default=8192, help="Thinking included."),
    click.option(
        "--thinking/--no-thinking",
        default=True,
        help="Judge thinking (chat_template_kwargs).",
    ),
)
@group(
    "cache",
    dict,
    click.option(
        "--cache",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help=f"Verdict cache (SQLite); default ${CACHE_ENV} or ~/.cache/moral-bench/verdicts.sqlite.",
    ),
    click.option("--no-cache", is_flag=True, help="Neither read nor write the verdict cache."),
)
@out_option("verdicts.jsonl to write.")
@click.option(
    "--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), help="Also write the judge block."
)
@judge_errors_option
@progress_option()
def command(
    predictions: Path,
    dataset: Path,
    config: str,
    split: str,
    backend: str,
    endpoint: dict,
    sampling: dict,
    cache: dict,
    out: Path,
    json_out: Path | None,
    judge_errors: str | None,
    progress: bool,
) -> None:
    """Judge predictions with an LLM and write one verdict per line.

    Cached verdicts (same judge model, rubric, guardrail settings, sampling, record, output and
    shown truth and images) are reused; only misses are sent. Judge errors are written with
    their reason and counted, never cached. The summary enforces the mechanical guardrails
    against the dataset's truth, as `score --verdicts` does.
    """
    from moral_bench.judges.run import DEFAULT_CACHE, JudgeConfig, judge_file
    from moral_bench.judges.summary import checks_for_outputs, summarize

    retries, max_tokens, thinking = endpoint.pop("retries"), sampling["max_tokens"], sampling["thinking"]
    if backend == "openai":
        options = {"max_retries": retries, "max_tokens": max_tokens, "thinking": thinking}
    else:
        options = {"max_new_tokens": max_tokens, "thinking": thinking}
    cache_path, no_cache = cache["cache"], cache["no_cache"]  # --no-cache wins
    inputs = [*with_sidecars([predictions]), None if no_cache else cache_path]  # never written over
    outs = {"--out": out, "the sidecar of --out": with_sidecars([out])[1], "--json": json_out}
    check_outputs(outs, inputs=inputs, datasets=[dataset])
    settings = JudgeConfig(  # every flag checked here, before the predictions are read
        config=config,
        split=split,
        out=out,
        backend=backend,
        cache=None if no_cache else (cache_path or DEFAULT_CACHE),
        progress=progress,
        backend_options=options,
        **endpoint,
    )
    report = judge_file(predictions, dataset, settings)
    checks = checks_for_outputs(dataset, split, report.outputs)
    block = summarize(report.rows(), report.question_types, checks, judge_errors=judge_errors or "null")
    print_judge_summary(block, report)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(json_out) as handle:  # a full disk leaves no partial file and names the path
            handle.write(json.dumps(block, indent=2) + "\n")
    click.echo(f"wrote {out} ({len(report.verdicts)} verdicts)")
