"""Typed errors. The CLI maps BadInput to exit code 2 (one message, no traceback)."""


class MoralBenchError(Exception):
    """Base class of every error moral-bench raises on purpose."""

    exit_code = 1


class BadInput(MoralBenchError):
    """The user's input (a file, a folder, an option) is wrong; the message says how to fix it."""

    exit_code = 2


class DatasetError(BadInput):
    """A dataroot or dataset folder is missing, malformed or fails verification."""


class PredictionsError(BadInput):
    """A predictions file fails validation."""


class MissingExtra(BadInput):
    """An optional dependency is not installed; the message names the pip command."""

    def __init__(self, package: str, extra: str):
        super().__init__(f"{package} is not installed: pip install 'moral-bench[{extra}]'")


def require(module: str, extra: str):
    """Import an optional module or raise MissingExtra naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtra(module.split(".")[0], extra) from exc


class TeacherError(BadInput):
    """The Stage-2 teacher left a split with no usable answer (endpoint down, every answer rejected)."""
