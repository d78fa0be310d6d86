"""`moral-bench view RESULTS... --dataset D --out DIR`: the static results viewer."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli.options import dataset_option, out_option


@click.command("view")
@click.argument(
    "results", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@dataset_option("Dataset folder scored.")
@out_option("Output folder.", folder=True)
@click.option(
    "--predictions",
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Predictions of the i-th results file, where it is not at the path the results record (repeat).",
)
@click.option(
    "--verdicts",
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="verdicts.jsonl of the i-th results file, to show judge scores and rationales (repeat).",
)
@click.option(
    "--dataroot",
    type=click.Path(file_okay=False, path_type=Path),
    help="The nuScenes-format source the dataset was built from: adds object footprints and drawn wedges "
    "to the overlay (needs --version).",
)
@click.option(
    "--version", "source_version", help="Source version folder, e.g. v1.0-trainval (with --dataroot)."
)
@click.option("--title", default="moral-bench results viewer", help="Page title.")
def command(results, dataset, out, predictions, verdicts, dataroot, source_version, title):
    """Write a static site over RESULTS (results JSON of one dataset split, from `moral-bench
    score --json`): OUT/index.html lists every record with filters, OUT/r/ holds a page per record
    (BEV with a truth overlay, CAM_FRONT, prompt, target, truth, each run's output side by side
    with the read answer lines highlighted). Open OUT/index.html in a browser; no server needed."""
    from moral_bench.leaderboard.viewer import build_viewer
    from moral_bench.outputs import VIEW_MARKER, claim_folder

    if (dataroot is None) != (source_version is None):
        raise click.UsageError("--dataroot and --version go together")
    source = (dataroot, source_version) if dataroot is not None else None
    inputs = [*results, *predictions, *verdicts]  # a folder it did not write, an input, the dataset: refused
    claim_folder(out, VIEW_MARKER, "--out", "view", inputs=inputs, datasets=[dataset], dataroots=[dataroot])
    site = build_viewer(
        list(results),
        dataset,
        out,
        predictions=list(predictions),
        verdicts=list(verdicts),
        source=source,
        title=title,
    )
    click.echo(
        f"wrote {site.records} record pages and the images of {site.frames} frames "
        f"({site.bytes / 1e6:.1f} MB) in {site.seconds:.1f} s"
    )
    for name, problems in site.mismatches.items():
        if problems:
            click.echo(
                f"warning: {name}: {len(problems)} value(s) differ from its results file, e.g. {problems[0]}"
            )
    click.echo(f"open: {site.index}")
