"""On-disk cache of teacher responses, so an interrupted build resumes without re-asking.

One JSON file per response under `<dir>/<key[:2]>/<key>.json`, key = SHA-256 of the model
name and the full request payload (messages with their images, sampling options). Files are
written atomically (temporary file + os.replace), so a killed run never leaves a torn entry.
An entry that does not read back as a JSON object (a damaged disk, a hand edit) is a miss, with
a warning naming the file; the fresh answer then replaces it. A cache path that is not a folder
raises BadInput naming it and how to reset it.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

from moral_bench.errors import BadInput


def request_key(model: str, payload: dict) -> str:
    """SHA-256 hex of the canonical JSON of {model, payload}."""
    canonical = json.dumps({"model": model, "payload": payload}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


class ResponseCache:
    """A directory of cached responses; `directory=None` disables caching (every get misses)."""

    def __init__(self, directory: Path | str | None):
        self.directory = None if directory is None else Path(directory)
        if self.directory is not None and self.directory.exists() and not self.directory.is_dir():
            raise BadInput(
                f"{self.directory}: the teacher cache must be a folder, this is a file; "
                "remove it or name another cache folder (the cache only saves requests)"
            )

    def _path(self, key: str) -> Path:
        return self.directory / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict | None:
        """The cached response for `key`, or None. An unreadable entry counts as a miss (warned)."""
        if self.directory is None:
            return None
        path = self._path(key)
        try:
            value = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            value = exc
        if not isinstance(value, dict):
            print(
                f"warning: {path}: corrupt teacher cache entry ({value}); asking again and replacing it "
                f"(to reset the cache, delete {self.directory})",
                file=sys.stderr,
            )
            return None
        return value

    def put(self, key: str, value: dict) -> None:
        """Store a JSON-serialisable response atomically."""
        if self.directory is None:
            return
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(value, f, sort_keys=True)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def __len__(self) -> int:
        if self.directory is None or not self.directory.exists():
            return 0
        return sum(1 for _ in self.directory.glob("??/*.json"))
