"""The dataset manifest (manifest.json of a dataset folder, schemas/manifest.schema.json): its one reader.

`moral-bench build` writes the manifest (builders/build.py); every reader opens it through
`read_manifest`: the dataset reader (moral_bench.dataset.open_dataset, hence score, predict,
judge and the viewer) and `moral-bench verify`. The manifest's SHA-256 is computed here, from
the very bytes that were parsed, so results are stamped with the hash of what was read.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from moral_bench.errors import DatasetError
from moral_bench.jsonlimits import MAX_DEPTH, PARSE_ERRORS, parse_problem, too_deep
from moral_bench.results import schema_problem
from moral_bench.spec import MANIFEST_FILE

"""The "schema" value of a manifest written by `moral-bench build`."""
MANIFEST_SCHEMA_FILE = "manifest.schema.json"


@dataclass(frozen=True)
class Manifest:
    """A parsed manifest: `data` is the JSON object, `sha256` the hash of the file's bytes."""

    path: Path
    data: dict
    sha256: str

    @property
    def built(self) -> bool:
        """Written by `moral-bench build` (has "schema"), not a hand-made fixture."""
        return "schema" in self.data


def manifest_problem(data: object, require: Sequence[str] = ()) -> str | None:
    """The first way `data` breaks schemas/manifest.schema.json (naming the field), or a field of
    `require` that is absent; None when it is a valid manifest."""
    if not isinstance(data, dict):
        return f"expected a JSON object, got {type(data).__name__}"
    missing = [name for name in require if name not in data]
    if missing:
        return f'field "{missing[0]}": a required property is missing'
    return schema_problem(data, MANIFEST_SCHEMA_FILE)


def read_manifest(folder: str | Path, require: Sequence[str] = ()) -> Manifest:
    """Read and validate `folder`/manifest.json: the only reader of the format.

    A build manifest (with "schema") must have every field the schema requires; a hand-made
    one (test fixtures) only the fields of `require` (verify passes ("files",)); whatever
    fields either has must have their schema types. DatasetError (BadInput, exit 2) naming the
    folder or the file and the field when the folder or file is missing, unreadable or invalid."""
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
    problem = manifest_problem(data, require)
    if problem is not None:
        raise DatasetError(f"{path}: {problem}; rebuild the dataset folder with `moral-bench build`")
    return Manifest(path=path, data=data, sha256=hashlib.sha256(raw).hexdigest())
