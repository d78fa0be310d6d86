"""Integrity of a dataset folder: the shards a reader opens against the manifest, and the manifest
against itself; and (`atomic_write`) of the files the commands write.

`check_shards` runs where the readers find their shards (`DatasetFolder.shards`): every shard that
any reader opens is hashed once and compared with the SHA-256 that manifest.json records for it,
so results are never stamped with the hash of a manifest they were not computed on. A shard
already checked in this process (same manifest, path, size and modification time) is not hashed
again. `manifest_problems` checks a manifest's own consistency for `moral-bench verify`."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import stat
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from moral_bench.errors import BadInput, DatasetError
from moral_bench.spec import DATASET_CONFIGS, MANIFEST_FILE, MANIFEST_SCHEMA, SPLITS

_CHUNK = 1 << 20
_SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)(?:-[0-9A-Za-z.-]+)?(?:\+[0-9A-Za-z.-]+)?$")
_VERSION_FIELDS = ("package_version", "spec_version", "renderer_version", "schema_version", "rubric_version")
_VERIFIED: set[tuple[str, str, int, int]] = set()
# OSErrors of the machine, not of the code: reported as bad input naming the file
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read once at import: os.umask can only be read by setting it


def write_error(path: str | Path, exc: OSError, *own: str) -> BadInput:
    """BadInput naming `path` (and the file the system named, when it is another than `path`
    and the temporary files `own`) for an OSError of a write or a mkdir: a full disk, a quota,
    a read-only or forbidden folder, a missing folder."""
    where = Path(path)
    named = os.fsdecode(exc.filename) if exc.filename is not None else None
    about = f" ({named})" if named and named not in (str(where), *own) else ""
    hint = "free space" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "check the folder"
    return BadInput(
        f"{where}: {exc.strerror or exc}{about}; nothing was written ({hint} or choose another path)"
    )


@contextmanager
def atomic_write(path: str | Path) -> Iterator[IO[str]]:
    """A UTF-8 text handle (\\n newlines) on a new temporary file beside `path` (a unique name,
    tempfile.mkstemp, so concurrent writers of one path never share it), renamed over `path` when
    the block ends and deleted when it raises (a full disk, Ctrl-C): readers never see a partial
    file, an existing `path` stays as it was, and nothing is left behind. The file gets the mode a
    plain open would give (0666 less the umask).

    Every OSError of the write itself (creating, writing, closing, renaming the file) raises
    BadInput naming `path`; a failing cleanup never hides the error that caused it. An OSError
    of the caller's block that names another file (a read) passes through unchanged."""
    path = Path(path)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise write_error(path, exc) from exc
    tmp = Path(name)
    try:
        with open(fd, "w", encoding="utf-8", newline="\n") as handle:
            yield handle
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and (
            exc.filename is None
            or os.fsdecode(exc.filename) in (name, str(path))
            or exc.errno in _WRITE_ERRNOS
        ):
            raise write_error(path, exc, name) from exc
        raise


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def shard_stat(root: Path, shard: Path) -> os.stat_result:
    """The stat of a shard that is safe to open: a regular file (a FIFO would block its reader
    forever, a device such as /dev/zero would hash forever), reached without a link that leads
    out of the dataset folder. DatasetError naming the shard otherwise."""
    try:
        st = os.lstat(shard)
        if stat.S_ISLNK(st.st_mode):
            target = Path(os.path.realpath(shard))
            if Path(os.path.realpath(root)) not in target.parents:
                raise DatasetError(
                    f"{shard}: a symbolic link to {target}, outside the dataset folder; a shard must be a "
                    "file of the folder (restore it, or rebuild or re-download the folder)"
                )
            st = os.stat(shard)
    except OSError as exc:
        raise DatasetError(f"{shard}: cannot read the shard ({exc.strerror or exc})") from exc
    if not stat.S_ISREG(st.st_mode):
        kind = (
            "a named pipe (FIFO)"
            if stat.S_ISFIFO(st.st_mode)
            else "a device"
            if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "a folder"
            if stat.S_ISDIR(st.st_mode)
            else "not a regular file"
        )
        raise DatasetError(
            f"{shard}: {kind}, not a regular file; a shard must be a parquet file of the folder "
            "(restore it, or rebuild or re-download the folder)"
        )
    return st


