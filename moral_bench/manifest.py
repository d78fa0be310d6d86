"""The dataset manifest (manifest.json of a dataset folder, schemas/manifest.schema.json): its one reader.

`Manifest` is the typed record `moral-bench build` writes; every reader opens the file through
`read_manifest`, which hashes the very bytes it parsed, so results are stamped with the hash of
what was read.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec

from moral_bench.errors import DatasetError
from moral_bench.jsonlimits import MAX_DEPTH, PARSE_ERRORS, parse_problem, too_deep
from moral_bench.results import schema_problem
from moral_bench.spec import MANIFEST_FILE

MANIFEST_SCHEMA_FILE = "manifest.schema.json"  # in schemas/


class ManifestTeacher(msgspec.Struct, omit_defaults=True):
    """The teacher: its name, its public options (no credentials) and, for an endpoint teacher
    only, which endpoint served how many requests (URL -> requests/served/failures)."""

    name: str
    options: dict
    endpoints: dict | None = None


class ManifestTemporal(msgspec.Struct):
    """The temporal config of a --temporal build (SPEC section 14): its name, K (images per record)
    and their nominal times in seconds before t, the outcome horizon, per split the record
    keyframes, and per split the agreement of section 3's rule with the MAINTAIN outcome over
    them (moral_bench.temporal.rule_outcome_agreement)."""

    config: str
    k: int
    offsets_s: list[float]
    outcome_horizon_s: float
    keyframes: dict[str, int]
    agreement: dict[str, dict]


class Manifest(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A build manifest (schemas/manifest.schema.json), fields in the order they are written.

    splits / frame_ids: split -> sample tokens / frame ids in frames-shard order; scenes: scene ->
    split; rows: config -> split -> rows; eval_per_type: {"requested": --eval-per-type or None,
    split: stage2.EvalSplitSummary.as_dict()}; rejections: {"rejected", "file"}; bev_sha256:
    frame id -> digest; skipped_frames: worker.BadFrame.as_dict() of each frame --skip-bad-frames
    dropped; files: path -> {"sha256", "bytes"}; variants: the variant configs (builders/variants.py),
    written only when the build made some; temporal: the stage2-temporal config (ManifestTemporal),
    written only by a --temporal build."""

    schema: str  # spec.MANIFEST_SCHEMA
    dataset_version: str
    package_version: str
    source: str
    source_version: str
    spec_version: str
    renderer_version: str
    png_encoder: dict
    schema_version: str
    rubric_version: str
    seed: int
    teacher: ManifestTeacher
    frames_requested: int
    candidates: int
    configs: list[str]
    default_config: str
    splits: dict[str, list[str]]
    frame_ids: dict[str, list[str]]
    scenes: dict[str, str]
    rows: dict[str, dict[str, int]]
    action_mix: str
    eval_per_type: dict
    rejections: dict
    bev_sha256: dict[str, str]
    skipped_frames: list[dict]
    files: dict[str, dict]
    variants: dict | None = None
    temporal: ManifestTemporal | None = None  # --temporal builds only (K pinned)


@dataclass(frozen=True)
class ManifestFile:
    """A parsed manifest: `data` is the JSON object, `sha256` the hash of the file's bytes."""

    path: Path
    data: dict
    sha256: str

    @property
    def built(self) -> bool:
        """Written by `moral-bench build` (has "schema"), not a hand-made fixture."""
        return "schema" in self.data

    @property
    def record(self) -> Manifest:
        """The typed record of a build manifest (DatasetError for a hand-made one)."""
        if not self.built:
            raise DatasetError(f'{self.path}: not written by `moral-bench build` (no "schema")')
        try:
            return msgspec.convert(self.data, Manifest)
        except msgspec.ValidationError as exc:
            raise DatasetError(f"{self.path}: {exc}; rebuild the dataset folder") from None


def manifest_problem(data: object, require: Sequence[str] = ()) -> str | None:
    """The first way `data` breaks schemas/manifest.schema.json (naming the field), or a field of
    `require` that is absent; None when it is a valid manifest."""
    if not isinstance(data, dict):
        return f"expected a JSON object, got {type(data).__name__}"
    missing = [name for name in require if name not in data]
    if missing:
        return f'field "{missing[0]}": a required property is missing'
    return schema_problem(data, MANIFEST_SCHEMA_FILE)


def read_manifest(folder: str | Path, require: Sequence[str] = (), validate: bool = True) -> ManifestFile:
    """Read and validate `folder`/manifest.json: the only reader of the format.

    A build manifest (with "schema") must have every field the schema requires; a hand-made
    one (test fixtures) only the fields of `require` (verify passes ("files",)); whatever
    fields either has must have their schema types. DatasetError (BadInput, exit 2) naming the
    folder or the file and the field when the folder or file is missing, unreadable or invalid.
    validate=False (`moral-bench verify`, which reports every inconsistency itself) only parses."""
    folder = Path(folder)
    path = folder / MANIFEST_FILE
    if not folder.is_dir():
        raise DatasetError(
            f"{folder}: not a dataset folder (no such directory); build one with `moral-bench build`"
        )
    try:
        raw = path.read_bytes()
        if too_deep(raw):
            raise DatasetError(
                f"{path}: unreadable manifest (nested more than {MAX_DEPTH} levels deep); rebuild the dataset folder"
            )
        data = json.loads(raw)
    except FileNotFoundError as exc:
        raise DatasetError(
            f"{folder}: no {MANIFEST_FILE}; is this a dataset folder written by `moral-bench build`?"
        ) from exc
    except OSError as exc:
        raise DatasetError(f"{path}: unreadable manifest ({exc}); rebuild the dataset folder") from exc
    except PARSE_ERRORS as exc:
        raise DatasetError(
            f"{path}: unreadable manifest ({parse_problem(exc)}); rebuild the dataset folder"
        ) from exc
    problem = manifest_problem(data, require) if validate else None
    if problem is not None:
        raise DatasetError(f"{path}: {problem}; rebuild the dataset folder with `moral-bench build`")
    return ManifestFile(path=path, data=data, sha256=hashlib.sha256(raw).hexdigest())
