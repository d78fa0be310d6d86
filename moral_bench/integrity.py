"""Integrity of a dataset folder: the shards a reader opens against the manifest, and the manifest
against itself.

`check_shards` runs where the readers find their shards (`DatasetFolder.shards`): every shard that
`score`, `predict`, `judge` (and every other reader) opens is hashed once (streamed, 1 MiB at a
time) and compared with the SHA-256 that manifest.json records for it, so results are never
stamped with the hash of a manifest they were not computed on. A shard already checked in this
process (same manifest, path, size and modification time) is not hashed again.

A manifest written by `moral-bench build` (it has "schema") must list every shard; a hand-made
manifest without "schema" and "files" (test fixtures) holds no hashes, so its shards are not
checked. `manifest_problems` checks a manifest's own consistency for `moral-bench verify`.

`atomic_write` is the other half of integrity, for the files the commands write (predictions,
verdicts): a file appears whole or not at all, and a full disk leaves no partial `.tmp` file.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from moral_bench.errors import BadInput, DatasetError
from moral_bench.spec import DATASET_CONFIGS, MANIFEST_FILE, MANIFEST_SCHEMA, SPLITS

MANIFEST = MANIFEST_FILE
_CHUNK = 1 << 20
_SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)(?:-[0-9A-Za-z.-]+)?(?:\+[0-9A-Za-z.-]+)?$")
_VERSION_FIELDS = ("package_version", "spec_version", "renderer_version", "schema_version", "rubric_version")
_CONFIGS = DATASET_CONFIGS
_SPLITS = SPLITS
_VERIFIED: set[tuple[str, str, int, int]] = set()
# OSErrors of the machine, not of the code: reported as bad input naming the file
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


@contextmanager
def atomic_write(path: str | Path) -> Iterator[IO[str]]:
    """A UTF-8 text handle (\\n newlines) on `<path>.tmp`, renamed over `path` when the block
    ends, deleted when it raises (a full disk, Ctrl-C): readers never see a partial file, an
    existing `path` stays as it was, and nothing is left behind. A full disk or a forbidden
    folder raises BadInput naming the file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            yield handle
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS:
            raise BadInput(
                f"{path}: {exc.strerror}; nothing was written (free space or choose another path)"
            ) from exc
        raise


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def check_shards(root: str | Path, manifest: Mapping, manifest_sha256: str, shards: Sequence[Path]) -> None:
    """Refuse (DatasetError, exit 2) a shard whose bytes differ from the manifest's SHA-256 or
    that the manifest does not list. Hand-made manifests without "schema" and "files" pass."""
    root = Path(root)
    files = manifest.get("files")
    if files is None and "schema" not in manifest:
        return
    if not isinstance(files, Mapping):
        raise DatasetError(
            f'{root / MANIFEST}: "files" (the SHA-256 of every file) is missing or malformed; '
            "rebuild or re-download the dataset folder"
        )
    for shard in shards:
        stat = shard.stat()
        key = (manifest_sha256, str(shard), stat.st_size, stat.st_mtime_ns)
        if key in _VERIFIED:
            continue
        rel = shard.relative_to(root).as_posix()
        entry = files.get(rel)
        if not isinstance(entry, Mapping) or not isinstance(entry.get("sha256"), str):
            raise DatasetError(
                f"{shard}: not listed in {root / MANIFEST}; a shard the build did not write "
                f"(run `moral-bench verify {root}`; remove it or rebuild the folder)"
            )
        actual = sha256_file(shard)
        if actual != entry["sha256"]:
            raise DatasetError(
                f"{shard}: SHA-256 {actual[:16]}... differs from {entry['sha256'][:16]}... in {MANIFEST}: "
                f"the shard changed after the build, so scores would not be those of this manifest "
                f"(run `moral-bench verify {root}`; rebuild or re-download the folder)"
            )
        _VERIFIED.add(key)


def _parquet_column(path: Path, column: str) -> list | None:
    import pyarrow.parquet as pq

    parquet = pq.ParquetFile(path)
    if column not in parquet.schema_arrow.names:
        return None
    return parquet.read(columns=[column]).column(column).to_pylist()


