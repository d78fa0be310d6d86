"""Typed errors. The CLI maps BadInput to exit code 2 (one message, no traceback)."""


class MoralBenchError(Exception):
    """Base class of every error moral-bench raises on purpose."""

    exit_code = 1


class BadInput(MoralBenchError):
    """The user's input (a file, a folder, an option) is wrong; the message says how to fix it."""

    exit_code = 2


class DatasetError(BadInput):
    """A dataroot or dataset folder is missing, malformed or fails verification."""


class SourceFileError(DatasetError):
    """A source file (or table record) a build cannot use (moral_bench.builders.source_checks).

    The message names the file and the sample token; `path`, `sample_token` and `problem` hold
    them apart (None when the error was rebuilt from its message alone, e.g. across Ray)."""

    def __init__(self, message: str, path: str | None = None, sample_token: str | None = None, problem=None):
        super().__init__(message)
        self.path = path
        self.sample_token = sample_token
        self.problem = problem

    def __reduce__(self):
        # raised in build worker processes: crosses the process boundary whole
        return (type(self), (str(self), self.path, self.sample_token, self.problem))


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
