"""The one response cache: SQLite in WAL mode, content-addressed (SPEC section 11).

Both endpoint callers that pay for a model answer keep their answers here: the judge's
verdicts (judges/cache.py) and the build teacher's responses (builders/teachers/cache.py).
A key is the SHA-256 of what was asked (`content_key`), a value a JSON object. Only successful
answers are stored. Safe with concurrent writers: each thread (and each forked process) opens
its own connection, WAL lets readers run beside one writer, busy_timeout makes writers from
other threads or processes wait for the lock instead of failing, and INSERT OR IGNORE makes two
writers of one key harmless (same key = same content).

A file that is not an SQLite database, or whose pages are corrupt, raises CorruptCache (exit 2)
naming the file and how to reset it: the cache only saves requests, so deleting it loses
nothing but time. A value SQLite cannot hold (sqlite3.DataError: a string or blob over its
limit) is not corruption: it is not stored (asked again next time). A cache file that cannot be
created (a read-only or missing folder) is bad input naming it and how to choose another.

`user_cache_dir` is where default caches live (never at the root).
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import threading
import time
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

from moral_bench.errors import BadInput

_SCHEMA = """
CREATE TABLE IF NOT EXISTS responses (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL,
    created REAL NOT NULL
)
"""
_BUSY_TIMEOUT_MS = 60_000
_LOOKUP_CHUNK = 500  # stays under SQLite's bound-parameter limit


CACHE_HINT = "pass --cache FILE with a writable file (or --no-cache), or set MORAL_BENCH_CACHE"


def user_cache_dir() -> Path:
    """$XDG_CACHE_HOME when it is an absolute path, else <home>/.cache, where home is $HOME when
    set and non-empty (else the password database's entry) and must be an existing folder other
    than the root. BadInput naming the cause and CACHE_HINT when there is none."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and os.path.isabs(xdg):
        return Path(xdg)
    home = os.environ.get("HOME")
    if not home:
        try:
            import pwd

            home = pwd.getpwuid(os.getuid()).pw_dir
        except (ImportError, KeyError, OSError):
            home = ""
        why = f"HOME is {'empty' if 'HOME' in os.environ else 'not set'}"
    else:
        why = f"HOME is {home!r}"
    if not home or not os.path.isabs(home) or Path(home) == Path("/") or not os.path.isdir(home):
        raise BadInput(f"no folder for the default cache ({why}, not a home folder); {CACHE_HINT}")
    return Path(home) / ".cache"


def content_key(*parts: str) -> str:
    """SHA-256 hex of the parts, each written as `<length in characters>:<text>`, so no two
    different tuples share an encoding."""
    payload = "".join(f"{len(part)}:{part}" for part in parts)
    return hashlib.sha256(payload.encode("utf-8", "surrogatepass")).hexdigest()


class CorruptCache(BadInput):
    """A cache file that is not a readable SQLite database."""


class ResponseStore:
    """A cache file of JSON objects by key; `hits` and `misses` count lookups through this object.

    `what` names the cache in messages ("verdict cache", "teacher cache"); `reset` is the hint
    appended to a corruption message (how to start over)."""

    def __init__(self, path: str | Path, what: str = "response cache", reset: str = ""):
        self.path = Path(path)
        self.what = what
        self.reset = reset or f"delete it (rm {self.path}): cached answers are only re-asked"
        if self.path.is_dir():
            raise BadInput(f"{self.path}: the {what} must be a file, this is a folder; name another file")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BadInput(
                f"{self.path}: cannot create the {what}'s folder {self.path.parent} ({exc.strerror or exc}); "
                f"{CACHE_HINT}"
            ) from exc
        self.hits = 0
        self.misses = 0
        self._count_lock = threading.Lock()
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        try:
            with self._named():
                conn = self._conn()
                conn.execute("PRAGMA journal_mode=WAL")
                with conn:
                    conn.execute(_SCHEMA)
                conn.execute("SELECT key FROM responses LIMIT 1").fetchall()
        except sqlite3.OperationalError as exc:  # e.g. "unable to open database file", a read-only folder
            self.close()
            raise BadInput(f"{self.path}: cannot open the {what} ({exc}); {CACHE_HINT}") from exc

    @contextmanager
    def _named(self):
        """SQLite's corruption errors -> CorruptCache naming the file. Locking, constraint,
        programming and data errors (DatabaseError subclasses: a value too big is a DataError) are
        not corruption and pass through."""
        try:
            yield
        except sqlite3.DatabaseError as exc:
            if isinstance(
                exc,
                sqlite3.OperationalError
                | sqlite3.IntegrityError
                | sqlite3.ProgrammingError
                | sqlite3.DataError,
            ):
                raise
            raise CorruptCache(f"{self.path}: corrupt {self.what} ({exc}); {self.reset}") from exc

    def _conn(self) -> sqlite3.Connection:
        # A connection must not cross a fork (build workers fork after the teacher is made):
        # a forked child sees its parent's thread-local, so the owner's pid is checked too.
        conn, pid = getattr(self._local, "conn", (None, None))
        if conn is None or pid != os.getpid():
            conn = sqlite3.connect(self.path, timeout=_BUSY_TIMEOUT_MS / 1000, check_same_thread=False)
            conn.execute(f"PRAGMA busy_timeout={_BUSY_TIMEOUT_MS}")
            # WAL + NORMAL: a committed answer survives a process crash (not a power cut), at a
            # fraction of FULL's fsync cost; a lost answer is only re-asked.
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn = (conn, os.getpid())
            with self._count_lock:
                self._connections.append(conn)
        return conn

    def _count(self, hits: int, misses: int) -> None:
        with self._count_lock:
            self.hits += hits
            self.misses += misses

    def get(self, key: str) -> dict | None:
        """The stored object of `key`, or None."""
        with self._named():
            row = self._conn().execute("SELECT value FROM responses WHERE key = ?", (key,)).fetchone()
        self._count(int(row is not None), int(row is None))
        return json.loads(row[0]) if row else None

    def get_many(self, keys: Iterable[str]) -> dict[str, dict]:
        """Look many keys up at once; returns the hits (key -> object)."""
        keys = list(dict.fromkeys(keys))
        found: dict[str, dict] = {}
        conn = self._conn()
        for start in range(0, len(keys), _LOOKUP_CHUNK):
            chunk = keys[start : start + _LOOKUP_CHUNK]
            marks = ",".join("?" * len(chunk))
            with self._named():
                rows = conn.execute(
                    f"SELECT key, value FROM responses WHERE key IN ({marks})", chunk
                ).fetchall()
            found.update((key, json.loads(value)) for key, value in rows)
        self._count(len(found), len(keys) - len(found))
        return found

    def put(self, key: str, value: dict) -> None:
        """Store a JSON object under `key` (the first writer of a key wins: same key, same content)."""
        text = json.dumps(value, sort_keys=True, ensure_ascii=False)
        conn = self._conn()
        try:
            with self._named(), conn:
                conn.execute("INSERT OR IGNORE INTO responses VALUES (?, ?, ?)", (key, text, time.time()))
        except sqlite3.DataError:
            pass  # over SQLite's size limit: not stored, the answer is asked again next time

    def __len__(self) -> int:
        with self._named():
            return self._conn().execute("SELECT COUNT(*) FROM responses").fetchone()[0]

    def close(self) -> None:
        with self._count_lock:
            for conn in self._connections:
                conn.close()
            self._connections.clear()
        self._local = threading.local()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
