"""`moral-bench synth OUT [--scenes N] [--samples-per-scene M] [--seed S] [--sweeps]` (SPEC section 13)."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli.options import seed_option


@click.command(name="synth")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--scenes", default=10, type=int, help="Number of scenes.")
@click.option("--samples-per-scene", default=20, type=int, help="Keyframes (2 Hz) per scene.")
@seed_option()
@click.option(
    "--sweeps",
    is_flag=True,
    help="Also write the intermediate sweeps (LiDAR 20 Hz, radar 13 Hz, cameras 12 Hz).",
)
def command(out: Path, scenes: int, samples_per_scene: int, seed: int, sweeps: bool) -> None:
    """Write a synthetic dataroot in the nuScenes on-disk format (version folder v1.0-synth) and
    print the coverage table that extraction reads back from it."""
    from moral_bench.builders.synth import synthesize

    report = synthesize(out, scenes=scenes, samples_per_scene=samples_per_scene, seed=seed, sweeps=sweeps)
    click.echo(report.table())
