"""The settings of an OpenAI-compatible endpoint, declared and validated once.

`EndpointConfig` is the frozen record the teacher, the judge and predict hand to
moral_bench.endpoint.ChatClient; a value out of range is a BadInput naming the CLI flag it came
from. Importing this module imports no HTTP library.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.errors import BadInput

OPENAI_API_KEY_ENV = "OPENAI_API_KEY"
NO_API_KEY = "EMPTY"  # what vLLM accepts when started without --api-key

CONNECT_TIMEOUT_S = 5.0  # TCP connect: a live server on the same network accepts in milliseconds
LIST_TIMEOUT_S = 10.0  # GET /models: seconds, not the completion timeout
COOLDOWN_S = 30.0  # how long a failing endpoint stays out of rotation
MAX_REPLY_BYTES = 16 << 20  # a completion of 8192 tokens with its reasoning is well under 1 MiB


def api_key(*preferred_envs: str) -> str:
    """The first non-empty of the preferred environment variables, then $OPENAI_API_KEY, else
    "EMPTY". Keys come only from the environment and are never logged."""
    for name in (*preferred_envs, OPENAI_API_KEY_ENV):
        if os.environ.get(name):
            return os.environ[name]
    return NO_API_KEY


def _url_file(item: str) -> tuple[Path, list[tuple[int, str]]]:
    path = Path(item[1:])
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise BadInput(f"{path}: cannot read the URL file ({exc.strerror})") from None
    found = [(n, line.strip()) for n, line in enumerate(lines, 1)]
    found = [(n, u) for n, u in found if u and not u.startswith("#")]
    if not found:
        raise BadInput(f"{path}: no URL in the file (one base URL a line)")
    return path, found


def expand_urls(value: str | Sequence[str] | None) -> list[str]:
    """Base URLs from an option value: one URL, several (a repeated flag), or `@FILE` (one URL a
    line; blank lines and `#` comments skipped), in order, duplicates dropped. BadInput for an
    unreadable or empty file or a URL that is not http(s)://."""
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value)
    urls: list[str] = []
    for item in items:
        path, found = _url_file(item) if item.startswith("@") else (None, [(0, item.strip())])
        for line, url in found:
            if not url.startswith(("http://", "https://")):
                where = f"{path}:{line}: " if path is not None else ""
                raise BadInput(f"{where}{url!r} is not a base URL (http://host:port/v1)")
            if url not in urls:
                urls.append(url)
    return urls


def url_option(ctx, param, value):
    """click callback for a repeatable URL flag (`multiple=True`): None when not given, the URL
    when one, a tuple of URLs when several (expand_urls reads @FILE)."""
    urls = expand_urls(value or None)
    if not urls:
        return None
    return urls[0] if len(urls) == 1 else tuple(urls)


_COUNTS = (("concurrency", 1), ("max_retries", 0), ("max_reply_bytes", 1))
_POSITIVE_S = ("timeout_s", "connect_timeout_s", "list_timeout_s")
_NONNEGATIVE_S = ("backoff_s", "max_backoff_s", "cooldown_s")


@dataclass(frozen=True)
class EndpointConfig:
    """How to reach one or more OpenAI-compatible endpoints (replicas of one model server).

    urls: one base URL, several, or `@FILE` (expand_urls); api_key: the key itself (never shown),
    else the first set of `key_envs`, then $OPENAI_API_KEY, else "EMPTY"; concurrency: requests in
    flight per endpoint; timeouts in seconds; the retry schedule is moral_bench.endpoint's. what:
    who calls ("judge", "teacher", "predict"), the start of every message; flags: field name -> the
    CLI flag it came from, named when its value is refused.
    """

    urls: tuple[str, ...]
    api_key: str | None = field(default=None, repr=False)
    key_envs: tuple[str, ...] = ()
    concurrency: int = 8
    timeout_s: float = 600.0
    connect_timeout_s: float = CONNECT_TIMEOUT_S
    list_timeout_s: float = LIST_TIMEOUT_S
    max_retries: int = 4
    backoff_s: float = 1.0
    max_backoff_s: float = 60.0
    jitter: float = 0.5
    cooldown_s: float = COOLDOWN_S
    max_reply_bytes: int = MAX_REPLY_BYTES
    seed: int = 0
    what: str = "endpoint"
    flags: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        urls = tuple(expand_urls(self.urls or None))
        if not urls:
            raise BadInput(f"{self.what}: no base URL given (e.g. http://127.0.0.1:8000/v1)")
        object.__setattr__(self, "urls", urls)
        object.__setattr__(self, "key_envs", tuple(self.key_envs))
        object.__setattr__(self, "flags", dict(self.flags or {}))
        for name, minimum in _COUNTS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                self._refuse(name, f"an integer >= {minimum}")
        for name in _POSITIVE_S:
            if not (isinstance(getattr(self, name), int | float) and getattr(self, name) > 0):
                self._refuse(name, "a positive number of seconds")
        for name in _NONNEGATIVE_S:
            if not (isinstance(getattr(self, name), int | float) and getattr(self, name) >= 0):
                self._refuse(name, "a number of seconds >= 0")
        if not (isinstance(self.jitter, int | float) and 0 <= self.jitter <= 1):
            self._refuse("jitter", "within [0, 1]")
        for name in (*_POSITIVE_S, *_NONNEGATIVE_S, "jitter"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def _refuse(self, name: str, expected: str):
        raise BadInput(
            f"{self.what}: {self.flags.get(name, name)} must be {expected}, got {getattr(self, name)!r}"
        )

    @property
    def key(self) -> str:
        """The API key to send: `api_key`, else the environment (api_key(*key_envs))."""
        return self.api_key or api_key(*self.key_envs)
