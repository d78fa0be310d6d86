"""Verify a dataset folder against its manifest: every file re-hashed (SHA-256), and the
manifest checked against itself.

A folder verifies when its files (manifest.json, `.git/`, `.gitattributes` and `.cache/`
aside, so a hub clone verifies) are exactly the manifest's `files` with their hashes, and, for
a build manifest (with "schema"), the manifest agrees with the shards
(`integrity.manifest_problems`) and every shard's schema and truth columns with the features
(`shard_problems`): an edited manifest or a rehashed broken shard does not verify. A listed
path that is not a regular file of the folder counts as changed without being opened.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from moral_bench import manifest as manifest_file
from moral_bench.errors import DatasetError
from moral_bench.integrity import manifest_problems, sha256_file, shard_stat, truth_problems
from moral_bench.spec import MANIFEST_FILE

_IGNORED_DIRS = (".git", ".cache")
_IGNORED_FILES = (".gitattributes",)


def folder_files(root: Path) -> list[str]:
    """Dataset files under `root` as sorted folder-relative POSIX paths, manifest.json excluded."""
    out = []
    for path in root.rglob("*"):
        rel = path.relative_to(root)
        if rel.parts[0] in _IGNORED_DIRS or path.is_dir():
            continue
        name = rel.as_posix()
        if name == MANIFEST_FILE or name in _IGNORED_FILES:
            continue
        out.append(name)
    return sorted(out)


def file_entries(root: Path) -> dict[str, dict]:
    """{path: {"sha256", "bytes"}} of every dataset file, sorted by path (the manifest's `files`)."""
    return {
        name: {"sha256": sha256_file(root / name), "bytes": (root / name).stat().st_size}
        for name in folder_files(root)
    }


def read_manifest(root: Path) -> dict:
    """The parsed manifest.json of a dataset folder (`moral_bench.manifest.read_manifest`, not
    validated: verify names each inconsistency itself); DatasetError when absent, malformed or
    without its "files"."""
    manifest = manifest_file.read_manifest(root, validate=False).data
    path = Path(root) / MANIFEST_FILE
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in files.values()
    ):
        raise DatasetError(
            f'{path}: "files" must map each path to {{"sha256": ..., "bytes": ...}}; rebuild the folder'
        )
    return manifest


@dataclass(frozen=True)
class VerifyReport:
    """Outcome of `verify_folder`: paths are folder-relative, sorted."""

    root: Path
    dataset_version: str | None
    checked: int
    missing: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    # problems of manifest.json itself; None = not checked (a hand-made manifest without "schema")
    inconsistent: list[str] | None = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.extra or self.changed or self.inconsistent)

    def describe(self) -> str:
        """One line when ok; otherwise one line per problem file or manifest field."""
        if self.ok:
            line = (
                f"ok: {self.checked} files match {self.root / MANIFEST_FILE} (dataset {self.dataset_version})"
            )
            if self.inconsistent is None:
                line += '; manifest consistency not checked (no "schema": not written by moral-bench build)'
            return line
        lines = [f"{self.root}: does not match its {MANIFEST_FILE}"]
        lines += [f"  missing: {p}" for p in self.missing]
        lines += [f"  extra:   {p}" for p in self.extra]
        lines += [f"  changed: {p}" for p in self.changed]
        lines += [f"  {MANIFEST_FILE}: {p}" for p in self.inconsistent or ()]
        lines.append("  rebuild the folder (moral-bench build --overwrite) or restore the files")
        return "\n".join(lines)


def _matches(root: Path, path: Path, entry: dict) -> bool:
    # Not a regular file of the folder (a FIFO blocks, /dev/zero never ends): changed, unopened.
    # A size mismatch settles it without reading the file; otherwise the hash decides.
    try:
        size = shard_stat(root, path).st_size
    except DatasetError:
        return False
    if "bytes" in entry and size != entry["bytes"]:
        return False
    return sha256_file(path) == entry["sha256"]


def shard_problems(root: Path, manifest: dict) -> list[str]:
    """Each parquet shard of the manifest's configs (variants included) against the dataset's
    features: a missing, extra or retyped column, then its truth columns' types and values
    (integrity.truth_problems). One line per problem, naming the shard."""
    import pyarrow.parquet as pq

    from moral_bench.builders.folder import FEATURES, features_of
    from moral_bench.dataset import TRUTH_COLUMNS, base_config

    configs = [*(manifest.get("configs") or []), *((manifest.get("variants") or {}).get("configs") or [])]
    problems = []
    for config in dict.fromkeys(configs):
        if base_config(config) not in FEATURES:
            continue
        # a --temporal build (a `temporal` block) gives its stage2 rows truth_outcome
        features = features_of(config, manifest.get("temporal") is not None)
        expected = features.arrow_schema
        for shard in sorted((root / config).glob("*.parquet")):
            rel = shard.relative_to(root).as_posix()
            try:
                schema = pq.read_schema(shard)
            except Exception as exc:  # pyarrow raises several types for a file that is not parquet
                problems.append(f"{rel}: unreadable parquet shard ({exc})")
                continue
            wrong = [
                f"column {f.name!r} is {schema.field(f.name).type}, the features say {f.type}"
                if f.name in schema.names
                else f"column {f.name!r} is missing"
                for f in expected
                if f.name not in schema.names or not schema.field(f.name).type.equals(f.type)
            ]
            wrong += [
                f"column {name!r} is not in the features"
                for name in schema.names
                if name not in expected.names
            ]
            truth = [
                c for c in (*TRUTH_COLUMNS.get(base_config(config), ()), "truth_zones") if c in schema.names
            ]
            if not wrong and truth:
                wrong = truth_problems(pq.read_table(shard, columns=list(dict.fromkeys(truth))))
            problems += [f"{rel}: {w}" for w in wrong]
    return problems


def verify_folder(root: str | Path) -> VerifyReport:
    """Re-hash every file of a dataset folder against its manifest (reads every byte once)."""
    root = Path(root)
    manifest = read_manifest(root)
    expected: dict[str, dict] = manifest["files"]
    present = set(folder_files(root))
    missing = sorted(set(expected) - present)
    extra = sorted(present - set(expected))
    changed = sorted(
        name for name in set(expected) & present if not _matches(root, root / name, expected[name])
    )
    inconsistent: list[str] | None = None
    if "schema" in manifest:
        # only over files that match: a changed shard is already reported, and reading it could fail
        inconsistent = (
            []
            if (missing or extra or changed)
            else manifest_problems(root, manifest) + shard_problems(root, manifest)
        )
    return VerifyReport(
        root=root,
        dataset_version=manifest.get("dataset_version"),
        checked=len(expected),
        missing=missing,
        extra=extra,
        changed=changed,
        inconsistent=inconsistent,
    )


def require_verified(root: str | Path) -> dict:
    """The manifest of a folder that verifies; DatasetError listing the problems otherwise."""
    report = verify_folder(root)
    if not report.ok:
        raise DatasetError(report.describe())
    return read_manifest(Path(root))
