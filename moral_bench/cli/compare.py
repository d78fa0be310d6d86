"""`moral-bench compare A B`: paired frame-bootstrap differences B - A of two results files."""

from __future__ import annotations

import click


@click.command("compare")
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write the comparison JSON here.")
def command(a, b, json_out):
    """Compare two results files (`moral-bench score --json`) of the same dataset manifest,
    config and split: each metric's difference B - A with a paired frame-bootstrap 95%
    interval and p-value. Exit 2 when a file is not valid results or the runs differ in
    dataset, config or split."""
    from rich.console import Console

    from moral_bench.compare import compare, write_comparison
    from moral_bench.outputs import check_output
    from moral_bench.results import read_results
    from moral_bench.table import print_comparison

    if json_out:  # never over a results file it reads
        check_output(json_out, "--json", inputs=[a, b])
    comparison = compare(read_results(a), read_results(b), a_path=str(a), b_path=str(b))
    print_comparison(comparison, Console(width=160, soft_wrap=True))
    if json_out:
        click.echo(f"wrote {write_comparison(comparison, json_out)}")
