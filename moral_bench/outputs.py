"""Where the commands write: the one guard every writing command calls before it writes.

A command's output path is refused (BadInput, exit 2, before anything is read or written) when,
after resolving symbolic links (and, for an existing file, by identity, so a hard link counts):

- it is one of the command's inputs (`score a.jsonl --json a.jsonl`, `judge P --out P`, the
  verdict cache, the other output of the same command);
- it is a dataset folder the command reads, or lies inside it (`predict --out DS/manifest.json`,
  `view --out DS`): a dataset folder holds only what its manifest lists, so a file written there
  makes it fail `verify`;
- it is the dataroot (a nuScenes-format source), lies inside it, or (a folder output) contains it.

Folder outputs (`view --out`, `leaderboard --out`) also refuse a non-empty folder that the same
command did not write: each such folder carries a marker file the command writes first
(`claim_folder`), so rerunning the command into its own folder works and a folder of the user's
files is never mixed into. `build --out` publishes with `rename_noreplace` and `check_replaceable`."""

from __future__ import annotations

import ctypes
import errno
import json
import os
from collections.abc import Iterable
from pathlib import Path

from moral_bench.errors import BadInput
from moral_bench.spec import MANIFEST_FILE, MANIFEST_SCHEMA

VIEW_MARKER = ".moral-bench-view"
LEADERBOARD_MARKER = ".moral-bench-leaderboard"

PathLike = str | os.PathLike


def _real(path: PathLike) -> Path:
    return Path(os.path.realpath(os.fspath(path)))


def _same(a: PathLike, b: PathLike) -> bool:
    """The same file: equal real paths, or (both existing) the same inode (a hard link)."""
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _given(paths: Iterable[PathLike | None] | None) -> list[PathLike]:
    return [p for p in (paths or ()) if p is not None and os.fspath(p) != ""]


def _resolved_note(path: PathLike, real: Path) -> str:
    return "" if Path(os.path.abspath(path)) == real else f" (it resolves to {real})"


def check_output(
    path: PathLike,
    option: str,
    *,
    inputs: Iterable[PathLike | None] | None = (),
    datasets: Iterable[PathLike | None] | None = (),
    dataroots: Iterable[PathLike | None] | None = (),
    folder: bool = False,
    others: dict[str, PathLike | None] | None = None,
) -> Path:
    """The output path as given, after the refusals of the module docstring (BadInput naming
    `option`, the path and what it would destroy); `others`: option -> path of the command's
    other outputs."""
    out = Path(path)
    real = _real(out)
    note = _resolved_note(out, real)
    for other, given in (others or {}).items():
        if given is not None and _same(out, given):
            raise BadInput(
                f"{option} {out}{note} is also {other} {given}: one file cannot hold both; choose two paths"
            )
    for given in _given(inputs):
        if _same(out, given):
            raise BadInput(
                f"{option} {out}{note} is the input {given}: writing there would destroy that input; "
                "choose another path"
            )
    for kind, roots, why in (
        ("dataset folder", datasets, "a dataset folder holds only the files its manifest lists (verify would fail)"),
        ("dataroot", dataroots, "a command never writes into its source"),
    ):  # fmt: skip
        for root in _given(roots):
            root_real = _real(root)
            if real == root_real:
                how = "is"
            elif root_real in real.parents:
                how = "is inside"
            elif folder and real in root_real.parents:
                how = "contains"
            else:
                continue
            raise BadInput(f"{option} {out}{note} {how} the {kind} {root}: {why}; choose a path outside it")
    return out


def claim_folder(
    out: PathLike,
    marker: str,
    option: str,
    command: str,
    *,
    inputs: Iterable[PathLike | None] | None = (),
    datasets: Iterable[PathLike | None] | None = (),
    dataroots: Iterable[PathLike | None] | None = (),
) -> Path:
    """Check a folder output (check_output) and refuse an existing folder that is not empty and
    holds no `marker` (it was not written by `command`); then create the folder and the marker,
    so a rerun of `command` may write there again. BadInput naming the folder otherwise."""
    out = check_output(out, option, inputs=inputs, datasets=datasets, dataroots=dataroots, folder=True)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{option} {out} exists and is not a folder; choose a new or empty folder")
    if out.is_dir() and not (out / marker).is_file():
        try:
            first = next(iter(sorted(p.name for p in out.iterdir())), None)
        except OSError as exc:
            raise BadInput(f"{option} {out}: cannot list the folder ({exc.strerror or exc})") from exc
        if first is not None:
            raise BadInput(
                f"{option} {out} is not empty (it holds {first}, ...) and was not written by "
                f"`moral-bench {command}` (no {marker} in it); writing there could replace files "
                "that are not its own: choose a new or empty folder"
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / marker).write_text(
            f"written by moral-bench {command}; `moral-bench {command} --out` may rewrite this folder\n",
            encoding="utf-8",
        )
    except OSError as exc:
        where = exc.filename or out
        raise BadInput(
            f"{option} {out}: cannot write {where} ({exc.strerror or exc}); choose another folder"
        ) from exc
    return out


