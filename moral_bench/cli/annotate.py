"""`moral-bench annotate --dataset D --predictions [COND=]P... --out RATINGS --rater NAME`: a local
rating page for human scores; the ratings file is what `calibrate --human` reads."""

from __future__ import annotations

import click

from moral_bench.cli.options import dataset_option, out_option
from moral_bench.judges.annotate import DEFAULT_PER_CELL, DEFAULT_PORT, DEFAULT_SAMPLE_SEED


@click.command("annotate")
@dataset_option()
@click.option(
    "--predictions",
    "prediction_specs",
    multiple=True,
    required=True,
    metavar="[COND=]PATH",
    help="Stage-2 predictions of one condition (repeat; COND=PATH names it, else the file stem).",
)
@out_option("Ratings JSON Lines (appended).")
@click.option("--rater", required=True, help="The rater's name, written with every rating.")
@click.option("--split", default="test")
@click.option(
    "--per-cell",
    type=click.IntRange(min=1),
    default=DEFAULT_PER_CELL,
    help="Records per question type (each rated under every condition).",
)
@click.option("--seed", type=int, default=DEFAULT_SAMPLE_SEED, help="Sample seed.")
@click.option(
    "--port",
    type=click.IntRange(0, 65535),
    default=DEFAULT_PORT,
    help="Port on 127.0.0.1 (0: any free).",
)
def command(dataset, prediction_specs, out, rater, split, per_cell, seed, port):
    """Serve a rating page on 127.0.0.1: a stratified, seeded sample over condition x question type,
    the condition hidden; a 1-5 score, the primary failure mode and a comment per item, with
    keyboard shortcuts. Every rating is appended and flushed to OUT at once; run the same command
    again to resume where the rater stopped. Stop with Ctrl+C."""
    from moral_bench.judges.annotate import AnnotationSession, serve

    session = AnnotationSession(
        dataset, list(prediction_specs), out, rater, split=split, per_cell=per_cell, seed=seed
    )
    server = serve(session, port)
    done = session.state()["done"]
    click.echo(
        f"{len(session.sample)} items ({len(session.outputs)} conditions x up to {per_cell} records per question "
        f"type, seed {seed}); {done} already rated by {session.rater}; ratings go to {out}"
    )
    click.echo(f"open {server.url}  (Ctrl+C stops; run again to resume)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:  # Ctrl+C is how a rater stops: every rating is already on disk
        click.echo(f"stopped: {session.state()['done']} of {len(session.sample)} rated by {session.rater}")
    finally:
        server.server_close()
