"""`moral-bench demo`: the whole pipeline on a small synthetic source (what `make demo` runs)."""

from __future__ import annotations

import click

from moral_bench.cli.options import out_option, progress_option, seed_option, workers_option


@click.command("demo")
@out_option("Folder of everything the demo writes.", folder=True, default="demo-out")
@click.option("--scenes", type=click.IntRange(min=3), default=5, help="Synthetic scenes.")
@click.option("--samples-per-scene", type=click.IntRange(min=2), default=8)
@seed_option()
@workers_option("Build processes.", default=2)
@progress_option("Progress bars on stderr.")
def command(out, scenes, samples_per_scene, seed, workers, progress):
    """synth -> build -> predict (oracle, blind, tiny model as condition B) -> score -> leaderboard.

    The judge step runs when $MORAL_JUDGE_URL is set (model: $MORAL_JUDGE_MODEL, default the
    SPEC's Gemma 4 judge) and is skipped, saying so, otherwise. A rerun replaces OUT when an
    earlier demo made it.
    """
    from moral_bench.demo import options_from_env, run_demo

    options = options_from_env(
        out, scenes=scenes, samples_per_scene=samples_per_scene, seed=seed, workers=workers, progress=progress
    )
    run_demo(options, log=click.echo)