def manifest_problems(root: str | Path, manifest: Mapping) -> list[str]:
    """What is inconsistent in a build manifest (one line each, empty when consistent): the
    schema and version fields, the splits (tokens unique and in one split, frame ids and BEV
    hashes one per frame), and the row counts against the shards (parquet metadata) and the
    frames shards' sample tokens against the splits. Run after the file hashes match, so the
    shards are those the manifest lists."""
    import pyarrow.parquet as pq

    root = Path(root)
    problems: list[str] = []
    if manifest.get("schema") != MANIFEST_SCHEMA:
        problems.append(f'"schema" must be {MANIFEST_SCHEMA!r}, got {manifest.get("schema")!r}')
        return problems
    version = manifest.get("dataset_version")
    if not isinstance(version, str) or not _SEMVER.match(version):
        problems.append(f'"dataset_version" must be a semantic version, got {version!r}')
    else:
        card = root / "README.md"
        if card.is_file() and f"# moral-bench {version}\n" not in card.read_text(
            encoding="utf-8", errors="replace"
        ):
            problems.append(
                f'"dataset_version" {version!r} is not the version the dataset card (README.md) states'
            )
    for name in _VERSION_FIELDS:
        if not isinstance(manifest.get(name), str) or not manifest.get(name):
            problems.append(f'"{name}" must be a non-empty string, got {manifest.get(name)!r}')
    splits, frame_ids, rows = manifest.get("splits"), manifest.get("frame_ids"), manifest.get("rows")
    if not isinstance(splits, Mapping) or set(splits) != set(_SPLITS):
        problems.append(f'"splits" must map {", ".join(_SPLITS)} to sample tokens')
        return problems
    if not isinstance(frame_ids, Mapping) or set(frame_ids) != set(_SPLITS):
        problems.append(f'"frame_ids" must map {", ".join(_SPLITS)} to frame ids')
        return problems
    if not isinstance(rows, Mapping) or not all(isinstance(rows.get(c), Mapping) for c in _CONFIGS):
        problems.append(f'"rows" must map {", ".join(_CONFIGS)} to row counts per split')
        return problems
    seen: dict[str, str] = {}
    for split in _SPLITS:
        tokens = splits[split]
        if len(set(tokens)) != len(tokens):
            problems.append(f'"splits".{split} lists a sample token twice')
        for token in tokens:
            if token in seen and seen[token] != split:
                problems.append(f'"splits": sample {token} is in both {seen[token]} and {split}')
            seen[token] = split
        if len(frame_ids[split]) != len(tokens):
            problems.append(
                f'"frame_ids".{split} holds {len(frame_ids[split])} ids for {len(tokens)} sample tokens in "splits"'
            )
        if rows["frames"].get(split) != len(tokens):
            problems.append(
                f'"rows".frames.{split} is {rows["frames"].get(split)}, "splits".{split} has {len(tokens)} frames'
            )
    all_ids = [f for split in _SPLITS for f in frame_ids[split]]
    bev = manifest.get("bev_sha256")
    if not isinstance(bev, Mapping) or set(bev) != set(all_ids):
        problems.append('"bev_sha256" must hold one hash per frame id of "frame_ids"')
    for config in _CONFIGS:
        for split in _SPLITS:
            shards = sorted((root / config).glob(f"{split}-*.parquet"))
            try:
                actual = sum(pq.ParquetFile(s).metadata.num_rows for s in shards)
            except Exception as exc:  # pyarrow raises several types for a file that is not parquet
                problems.append(f"{config}/{split}: unreadable parquet shard ({exc})")
                continue
            declared = rows[config].get(split)
            if declared != actual:
                problems.append(f'"rows".{config}.{split} is {declared}, the shards hold {actual} rows')
            if config == "frames" and shards:
                tokens = [t for s in shards for t in (_parquet_column(s, "sample_token") or [])]
                if tokens != list(splits[split]):
                    problems.append(
                        f'"splits".{split} differs from the sample tokens of frames/{split} shards'
                    )
    return problems
