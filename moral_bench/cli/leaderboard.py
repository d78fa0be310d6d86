"""`moral-bench leaderboard`: the paper's tables, figures and an HTML page from results files."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli.options import out_option


@click.command("leaderboard")
@click.argument("results", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@out_option("Output folder.", folder=True)
@click.option("--no-paper", is_flag=True, help="Leave out the paper's reference rows (measured rows only).")
@click.option("--title", default="moral-bench leaderboard", help="Page title.")
def command(results, out, no_paper, title):
    """Render RESULTS (folders of results JSON from `moral-bench score --json`, calibration JSON
    from `moral-bench calibrate --json`, or single files) into OUT: tables.md, tables.tex
    (booktabs), figures/*.png and a self-contained index.html."""
    from moral_bench.leaderboard.html import write_leaderboard
    from moral_bench.outputs import LEADERBOARD_MARKER, claim_folder

    # never a folder of others' files, never over an input
    claim_folder(out, LEADERBOARD_MARKER, "--out", "leaderboard", inputs=results)
    files = write_leaderboard(list(results), out, include_paper=not no_paper, title=title)
    click.echo(f"read {files.runs} results file(s) and {files.calibrations} calibration file(s)")
    click.echo(f"tables:  {files.markdown}")
    click.echo(f"latex:   {files.latex}")
    for path in files.figures:
        click.echo(f"figure:  {path}")
    click.echo(f"page:    {files.html}")
