"""The `moral-bench` command line: a thin lazy group over the Python API.

Each command lives in its own module (moral_bench/cli/<name>.py, exporting `command`)
and is imported only when invoked, so `moral-bench score` never imports torch.
Exit codes (SPEC section 13): 0 ok, 2 bad input or usage, 1 internal error.
"""

from __future__ import annotations

import importlib
import os
import sys

import click

from moral_bench import __version__
from moral_bench.errors import MoralBenchError

COMMANDS: dict[str, str] = {
    "synth": "Write a synthetic dataroot in the nuScenes on-disk format.",
    "inspect": "Print the extracted truth of keyframes as JSON Lines.",
    "render": "Render one keyframe's BEV image to a PNG.",
    "build": "Build the versioned dataset folder (stage1, stage2, frames).",
    "verify": "Re-hash a dataset folder against its manifest.",
    "publish": "Upload a verified dataset folder to the Hugging Face hub and tag it.",
    "validate": "Validate a predictions file against a dataset split.",
    "score": "Score a predictions file and write results JSON.",
    "compare": "Paired frame-bootstrap differences B - A of two results files.",
    "predict": "Write predictions: reference baselines or conditions A-D.",
    "judge": "Judge predictions with an LLM over an OpenAI-compatible endpoint.",
    "calibrate": "Agreement between judge verdicts and human scores or a second judge.",
    "annotate": "Serve a local page for human ratings of a stratified sample (for calibrate).",
    "train": "Reference two-stage LoRA training (MoRAL).",
    "leaderboard": "Render the paper's tables, figures and an HTML page from results.",
    "view": "Write a static results viewer: every record, filters, side-by-side runs.",
    "demo": "End to end on a small synthetic source: synth, build, predict, score, leaderboard.",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"moral_bench.cli.{name}")
        return module.command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # Short help from the table above, so `--help` does not import every command.
        with formatter.section("Commands"):
            formatter.write_dl(list(COMMANDS.items()))


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="moral-bench")
def cli() -> None:
    """moral-bench: sensor-grounded BEV reasoning benchmark for compact VLMs."""


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and maps errors to exit codes without tracebacks."""
    try:
        cli.main(args=argv, prog_name="moral-bench", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return 2
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 1
    except MoralBenchError as exc:
        click.echo(f"error: {exc}", err=True)
        return exc.exit_code
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    except Exception as exc:  # an internal error: one line unless debugging
        if os.environ.get("MORAL_BENCH_DEBUG"):
            raise
        click.echo(
            f"internal error: {type(exc).__name__}: {exc} (set MORAL_BENCH_DEBUG=1 for a traceback)", err=True
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