# --- build --out ----------------------------------------------------------------------------------


def foreign_files(folder: Path, manifest: dict) -> list[str]:
    """Folder-relative POSIX paths of the files (and links, and anything not a folder) under
    `folder` that its manifest's "files" does not list, manifest.json aside; sorted."""
    listed = set(manifest.get("files") or {})
    found = []
    for path in folder.rglob("*"):
        if path.is_dir() and not path.is_symlink():
            continue
        name = path.relative_to(folder).as_posix()
        if name != MANIFEST_FILE and name not in listed:
            found.append(name)
    return sorted(found)


def check_replaceable(out: Path) -> None:
    """What `build --overwrite` may replace: an empty folder, or a dataset folder written by
    `moral-bench build` whose files are exactly those its manifest lists (manifest.json aside).
    BadInput naming the folder and every other file (up to 10) otherwise; nothing is touched."""
    if not out.is_dir() or out.is_symlink():
        raise BadInput(f"{out} exists and is not a folder; remove it or choose another --out")
    if not any(out.iterdir()):
        return
    manifest_path = out / MANIFEST_FILE
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("schema") != MANIFEST_SCHEMA:
        raise BadInput(
            f"{out} is not a moral-bench dataset folder (no manifest.json written by `moral-bench build`) "
            "and not empty; --overwrite replaces only a dataset folder: choose another --out or empty it"
        )
    others = foreign_files(out, manifest)
    if others:
        shown = ", ".join(others[:10]) + (f" and {len(others) - 10} more" if len(others) > 10 else "")
        raise BadInput(
            f"{out} holds {len(others)} file(s) its manifest.json does not list ({shown}); --overwrite "
            "replaces only a dataset folder holding just its own files: move them away or choose another --out"
        )


_AT_FDCWD = -100
_RENAME_NOREPLACE = 1


def _renameat2():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        function = libc.renameat2  # glibc >= 2.28
    except (OSError, AttributeError):
        return None
    function.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    function.restype = ctypes.c_int
    return function


_RENAMEAT2 = _renameat2()


def rename_noreplace(src: PathLike, dst: PathLike) -> None:
    """Rename `src` to `dst`; FileExistsError when `dst` exists (a file, a link or a folder,
    empty or not): never replaces it.

    On Linux this is renameat2(RENAME_NOREPLACE), atomic. Where that call is missing (another
    libc or system) or the file system does not support the flag, the fallback checks that `dst`
    does not exist and then calls os.rename: os.rename of a folder onto a non-empty folder fails
    (ENOTEMPTY) and is reported as FileExistsError too; only an empty folder (or a file) created
    at `dst` in the instant between the check and the rename could be replaced."""
    src_b, dst_b = os.fsencode(src), os.fsencode(dst)
    if _RENAMEAT2 is not None:
        if _RENAMEAT2(_AT_FDCWD, src_b, _AT_FDCWD, dst_b, _RENAME_NOREPLACE) == 0:
            return
        code = ctypes.get_errno()
        if code not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            if code == errno.EEXIST:
                raise FileExistsError(code, os.strerror(code), os.fsdecode(dst))
            raise OSError(code, os.strerror(code), os.fsdecode(src), None, os.fsdecode(dst))
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), os.fsdecode(dst))
    try:
        os.rename(src, dst)
    except OSError as exc:
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.EISDIR, errno.ENOTDIR) and os.path.lexists(dst):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), os.fsdecode(dst)) from exc
        raise


def with_sidecars(paths: Iterable[PathLike | None]) -> list[Path]:
    """Each file of `paths` and the run sidecar beside it (`<file>.run.json`: what predict and
    judge write and score reads), for the inputs of `check_output`."""
    from moral_bench.results import sidecar_path

    return [q for p in _given(paths) for q in (Path(p), sidecar_path(p))]


def check_outputs(
    outputs: dict[str, PathLike | None],
    *,
    inputs: Iterable[PathLike | None] | None = (),
    datasets: Iterable[PathLike | None] | None = (),
) -> None:
    """check_output of every output of one command (option -> path; None: not given), each also
    against the others: two outputs never share one file."""
    for option, path in outputs.items():
        if path is not None:
            others = {o: p for o, p in outputs.items() if o != option}
            check_output(path, option, inputs=inputs, datasets=datasets, others=others)
