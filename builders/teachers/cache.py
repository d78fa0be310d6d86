"""Teacher responses in the one response cache (moral_bench/cache.py), so an interrupted build
resumes without re-asking: one SQLite file in the cache folder, keyed by the SHA-256 of the model
and the full request payload, written by the build workers concurrently.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from moral_bench.cache import ResponseStore
from moral_bench.errors import BadInput

CACHE_FILE = "responses.sqlite"


def request_key(model: str, payload: dict) -> str:
    """SHA-256 hex of the canonical JSON of {model, payload}."""
    canonical = json.dumps({"model": model, "payload": payload}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


class ResponseCache:
    """The teacher's cache in `directory`; `directory=None` disables caching (every get misses)."""

    def __init__(self, directory: Path | str | None):
        self.directory = None if directory is None else Path(directory)
        self._store: ResponseStore | None = None
        if self.directory is None:
            return
        if self.directory.exists() and not self.directory.is_dir():
            raise BadInput(
                f"{self.directory}: the teacher cache must be a folder, this is a file; "
                "remove it or name another cache folder (the cache only saves requests)"
            )
        self._store = ResponseStore(
            self.directory / CACHE_FILE,
            what="teacher cache",
            reset=f"delete {self.directory} or name another cache folder: cached answers are only re-asked",
        )

    def get(self, key: str) -> dict | None:
        """The cached response for `key`, or None."""
        return None if self._store is None else self._store.get(key)

    def put(self, key: str, value: dict) -> None:
        """Store a JSON-serialisable response (the first writer of a key wins)."""
        if self._store is not None:
            self._store.put(key, value)

    def __len__(self) -> int:
        return 0 if self._store is None else len(self._store)