def check_shards(root: str | Path, manifest: Mapping, manifest_sha256: str, shards: Sequence[Path]) -> None:
    """Refuse (DatasetError, exit 2) a shard that is not a regular file of the folder
    (shard_stat), whose size or bytes differ from the manifest's size and SHA-256 (the size is
    compared first, so a replaced shard is refused without reading it), or that the manifest
    does not list. Hand-made manifests without "schema" and "files" hold no hashes: their
    shards are only checked to be regular files."""
    root = Path(root)
    stats = [shard_stat(root, shard) for shard in shards]
    files = manifest.get("files")
    if files is None and "schema" not in manifest:
        return
    if not isinstance(files, Mapping):
        raise DatasetError(
            f'{root / MANIFEST_FILE}: "files" (the SHA-256 of every file) is missing or malformed; '
            "rebuild or re-download the dataset folder"
        )
    for shard, st in zip(shards, stats, strict=True):
        key = (manifest_sha256, str(shard), st.st_size, st.st_mtime_ns)
        if key in _VERIFIED:
            continue
        rel = shard.relative_to(root).as_posix()
        entry = files.get(rel)
        if not isinstance(entry, Mapping) or not isinstance(entry.get("sha256"), str):
            raise DatasetError(
                f"{shard}: not listed in {root / MANIFEST_FILE}; a shard the build did not write "
                f"(run `moral-bench verify {root}`; remove it or rebuild the folder)"
            )
        size = entry.get("bytes")
        if isinstance(size, int) and not isinstance(size, bool) and size != st.st_size:
            raise DatasetError(
                f"{shard}: {st.st_size} bytes differ from the {size} bytes in {MANIFEST_FILE}: the shard changed after the build "
                f"(run `moral-bench verify {root}`; rebuild or re-download the folder)"
            )
        actual = sha256_file(shard)
        if actual != entry["sha256"]:
            raise DatasetError(
                f"{shard}: SHA-256 {actual[:16]}... differs from {entry['sha256'][:16]}... in {MANIFEST_FILE}: "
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
    if not isinstance(splits, Mapping) or set(splits) != set(SPLITS):
        problems.append(f'"splits" must map {", ".join(SPLITS)} to sample tokens')
        return problems
    if not isinstance(frame_ids, Mapping) or set(frame_ids) != set(SPLITS):
        problems.append(f'"frame_ids" must map {", ".join(SPLITS)} to frame ids')
        return problems
    if not isinstance(rows, Mapping) or not all(isinstance(rows.get(c), Mapping) for c in DATASET_CONFIGS):
        problems.append(f'"rows" must map {", ".join(DATASET_CONFIGS)} to row counts per split')
        return problems
    seen: dict[str, str] = {}
    for split in SPLITS:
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
    all_ids = [f for split in SPLITS for f in frame_ids[split]]
    bev = manifest.get("bev_sha256")
    if not isinstance(bev, Mapping) or set(bev) != set(all_ids):
        problems.append('"bev_sha256" must hold one hash per frame id of "frame_ids"')
    for config in DATASET_CONFIGS:
        for split in SPLITS:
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


# --- truth columns --------------------------------------------------------------------------------

_TEXT = ("id", "frame_id", "truth_action", "truth_action_factual", "truth_object_id", "truth_closer")
_NULLABLE_TEXT = ("truth_action", "truth_action_factual", "truth_object_id", "truth_closer")
"""Text truth columns that may hold no value at all in a shard (no compare record, no Q5/Q8):
an all-null column written without the builder's features has arrow type null."""
_LABELS = ("record_type", "question_type")  # ClassLabel: integer codes, or their names
_ZONE_LISTS = ("query_zones", "truth_ranking")
_NUMBERS = ("truth_closing_speed_mps", "truth_ttc_s")  # null allowed (no value / infinite TTC)
_ZONE_TEXT = ("zone", "class", "band", "wedge")


def _truth_type_problem(name: str, kind) -> str | None:
    """What is wrong with the arrow type of a truth column, or None."""
    import pyarrow as pa

    t = pa.types
    text = t.is_string(kind) or t.is_large_string(kind)
    if name in _TEXT and not (text or (name in _NULLABLE_TEXT and t.is_null(kind))):
        return "a string column"
    if name in _LABELS and not (text or t.is_integer(kind)):
        return "a class label column (integer codes or strings)"
    if name in _ZONE_LISTS and not (
        t.is_list(kind) and (t.is_string(kind.value_type) or t.is_null(kind.value_type))
    ):
        return "a list of zone names (list<string>)"
    if name in _NUMBERS and not (t.is_floating(kind) or t.is_integer(kind) or t.is_null(kind)):
        return "a number column (float64, null where there is no value)"
    if name == "truth_zones":
        item = kind.value_type if t.is_list(kind) else None
        fields = {f.name: f.type for f in item} if item is not None and t.is_struct(item) else {}
        zone_text = all(f in fields and (t.is_string(fields[f]) or t.is_null(fields[f])) for f in _ZONE_TEXT)
        distance = fields.get("distance_m")
        if not (zone_text and distance is not None and (t.is_floating(distance) or t.is_null(distance))):
            return "a list of zone structs (zone, class, band, wedge: string; distance_m: float64)"
    return None


def _first_not_finite(array) -> int | None:
    """Row of the first NaN or infinite value of a numeric arrow array (nulls are fine), found with
    numpy: pyarrow.compute would cost every scoring a fifth of a second to import, more than the
    check itself."""
    import numpy as np
    import pyarrow as pa

    if not pa.types.is_floating(array.type) or len(array) == 0:
        return None
    validity, data = array.buffers()[:2]  # read in place: to_numpy of an array with nulls imports pandas
    dtype = np.dtype(f"float{array.type.bit_width}")
    start = array.offset
    bad = ~np.isfinite(np.frombuffer(data, dtype=dtype)[start : start + len(array)])
    if bad.any() and array.null_count:  # a null slot holds any bits: only valid slots count
        bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
        bad &= bits[start : start + len(array)].astype(bool)
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None


def truth_problems(table) -> list[str]:
    """What is wrong with the truth columns present in an arrow table (one shard's read): each
    column of the wrong type, and the first NaN or infinite value of a numeric truth column or of
    a truth zone's distance_m (null is how the build writes "none" and an infinite TTC)."""
    problems = []
    for name in table.column_names:
        kind = table.schema.field(name).type
        expected = _truth_type_problem(name, kind)
        if expected is not None:
            problems.append(f"column {name!r} is {kind}, expected {expected}")
        elif name in _NUMBERS:
            column = table.column(name).combine_chunks()
            row = _first_not_finite(column)
            if row is not None:
                problems.append(f"column {name!r} row {row}: {column[row].as_py()} is not a finite number")
        elif name == "truth_zones" and table.num_rows:
            column = table.column(name).combine_chunks()
            zones = column.flatten()  # the zone structs of every row, in row order
            flat = _first_not_finite(zones.flatten()[zones.type.get_field_index("distance_m")])
            if flat is not None:
                offsets = [o - column.offsets[0].as_py() for o in column.offsets.to_pylist()]
                row = next(r for r in range(len(offsets) - 1) if offsets[r] <= flat < offsets[r + 1])
                problems.append(f"column 'truth_zones' row {row}: a distance_m that is not a finite number")
    return problems


def check_truth_columns(shard: Path, table) -> None:
    """DatasetError (exit 2) naming the shard and the column when the truth columns of a shard's
    table have the wrong type or hold NaN or infinity (truth_problems)."""
    problems = truth_problems(table)
    if problems:
        raise DatasetError(
            f"{shard}: {problems[0]}; the shard does not hold valid truth "
            f"(run `moral-bench verify {shard.parent.parent}`; rebuild or re-download the folder)"
        )
