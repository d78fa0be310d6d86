"""The `moral-bench` command line: a thin lazy group over the Python API.

Each command lives in its own module (moral_bench/cli/<name>.py, exporting `command`)
and is imported only when invoked, so `moral-bench score` never imports torch.
Exit codes (SPEC section 13): 0 ok, 2 bad input or usage, 1 internal error, 130 interrupted.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import os
import re
import sys

import click

from moral_bench import __version__
from moral_bench.errors import BadInput, MoralBenchError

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
    "import-log": "A harness run (inspect_ai log, lmms-eval samples) as a predictions file.",
    "lmms-task": "Write an lmms-eval task folder for a dataset (--include_path DIR).",
    "judge": "Judge predictions with an LLM over an OpenAI-compatible endpoint.",
    "calibrate": "Agreement between judge verdicts and human scores or a second judge.",
    "annotate": "Serve a local page for human ratings of a stratified sample (for calibrate).",
    "train": "Reference two-stage LoRA training (MoRAL).",
    "leaderboard": "Render the paper's tables, figures and an HTML page from results.",
    "view": "Write a static results viewer: every record, filters, side-by-side runs.",
    "demo": "End to end on a small synthetic source: synth, build, predict, score, leaderboard.",
}


_RAY_ADDRESS = re.compile(
    r"^(?:ray://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?):(?P<port>\d{1,5})$"
)


def ray_address_option(ctx, param, value: str | None) -> str | None:
    """click callback of --ray-address: None, 'local', 'auto', HOST:PORT or ray://HOST:PORT
    (HOST a name, an IPv4 address or a bracketed IPv6 address; PORT 1-65535), else a usage
    error (exit 2) naming the option and the forms it takes."""
    if value is None or value in ("local", "auto"):
        return value
    match = _RAY_ADDRESS.match(value.strip())
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise click.BadParameter(
            f"{value!r} is not a Ray address: pass 'local' (a private instance), 'auto', HOST:PORT of a "
            "cluster's head (e.g. 10.0.0.5:6379) or ray://HOST:PORT",
            ctx=ctx,
            param=param,
        )
    return value.strip()


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"moral_bench.cli.{name.replace('-', '_')}")
        return module.command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # Short help from the table above, so `--help` does not import every command.
        with formatter.section("Commands"):
            formatter.write_dl(list(COMMANDS.items()))


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="moral-bench")
def cli() -> None:
    """moral-bench: sensor-grounded BEV reasoning benchmark for compact VLMs."""


# OSErrors of the machine (a full disk, a quota, a read-only or forbidden folder): bad input
# naming the file, wherever a command writes or creates a folder
_MACHINE_ERRNOS = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EFBIG}
)


def _silence_stdout(stream) -> None:
    """Point a failed stdout at /dev/null, so the interpreter's final flush of what it could not
    take fails no second time ("Exception ignored ... BrokenPipeError")."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)


class StdoutError(Exception):
    """A write to standard output failed (a closed pipe, a full device): its cause is the OSError.
    Not an OSError itself: click's main would turn a closed pipe (EPIPE) into a bare exit 1."""


class _Stdout:
    """sys.stdout while a command runs: the same stream, its write errors raised as StdoutError,
    so the entry point tells them from the errors of the files a command writes."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        return self._guarded(self._stream.write, text)

    def flush(self):
        return self._guarded(self._stream.flush)

    @staticmethod
    def _guarded(call, *args):
        try:
            return call(*args)
        except OSError as exc:
            raise StdoutError(exc.strerror) from exc

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _check_argument_encoding(args) -> None:
    """BadInput for an argument that is not text in this interpreter's encoding: under the C
    locale with UTF-8 mode off, a non-ASCII path arrives as undecodable bytes (surrogate
    escapes), which opens as a file but can never be written into a JSON file or printed; the
    message names the argument and how to run in UTF-8."""
    if sys.getfilesystemencoding().lower().replace("-", "") == "utf8":
        return
    for arg in args:
        if isinstance(arg, str) and any("\udc80" <= ch <= "\udcff" for ch in arg):
            shown = os.fsencode(arg).decode("utf-8", "replace").encode("ascii", "backslashreplace").decode()
            raise BadInput(
                f"the argument '{shown}' is not {sys.getfilesystemencoding()} text (this Python runs with the "
                "C locale, UTF-8 mode off): rerun with PYTHONUTF8=1 or LC_ALL=C.UTF-8 set, or use an ASCII path"
            )


def _interrupted() -> int:
    click.echo("interrupted", err=True)
    return 130


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and maps errors to exit codes without tracebacks: 0 ok, 2 bad
    input (one line naming the file or option), 1 internal error, 130 interrupted (Ctrl-C). A
    closed stdout (`moral-bench inspect --json | head -1`) ends quietly with 0; a full one is
    bad input naming stdout."""
    stdout = sys.stdout
    sys.stdout = _Stdout(stdout)
    try:
        _check_argument_encoding(sys.argv[1:] if argv is None else argv)
        cli.main(args=argv, prog_name="moral-bench", standalone_mode=False)
        sys.stdout.flush()  # what the command printed, written now: a failing stdout fails here
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return 2
    except click.exceptions.Abort as exc:
        # click turns Ctrl-C (KeyboardInterrupt) into Abort before it returns
        if isinstance(exc.__context__, KeyboardInterrupt) or isinstance(exc.__cause__, KeyboardInterrupt):
            return _interrupted()
        click.echo("aborted", err=True)
        return 1
    except MoralBenchError as exc:
        click.echo(f"error: {exc}", err=True)
        return exc.exit_code
    except KeyboardInterrupt:
        return _interrupted()
    except StdoutError as exc:
        _silence_stdout(stdout)
        if exc.__cause__.errno == errno.EPIPE:  # the reader has what it wanted (`| head -1`): not an error
            return 0
        click.echo(f"error: standard output: {exc}; what was printed is incomplete", err=True)
        return 2
    except OSError as exc:
        if exc.errno in _MACHINE_ERRNOS and exc.filename is not None:
            click.echo(f"error: {exc.filename}: {exc.strerror}; free space or choose another path", err=True)
            return 2
        return _internal(exc)
    except Exception as exc:  # an internal error: one line unless debugging
        return _internal(exc)
    finally:
        sys.stdout = stdout
    return 0


def _internal(exc: Exception) -> int:
    if os.environ.get("MORAL_BENCH_DEBUG"):
        raise exc
    click.echo(
        f"internal error: {type(exc).__name__}: {exc} (set MORAL_BENCH_DEBUG=1 for a traceback)", err=True
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
