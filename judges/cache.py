"""Verdict cache: SQLite in WAL mode, keyed by content (SPEC section 11).

key = sha256 of the UTF-8 bytes of the four parts (judge model id, rubric version, record id,
candidate output), each written as `<length in characters>:<text>`, so no two different tuples
share an encoding. Only successful verdicts are
stored; judge errors never are. Safe with concurrent writers: each thread has its own
connection, WAL lets readers run beside one writer, busy_timeout makes writers from other
threads or processes wait for the lock instead of failing, and INSERT OR IGNORE makes two
writers of the same key harmless (same key = same content).

A file that is not an SQLite database, or whose pages are corrupt, raises CorruptCache (exit 2)
naming the file and how to reset it: the cache only saves requests, so deleting it loses nothing
but time.
"""

from __future__ import annotations

import hashlib
import sqlite3
import threading
import time
from collections.abc import Iterable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from moral_bench.errors import BadInput

_SCHEMA = """
CREATE TABLE IF NOT EXISTS verdicts (
    key TEXT PRIMARY KEY,
    record_id TEXT NOT NULL,
    judge_model TEXT NOT NULL,
    rubric_version TEXT NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 1 AND 5),
    rationale TEXT NOT NULL,
    reasoning TEXT,
    created REAL NOT NULL
)
"""
_BUSY_TIMEOUT_MS = 60_000
_LOOKUP_CHUNK = 500  # stays under SQLite's bound-parameter limit


def cache_key(judge_model: str, rubric_version: str, record_id: str, candidate: str) -> str:
    """sha256 hex of the verdict's content identity."""
    payload = "".join(f"{len(part)}:{part}" for part in (judge_model, rubric_version, record_id, candidate))
    return hashlib.sha256(payload.encode("utf-8", "surrogatepass")).hexdigest()


class CorruptCache(BadInput):
    """The verdict cache file is not a readable SQLite database."""


@contextmanager
def _named(path: Path):
    """Turn SQLite's corruption errors into CorruptCache naming the file. Locking, constraint and
    programming errors (DatabaseError subclasses) are not corruption and pass through."""
    try:
        yield
    except sqlite3.DatabaseError as exc:
        if isinstance(exc, sqlite3.OperationalError | sqlite3.IntegrityError | sqlite3.ProgrammingError):
            raise
        raise CorruptCache(
            f"{path}: corrupt verdict cache ({exc}); delete it (rm {path}) or pass --cache with "
            "another file: cached verdicts are only re-asked"
        ) from exc


@dataclass(frozen=True)
class CachedVerdict:
    score: int
    rationale: str
    reasoning: str | None


class VerdictCache:
    """A verdict cache file; `hits` and `misses` count lookups made through this object."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.misses = 0
        self._count_lock = threading.Lock()
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        with _named(self.path):
            conn = self._conn()
            conn.execute("PRAGMA journal_mode=WAL")
            with conn:
                conn.execute(_SCHEMA)
            conn.execute("SELECT key FROM verdicts LIMIT 1").fetchall()

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=_BUSY_TIMEOUT_MS / 1000, check_same_thread=False)
            conn.execute(f"PRAGMA busy_timeout={_BUSY_TIMEOUT_MS}")
            # WAL + NORMAL: a committed verdict survives a process crash (not a power cut), at a
            # fraction of FULL's fsync cost; a lost verdict is only re-asked.
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn = conn
            with self._count_lock:
                self._connections.append(conn)
        return conn

    def _count(self, hits: int, misses: int) -> None:
        with self._count_lock:
            self.hits += hits
            self.misses += misses

    def get(self, key: str) -> CachedVerdict | None:
        with _named(self.path):
            row = (
                self._conn()
                .execute("SELECT score, rationale, reasoning FROM verdicts WHERE key = ?", (key,))
                .fetchone()
            )
        self._count(int(row is not None), int(row is None))
        return CachedVerdict(*row) if row else None

    def get_many(self, keys: Iterable[str]) -> dict[str, CachedVerdict]:
        """Look many keys up at once; returns the hits (key -> verdict)."""
        keys = list(dict.fromkeys(keys))
        found: dict[str, CachedVerdict] = {}
        conn = self._conn()
        for start in range(0, len(keys), _LOOKUP_CHUNK):
            chunk = keys[start : start + _LOOKUP_CHUNK]
            marks = ",".join("?" * len(chunk))
            with _named(self.path):
                rows = conn.execute(
                    f"SELECT key, score, rationale, reasoning FROM verdicts WHERE key IN ({marks})", chunk
                ).fetchall()
            for key, score, rationale, reasoning in rows:
                found[key] = CachedVerdict(score, rationale, reasoning)
        self._count(len(found), len(keys) - len(found))
        return found

    def put(
        self,
        key: str,
        *,
        record_id: str,
        judge_model: str,
        rubric_version: str,
        score: int,
        rationale: str,
        reasoning: str | None,
    ) -> None:
        """Store a successful verdict (first writer of a key wins; the content is the same)."""
        conn = self._conn()
        with _named(self.path), conn:
            conn.execute(
                "INSERT OR IGNORE INTO verdicts VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (key, record_id, judge_model, rubric_version, score, rationale, reasoning, time.time()),
            )

    def __len__(self) -> int:
        return self._conn().execute("SELECT COUNT(*) FROM verdicts").fetchone()[0]

    def close(self) -> None:
        with self._count_lock:
            for conn in self._connections:
                conn.close()
            self._connections.clear()
        self._local = threading.local()

    def __enter__(self) -> VerdictCache:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
