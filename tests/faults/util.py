"""Helpers of the fault suite: tree digests (nothing lost), the first keyframe's sensor files,
and running the CLI in-process with its exit code and stderr."""

from __future__ import annotations

import hashlib
from pathlib import Path

from moral_bench.cli import main

SOME_FRAMES = 6  # the session dataset: small, selected from more (scoring pass runs)


def digest(root: Path) -> dict[str, str]:
    """{relative path: sha256} of every file under root."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def first_keyframe_file(dataroot: Path, channel: str) -> Path:
    """The sensor file of `channel` of the first keyframe (scene-0001, first timestamp): the one
    a build reads first, so a build that fails on it fails at once. Synthetic file names sort as
    <scene>__<channel>__<timestamp>."""
    return sorted((dataroot / "samples" / channel).iterdir())[0]


def sample_token_of(dataroot: Path, version: str, path: Path) -> str:
    import json

    rows = json.loads((dataroot / version / "sample_data.json").read_text())
    rel = path.relative_to(dataroot).as_posix()
    return next(r["sample_token"] for r in rows if r["filename"] == rel)


def stage2_split(dataset: Path) -> str:
    """The first split of a built dataset folder that holds stage-2 records (test, validation, train)."""
    import json

    rows = json.loads((dataset / "manifest.json").read_text())["rows"]["stage2"]
    return next(s for s in ("test", "validation", "train") if rows[s])


def cli(capsys, *args: str) -> tuple[int, str]:
    """(exit code, stderr) of `moral-bench ARGS` run in this process."""
    capsys.readouterr()
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def leftovers(parent: Path) -> list[str]:
    """Hidden build folders (staging, spill, trash) and temporary files under `parent`."""
    return sorted(
        p.relative_to(parent).as_posix()
        for p in parent.rglob("*")
        if p.name.startswith(".") or ".tmp" in p.name or p.name.endswith(".partial")
    )
