"""The package of another commit beside the head's, for the benchmarks that run both in one run
(build.py, score.py): not a benchmark itself."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("schemas", "judges", "builders", "baselines", "leaderboard")
"""The package's source folders, which the installed package holds inside moral_bench/
(pyproject's package-dir)."""


def byte_compile(*folders: Path) -> None:
    """Write the .pyc files of `folders` (as `make install` does for the head's package): where
    PYTHONDONTWRITEBYTECODE is set, neither the head nor the reference then compiles its sources
    in every start-up."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", *map(str, folders)], check=True)


def reference_tree(work: Path, commit: str, paths: Sequence[str] = ()) -> Path:
    """The package laid out as installed (moral_bench/ with its subpackages inside), importable
    by running from that folder (cwd first on sys.path, before the editable install): all of
    COMMIT, or, with `paths`, HEAD with those repository paths as COMMIT has them. The head's
    folders and the tree are byte-compiled alike."""
    tree = work / f"reference-{commit}"
    shutil.rmtree(tree, ignore_errors=True)
    tree.mkdir(parents=True)
    base = "HEAD" if paths else commit
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", base, "moral_bench", *SUBPACKAGES],
        capture_output=True,
        check=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    for path in paths:
        old = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{commit}:{path}"], capture_output=True, check=True
        ).stdout
        (tree / path).write_bytes(old)
    for name in SUBPACKAGES:
        (tree / name).rename(tree / "moral_bench" / name)
    byte_compile(tree, *(ROOT / d for d in ("moral_bench", *SUBPACKAGES)))
    return tree
