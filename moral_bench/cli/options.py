"""Options the commands share, defined once, and option groups.

`group` bundles several options into one parameter of the command function: the record its
builder makes of their values, so a command with many flags takes a few records, validated
(BadInput naming the flag) before any work starts.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import click

from moral_bench.endpoint_config import url_option


def out_option(help: str, *, folder: bool | None = False, default: str | None = None):
    """`--out PATH` (a pathlib.Path): a file, a folder (`folder` True) or either (None); required
    unless it has a default."""
    kind = click.Path(file_okay=folder is not True, dir_okay=folder is not False, path_type=Path)
    shown = default is not None
    return click.option(
        "--out", required=not shown, default=default, show_default=shown, type=kind, help=help
    )


def seed_option(help: str = "Seed: same seed, same bytes.", default: int = 0):
    return click.option("--seed", type=click.IntRange(min=0), default=default, help=help)


def workers_option(help: str, default: int | None = 1):
    """`--workers N` (N >= 1); `default` None leaves the choice to the command (its help says how)."""
    shown = default is not None
    return click.option(
        "--workers", type=click.IntRange(min=1), default=default, show_default=shown, help=help
    )


def progress_option(help: str = "Progress bar on stderr."):
    return click.option("--progress/--no-progress", default=True, help=help)


def urls_option(flag: str, help: str):
    """A repeatable base-URL flag (`@FILE` read too): one endpoint or several."""
    more = " Repeat the flag, or @FILE (one URL a line), to spread requests over several endpoints."
    return click.option(flag, multiple=True, callback=url_option, help=help + more)


def dataset_option(help: str = "Dataset folder."):
    """`--dataset DIR` (a pathlib.Path), required."""
    return click.option(
        "--dataset", required=True, type=click.Path(file_okay=False, path_type=Path), help=help
    )


def group(name: str, build: Callable[..., object], *options) -> Callable:
    """A decorator applying `options` (click.option decorators, in the order they are listed) whose
    values reach the command as one keyword `name` = build(**values), not as parameters of their own."""

    def decorate(command: Callable) -> Callable:
        @functools.wraps(command)
        def wrapper(*args, **kwargs):
            values = {key: kwargs.pop(key) for key in names}
            return command(*args, **kwargs, **{name: build(**values)})

        wrapper.__click_params__ = list(getattr(command, "__click_params__", []))
        before = len(wrapper.__click_params__)
        for option in reversed(options):
            wrapper = option(wrapper)
        names = [p.name for p in wrapper.__click_params__[before:]]
        return wrapper

    return decorate
