"""The staging of a build's --out: the checks before anything is touched, the hidden sibling
folders a build works in, and the move of the finished folder into place.

The siblings are `.<out>.<kind>-<pid>-<random>` (partial, spill, index, old); `<pid>` names the
build that owns one, so one a killed build left is removed by the next build (`remove_stale`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from moral_bench import outputs
from moral_bench.errors import BadInput, DatasetError
from moral_bench.manifest import read_manifest
from moral_bench.spec import MANIFEST_SCHEMA

_STAGING_KINDS = ("partial", "spill", "old", "index")


def check_out(out: Path, dataroot: Path, overwrite: bool) -> None:
    """Refuse, before anything is touched, an --out that would destroy data: the dataroot, inside
    or around it, an existing one without --overwrite, with it one neither empty nor a dataset folder."""
    out_real, root_real = out.resolve(), dataroot.resolve()
    same, inside, around = out_real == root_real, root_real in out_real.parents, out_real in root_real.parents
    if same or inside or around:
        how = "is the dataroot" if same else "is inside the dataroot" if inside else "contains the dataroot"
        raise BadInput(
            f"--out {out} {how} {dataroot}; a build never writes into or over its source: "
            "choose an --out outside the dataroot"
        )
    if not out.exists():
        return
    if not overwrite:
        raise BadInput(f"{out} already exists; choose another --out or pass --overwrite to replace it")
    if not out.is_dir():
        raise BadInput(f"{out} exists and is not a folder; remove it or choose another --out")
    if any(out.iterdir()) and not _is_dataset_folder(out):
        raise BadInput(
            f"{out} is not a moral-bench dataset folder (no manifest.json written by `moral-bench build`) "
            "and not empty; --overwrite replaces only a dataset folder: choose another --out or empty it"
        )
    # with --overwrite: a dataset folder holding only the files its manifest lists
    outputs.check_replaceable(out)


def _is_dataset_folder(path: Path) -> bool:
    try:
        data = read_manifest(path, validate=False).data
        return isinstance(data, dict) and data.get("schema") == MANIFEST_SCHEMA
    except DatasetError:
        return False


def prepare_out(out: Path) -> None:
    """Create --out's parent and remove stale staging folders of earlier killed builds."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"cannot create {out.parent} for --out ({exc.strerror or exc})") from exc
    if not os.access(out.parent, os.W_OK | os.X_OK):
        raise BadInput(f"{out.parent} is not writable; choose an --out in a writable folder")
    remove_stale(out)


def _staging_dir(out: Path, kind: str, made: list[Path] | None = None) -> Path:
    """A new hidden sibling `.<out>.<kind>-<pid>-<random>` of --out (mode 0700), appended to `made`
    before it exists, so whoever removes `made` on an interrupt never misses it."""
    made = [] if made is None else made
    while True:
        path = out.parent / f".{out.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"
        made.append(path)
        try:
            path.mkdir(mode=0o700)
            return path
        except FileExistsError:
            made.pop()
        except OSError as exc:
            made.pop()
            raise BadInput(
                f"cannot write in {out.parent} ({exc.strerror or exc}); choose another --out"
            ) from exc


@contextlib.contextmanager
def staged(out: Path) -> Iterator[tuple[Path, Path]]:
    """(partial, spill): the build's two hidden siblings of --out, removed when the block ends
    however it ends (Ctrl-C included; the partial folder is gone already once published). Both
    are created inside the cleanup's reach, so no interrupt leaves one behind. An OSError of the
    machine (a full disk, a read-only folder) becomes BadInput naming the file."""
    made: list[Path] = []
    try:
        partial = _staging_dir(out, "partial", made)
        yield partial, _staging_dir(out, "spill", made)
    except OSError as exc:
        raise_write_error(exc, out)
        raise
    finally:
        for path in made:
            shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def scratch(out: Path, kind: str) -> Iterator[Path]:
    """A hidden sibling `.<out>.<kind>-<pid>-<random>` of --out for the build's own use,
    removed when the block ends however it ends (a killed build's: by the next build)."""
    made: list[Path] = []
    try:
        yield _staging_dir(out, kind, made)
    finally:
        for path in made:
            shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(out: Path) -> None:
    """Remove the staging folders a killed build of the same --out left (SIGKILL runs no
    cleanup); a folder whose owning build is still running is kept."""
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(?:{'|'.join(_STAGING_KINDS)})-(?:(\d+)-)?")
    for path in out.parent.iterdir():
        match = pattern.match(path.name)
        if not match or not path.is_dir():
            continue
        pid = int(match.group(1)) if match.group(1) else None
        if pid is not None and pid != os.getpid() and _alive(pid):
            continue
        shutil.rmtree(path, ignore_errors=True)


_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


def raise_write_error(exc: OSError, out: Path) -> None:
    """BadInput naming the file for an OSError of the machine, not of the code: a full disk, a
    quota, a read-only or forbidden folder (pyarrow's errors carry no errno, only the text)."""
    if exc.errno in _WRITE_ERRNOS or "No space left on device" in str(exc):
        where = exc.filename or out.parent
        raise BadInput(
            f"{where}: {exc.strerror or exc}; the build left nothing behind: free space or "
            f"choose another --out than {out}"
        ) from exc


def publish(staging: Path, out: Path, overwrite: bool = False, dataroot: Path | None = None) -> None:
    """Move the finished folder into place with a rename that never replaces what is there, after
    checking `out` again: a link made meanwhile into the dataroot, or a folder that appeared at
    `out` while the build ran (without `overwrite`), is refused and left untouched."""
    if dataroot is not None:
        outputs.check_output(out, "--out", dataroots=[dataroot], folder=True)
    appeared = (
        f"{out} appeared while this build ran (another build or another program made it); "
        "it was left as it is and this build was discarded: choose another --out"
    )
    if not os.path.lexists(out):
        try:
            outputs.rename_noreplace(staging, out)
        except FileExistsError as exc:
            raise BadInput(f"{appeared}, or pass --overwrite to replace a dataset folder") from exc
    elif not overwrite:
        raise BadInput(f"{appeared}, or pass --overwrite to replace a dataset folder")
    else:
        outputs.check_replaceable(out)
        trash = _staging_dir(out, "old")
        try:
            outputs.rename_noreplace(out, trash / out.name)
        except OSError:  # e.g. a read-only --out: the old folder stays, no trash is left
            shutil.rmtree(trash, ignore_errors=True)
            raise
        try:
            outputs.rename_noreplace(staging, out)
        except OSError as exc:
            try:
                outputs.rename_noreplace(trash / out.name, out)  # put the old dataset back
            except OSError:
                raise BadInput(
                    f"{appeared}; the dataset folder it replaced is kept at {trash / out.name}"
                ) from exc
            shutil.rmtree(trash, ignore_errors=True)
            if isinstance(exc, FileExistsError):
                raise BadInput(appeared) from exc
            raise
        shutil.rmtree(trash, ignore_errors=True)
    # mkdtemp creates 0700 folders; a dataset folder is meant to be shared like any other.
    os.chmod(out, 0o755)
