"""The one OpenAI-compatible client of the package (teacher, judge and predict are thin adapters).

`ChatClient` sends chat-completions bodies to one or more base URLs (vLLM replicas):

- retries: 408, 409, 429, every 5xx, timeouts, connection errors and malformed 200 bodies are
  retried up to `max_retries` times with exponential backoff (backoff_s * 2^attempt, capped at
  max_backoff_s) times a jitter factor in [1 - jitter, 1] drawn from a seeded generator. Other
  4xx are not retried (asking again cannot help).
- Retry-After: N seconds (capped at max_backoff_s) keep that endpoint idle for N s: with other
  endpoints the retry goes to them at once; alone, the client waits the rest of the N s.
- timeouts: the completion timeout (minutes: long generations) is separate from a short connect
  timeout and the model-list timeout of `check`, so a server that accepts and never answers is
  found out in seconds.
- fan-out: each endpoint has its own bound on requests in flight (`concurrency`); a request
  goes to the healthy endpoint with the fewest in flight (then the fewest sent, then list order).
  An endpoint that fails with a connection error or a timeout, or answers 5xx, is taken out of
  rotation for `cooldown_s` and its requests go to the others; when every endpoint is cooling
  down, the one back soonest is tried (so one endpoint alone behaves as a plain retrying
  client). A request that fails everywhere raises EndpointError naming every endpoint it tried
  and what each answered.
- the reasoning field is read once (`message.reasoning`, vLLM; older `reasoning_content`).
- the API key comes from the environment only (`api_key`) and is redacted from every message,
  whatever a server echoes back; so is a password in a URL (`http://user:KEY@host/v1` is shown,
  counted and recorded as `http://user:***@host/v1`).
- what a server may send back is bounded (`_GuardedTransport`, under the openai client): a
  redirect to another origin (scheme, host, port) is refused before it is followed, naming both
  origins, so the prompt never goes anywhere but the configured endpoint; each request has a
  wall-clock deadline (the timeout), checked on every read, so a server that trickles its reply
  a byte at a time times out like one that says nothing; a reply is read up to MAX_REPLY_BYTES
  (no compression is asked for, gzip/deflate are decoded within the same bound) and refused when
  it nests deeper than jsonlimits.MAX_DEPTH; every reply that cannot be decoded into a completion
  is a `bad_response`.
- `counters()`: per endpoint, requests sent, replies served and failed requests (provenance).

The `openai` package is imported only when a ChatClient is built (extra `judge`).
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from moral_bench.errors import BadInput, require
from moral_bench.jsonlimits import MAX_DEPTH, too_deep

OPENAI_API_KEY_ENV = "OPENAI_API_KEY"
NO_API_KEY = "EMPTY"  # what vLLM accepts when started without --api-key

RETRY_STATUS = frozenset({408, 409, 429})  # plus every status >= 500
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


def expand_urls(value: str | Sequence[str] | None) -> list[str]:
    """Base URLs from an option value: one URL, several (a repeated flag), or `@FILE` (one URL a
    line; blank lines and `#` comments skipped), in order, duplicates dropped. BadInput for an
    unreadable or empty file or a URL that is not http(s)://."""
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value)
    urls: list[str] = []
    for item in items:
        if item.startswith("@"):
            path = Path(item[1:])
            try:
                lines = path.read_text().splitlines()
            except OSError as exc:
                raise BadInput(f"{path}: cannot read the URL file ({exc.strerror})") from None
            found = [(n, line.strip()) for n, line in enumerate(lines, 1)]
            found = [(n, u) for n, u in found if u and not u.startswith("#")]
            if not found:
                raise BadInput(f"{path}: no URL in the file (one base URL a line)")
        else:
            path, found = None, [(0, item.strip())]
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


_USERINFO = re.compile(r"(?i)\b(https?://)([^/@\s:]*)(:[^/@\s]*)?@")


def display_url(url: str) -> str:
    """`url` with the password of its user part (or a lone user part, a token) replaced by
    ***: how a URL with credentials is shown, counted and recorded."""
    return _USERINFO.sub(lambda m: f"{m[1]}{m[2]}:***@" if m[3] else f"{m[1]}***@", url)


def redact(text: str, key: str | None, secrets: Sequence[str] = ()) -> str:
    """`text` with the API key and `secrets` (the passwords of the configured URLs) replaced by
    ***, and the credentials of any URL in it too. A secret shorter than 4 characters or "EMPTY"
    would blank ordinary words and is not replaced by itself."""
    for secret in (key, *secrets):
        if secret and secret != NO_API_KEY and len(secret) >= 4:
            text = text.replace(secret, "***")
    return display_url(text)


def _url_secrets(url: str) -> list[str]:
    """The secret of a URL's user part: its password, or a lone user name (a token); percent-
    decoded too, and the Basic authorization the HTTP client makes of it (base64 of user:pass)."""
    import base64
    from urllib.parse import unquote, urlsplit

    parts = urlsplit(url)
    if parts.username is None and parts.password is None:
        return []
    secret = parts.password if parts.password is not None else parts.username
    user, password = unquote(parts.username or ""), unquote(parts.password or "")
    basic = base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
    return [v for v in dict.fromkeys((secret, unquote(secret), basic)) if v]


class ReplyRefused(Exception):
    """A reply the client does not take (`_GuardedTransport`): `reason` "redirect" (to another
    origin; not retried) or "bad_response" (over the size cap, nested too deeply, an encoding
    that cannot be bounded); `detail` says which, naming the endpoint."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


_DEADLINE = threading.local()  # .at: time.monotonic() by which the current request must end


def _origin(url) -> tuple[str, str, int | None]:
    """(scheme, host, port) of an httpx URL, the port filled in for http/https."""
    scheme = url.scheme.lower()
    return scheme, (url.host or "").lower(), url.port or {"http": 80, "https": 443}.get(scheme)


def _origin_text(origin: tuple[str, str, int | None]) -> str:
    return f"{origin[0]}://{origin[1]}:{origin[2]}"


def _left(what: str):
    """Seconds left before the current request's deadline (None: no deadline); raises the
    timeout `what` (an exception class) when it has passed."""
    at = getattr(_DEADLINE, "at", None)
    if at is None:
        return None
    left = at - time.monotonic()
    if left <= 0:
        raise what("the request's deadline passed (a reply that trickles in is timed as a whole)")
    return left


class _DeadlineStream:
    """A network stream whose reads and writes never wait past the request's deadline."""

    def __init__(self, stream, httpcore):
        self._stream = stream
        self._httpcore = httpcore

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        left = _left(self._httpcore.ReadTimeout)
        return self._stream.read(max_bytes, left if timeout is None or left is None else min(timeout, left))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        left = _left(self._httpcore.WriteTimeout)
        return self._stream.write(buffer, left if timeout is None or left is None else min(timeout, left))

    def start_tls(self, *args, **kwargs):
        return _DeadlineStream(self._stream.start_tls(*args, **kwargs), self._httpcore)

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _DeadlineBackend:
    """The connection pool's network backend, its streams wrapped in _DeadlineStream."""

    def __init__(self, backend, httpcore):
        self._backend = backend
        self._httpcore = httpcore

    def connect_tcp(self, *args, **kwargs):
        return _DeadlineStream(self._backend.connect_tcp(*args, **kwargs), self._httpcore)

    def connect_unix_socket(self, *args, **kwargs):
        return _DeadlineStream(self._backend.connect_unix_socket(*args, **kwargs), self._httpcore)

    def __getattr__(self, name):
        return getattr(self._backend, name)


def _httpx():
    """The HTTP library the openai client is built on (httpx2 in newer releases, else httpx),
    and its transport layer (httpcore2 / httpcore)."""
    import importlib

    for http, core in (("httpx2", "httpcore2"), ("httpx", "httpcore")):
        try:
            return importlib.import_module(http), importlib.import_module(core)
        except ImportError:
            continue
    return require("httpx", "judge"), require("httpcore", "judge")


class _GuardedTransport:
    """The HTTP transport of one endpoint's client: refuses a redirect to another origin before
    it is followed, and reads each final reply whole here, bounded by the request's deadline
    (checked on every read, the headers' included), by MAX_REPLY_BYTES and by MAX_DEPTH."""

    def __init__(self, base_url: str, max_bytes: int):
        httpx, httpcore = self._httpx, self._httpcore = _httpx()
        self.shown = display_url(base_url)
        self.origin = _origin(httpx.URL(base_url))
        self.max_bytes = max_bytes
        self._inner = httpx.HTTPTransport(proxy=_env_proxy(base_url))
        pool = getattr(self._inner, "_pool", None)
        if pool is not None and hasattr(pool, "_network_backend"):  # the headers' reads too
            pool._network_backend = _DeadlineBackend(pool._network_backend, httpcore)

    def handle_request(self, request):
        httpx = self._httpx
        if _origin(request.url) != self.origin:
            raise self._redirect(request.url)
        response = self._inner.handle_request(request)
        try:
            if response.status_code in (301, 302, 303, 307, 308) and "location" in response.headers:
                target = request.url.join(response.headers["location"])
                if _origin(target) != self.origin:
                    raise self._redirect(target)
            body = self._read(response, request)
        finally:
            response.close()
        headers = [
            (k, v)
            for k, v in response.headers.raw
            if k.lower() not in (b"content-encoding", b"content-length", b"transfer-encoding")
        ]
        if too_deep(body):
            raise ReplyRefused(
                "bad_response", f"the reply of {self.shown} nests more than {MAX_DEPTH} levels deep"
            )
        return httpx.Response(
            response.status_code,
            headers=[*headers, (b"content-length", str(len(body)).encode())],
            content=body,
            extensions=response.extensions,
        )

    def _redirect(self, target) -> ReplyRefused:
        return ReplyRefused(
            "redirect",
            f"{self.shown} redirects to another origin, {display_url(_origin_text(_origin(target)))} "
            f"(the endpoint's is {_origin_text(self.origin)}): refused, nothing was sent there; "
            "redirects are followed only within the endpoint's origin (fix the URL or the server)",
        )

    def _read(self, response, request) -> bytes:
        httpx = self._httpx
        declared = response.headers.get("content-length", "")
        too_big = ReplyRefused(
            "bad_response", f"the reply of {self.shown} is larger than {self.max_bytes} bytes: not read"
        )
        if declared.isdigit() and int(declared) > self.max_bytes:
            raise too_big
        encoding = response.headers.get("content-encoding", "identity").strip().lower()
        if encoding not in ("", "identity", "gzip", "deflate", "x-gzip"):
            raise ReplyRefused(
                "bad_response", f"the reply of {self.shown} is {encoding}-encoded (none asked for)"
            )
        decoder = None if encoding in ("", "identity") else zlib.decompressobj(47)  # gzip or zlib
        parts, size = [], 0
        try:
            for chunk in response.stream:
                _left(lambda why: httpx.ReadTimeout(why, request=request))
                if decoder is not None:
                    chunk = decoder.decompress(chunk, self.max_bytes + 1 - size)
                size += len(chunk)
                if size > self.max_bytes:
                    raise too_big
                parts.append(chunk)
        except zlib.error as exc:
            raise ReplyRefused(
                "bad_response", f"the reply of {self.shown} does not decompress ({exc})"
            ) from None
        return b"".join(parts)

    def close(self) -> None:
        self._inner.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _env_proxy(url: str) -> str | None:
    """The proxy the environment names for `url` (HTTP(S)_PROXY, ALL_PROXY; NO_PROXY honoured)."""
    import urllib.request
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if urllib.request.proxy_bypass_environment(parts.hostname or ""):
        return None
    proxies = urllib.request.getproxies_environment()
    return proxies.get(parts.scheme) or proxies.get("all")


def _http_client(base_url: str, max_bytes: int):
    """An httpx client for one endpoint over _GuardedTransport: same-origin redirects followed,
    no compression asked for (the size cap is on what is read)."""
    httpx, _ = _httpx()
    return httpx.Client(
        transport=_GuardedTransport(base_url, max_bytes),
        follow_redirects=True,
        trust_env=False,
        headers={"Accept-Encoding": "identity"},
    )


@dataclass(frozen=True)
class Reply:
    """One chat completion: the content, the separated reasoning trace (or None), the finish
    reason, generated tokens (None when the server sent no usage), which endpoint served it and
    how many requests it took (1: the first try)."""

    content: str | None
    reasoning: str | None
    finish_reason: str | None
    completion_tokens: int | None
    endpoint: str
    attempts: int


class EndpointError(RuntimeError):
    """No completion: `reason` is a short code (http_429, http_503, http_400, timeout,
    connection_error, bad_response, redirect), `detail` the last error (key redacted), `attempts` the
    requests made, `endpoints` the URLs tried, `kind` the last exception's class name
    (InternalServerError, APITimeoutError, ...)."""

    def __init__(self, reason: str, detail: str, attempts: int, endpoints: Sequence[str], kind: str = ""):
        super().__init__(f"{reason}: {detail}")
        self.kind = kind or reason
        self.reason = reason
        self.detail = detail
        self.attempts = attempts
        self.endpoints = tuple(endpoints)


def reasoning_of(message) -> str | None:
    """The separated reasoning of a chat message: `reasoning` (vLLM's reasoning parser), else
    `reasoning_content` (older servers), as attributes or extra fields; None when absent."""
    extra = getattr(message, "model_extra", None) or {}
    for name in ("reasoning", "reasoning_content"):
        value = getattr(message, name, None) or extra.get(name)
        if isinstance(value, str) and value:
            return value
    return None


class _Endpoint:
    def __init__(self, url: str, client, concurrency: int):
        self.url = display_url(url)  # what messages, counters and provenance show
        self.client = client
        self.concurrency = concurrency
        self.in_flight = 0
        self.requests = 0
        self.served = 0
        self.failures = 0
        self.cool_until = 0.0  # out of rotation while others are healthy (failed or hung)
        self.not_before = 0.0  # asked not to be sent anything before (Retry-After)
        self.last_error = ""


class ChatClient:
    """Chat completions over one or more OpenAI-compatible base URLs (see the module doc).

    Thread-safe: call `chat` from up to `capacity` threads (`map` runs a bounded pool itself).
    clock/sleep/seed are for tests (a fake clock measures Retry-After waits without waiting).
    """

    def __init__(
        self,
        base_urls: str | Sequence[str],
        api_key: str = NO_API_KEY,
        *,
        concurrency: int = 8,
        timeout_s: float = 600.0,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
        list_timeout_s: float = LIST_TIMEOUT_S,
        max_retries: int = 4,
        backoff_s: float = 1.0,
        max_backoff_s: float = 60.0,
        jitter: float = 0.5,
        cooldown_s: float = COOLDOWN_S,
        max_reply_bytes: int = MAX_REPLY_BYTES,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        what: str = "endpoint",
    ):
        urls = expand_urls(base_urls)
        if not urls:
            raise BadInput(f"{what}: no base URL given (e.g. http://127.0.0.1:8000/v1)")
        if not isinstance(concurrency, int) or concurrency < 1:
            raise BadInput(f"{what}: concurrency must be an integer >= 1, got {concurrency!r}")
        if not isinstance(max_retries, int) or max_retries < 0:
            raise BadInput(f"{what}: max_retries must be an integer >= 0, got {max_retries!r}")
        for label, value in (("timeout_s", timeout_s), ("connect_timeout_s", connect_timeout_s),
                             ("list_timeout_s", list_timeout_s)):  # fmt: skip
            if not (isinstance(value, int | float) and value > 0):
                raise BadInput(f"{what}: {label} must be a positive number of seconds, got {value!r}")
        for label, value in (("backoff_s", backoff_s), ("max_backoff_s", max_backoff_s),
                             ("cooldown_s", cooldown_s)):  # fmt: skip
            if not (isinstance(value, int | float) and value >= 0):
                raise BadInput(f"{what}: {label} must be a number of seconds >= 0, got {value!r}")
        if not 0 <= jitter <= 1:
            raise BadInput(f"{what}: jitter must be within [0, 1], got {jitter!r}")
        self._openai = openai = require("openai", "judge")
        self.what = what
        self.api_key = api_key or NO_API_KEY
        self._secrets = [secret for url in urls for secret in _url_secrets(url)]
        self.concurrency = concurrency
        self.timeout_s = float(timeout_s)
        self.max_retries = max_retries
        self.backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self.jitter = float(jitter)
        self.cooldown_s = float(cooldown_s)
        self._clock = clock
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._timeout = openai.Timeout(self.timeout_s, connect=min(connect_timeout_s, self.timeout_s))
        self._list_timeout = openai.Timeout(
            min(list_timeout_s, self.timeout_s), connect=min(connect_timeout_s, list_timeout_s)
        )
        # Retries are ours (counted, logged, Retry-After honoured); the client's own are off.
        self._endpoints = [
            _Endpoint(
                url,
                openai.OpenAI(
                    base_url=url,
                    api_key=self.api_key,
                    timeout=self._timeout,
                    max_retries=0,
                    http_client=_http_client(url, max_reply_bytes),
                ),
                concurrency,
            )
            for url in urls
        ]
        self._all = list(self._endpoints)  # counters keep an endpoint `check` dropped
        self.dropped: list[str] = []  # "URL: why" of each endpoint `check` took out
        self._cond = threading.Condition()

    # --- provenance -----------------------------------------------------------------------------

    @property
    def urls(self) -> list[str]:
        return [e.url for e in self._endpoints]

    @property
    def capacity(self) -> int:
        """Requests that may be in flight at once over all endpoints."""
        return self.concurrency * len(self._endpoints)

    @property
    def requests_sent(self) -> int:
        """Completion requests made (retries included)."""
        with self._cond:
            return sum(e.requests for e in self._all)

    def counters(self) -> dict[str, dict[str, int]]:
        """URL -> {"requests": sent (retries included), "served": replies, "failures": failed
        requests}, in the URLs' order; requests == served + failures once nothing is in flight."""
        with self._cond:
            return {
                e.url: {"requests": e.requests, "served": e.served, "failures": e.failures} for e in self._all
            }

    def redact(self, text: str) -> str:
        return redact(text, self.api_key, self._secrets)

    # --- the up-front check ---------------------------------------------------------------------

    def check(self, model: str | None = None, hint: str = "") -> dict[str, list[str]]:
        """GET /models on every endpoint within the list timeout. An endpoint that cannot list, or
        (model given) does not serve the model, leaves the rotation for good (`dropped` says why);
        BadInput naming every endpoint and why (then `hint`) when none is left. Returns URL ->
        served ids of the endpoints kept."""
        served: dict[str, list[str]] = {}
        problems: list[str] = []
        for e in list(self._endpoints):
            _DEADLINE.at = time.monotonic() + self._list_timeout.read
            try:
                ids = [m.id for m in e.client.with_options(timeout=self._list_timeout).models.list()]
            except self._openai.APIError as exc:
                problems.append(f"cannot list models at {e.url} ({type(exc).__name__}: {exc})")
                continue
            except ReplyRefused as exc:
                problems.append(f"cannot list models at {e.url} ({exc.reason}: {exc.detail})")
                continue
            except (ValueError, TypeError, AttributeError) as exc:  # a 200 that is not a model list
                problems.append(f"cannot list models at {e.url} (bad_response: {type(exc).__name__}: {exc})")
                continue
            finally:
                _DEADLINE.at = None
            if model is not None and model not in ids:
                problems.append(f"{self.what} model {model!r} is not served at {e.url}; served: {ids}")
                continue
            served[e.url] = ids
        self.dropped = [self.redact(p) for p in problems]
        if not served:
            raise BadInput("; ".join(self.dropped) + hint)
        with self._cond:
            self._endpoints = [e for e in self._endpoints if e.url in served]
        return served

    # --- one request ----------------------------------------------------------------------------

    def _acquire(self) -> _Endpoint:
        """An endpoint slot. Endpoints whose Retry-After has not passed are skipped (when all are
        in that state, it sleeps until the first is due); then healthy endpoints first (fewest in
        flight, fewest sent, list order); when every endpoint is cooling down, the one back
        soonest. Waits for a free slot."""
        while True:
            with self._cond:
                now = self._clock()
                due = [e for e in self._endpoints if e.not_before <= now]
                if due:
                    free = [e for e in due if e.in_flight < e.concurrency]
                    if any(e.cool_until <= now for e in due):
                        choice = [e for e in free if e.cool_until <= now]
                        pick = min(choice, key=lambda e: (e.in_flight, e.requests)) if choice else None
                    else:
                        pick = min(free, key=lambda e: (e.cool_until, e.in_flight)) if free else None
                    if pick is not None:
                        pick.in_flight += 1
                        pick.requests += 1
                        return pick
                    # a slot frees on release; a cooling endpoint becomes healthy with time
                    self._cond.wait(timeout=0.05)
                    continue
                wait = min(e.not_before for e in self._endpoints) - now
            self._sleep(wait)  # outside the lock; the injected sleep in tests

    def _release(self, e: _Endpoint, ok: bool, cool_s: float = 0.0, retry_after: float | None = None,
                 error: str = "") -> None:  # fmt: skip
        with self._cond:
            e.in_flight -= 1
            if ok:
                e.served += 1
                e.cool_until = 0.0
            else:
                e.failures += 1
                e.last_error = error
                now = self._clock()
                if cool_s > 0:
                    e.cool_until = max(e.cool_until, now + cool_s)
                if retry_after is not None:
                    e.not_before = max(e.not_before, now + min(self.max_backoff_s, retry_after))
            self._cond.notify_all()

    def backoff(self, attempt: int) -> float:
        """The wait before retry `attempt` (0-based): backoff_s * 2^attempt capped at
        max_backoff_s, times a factor in [1 - jitter, 1] from the seeded generator. A Retry-After
        is honoured apart: that endpoint gets nothing before it (capped at max_backoff_s)."""
        with self._cond:
            factor = 1.0 - self.jitter * self._rng.random()
        return min(self.max_backoff_s, self.backoff_s * 2**attempt) * factor

    @staticmethod
    def _retry_after(exc: Exception) -> float | None:
        response = getattr(exc, "response", None)
        value = response.headers.get("retry-after") if response is not None else None
        if value:
            # an HTTP-date Retry-After does not parse as seconds: our own backoff then
            with contextlib.suppress(ValueError):
                return max(0.0, float(value))
        return None

    def _send(self, e: _Endpoint, body: dict) -> Reply:
        # client.post (the client's documented way to send a raw body) rather than
        # chat.completions.create: create() walks every message part through its TypedDict
        # transform, milliseconds of GIL-bound work per request that cap a concurrent judge.
        _DEADLINE.at = time.monotonic() + self.timeout_s  # the whole request, however it trickles
        try:
            response = e.client.post(
                "/chat/completions",
                cast_to=self._openai.types.chat.ChatCompletion,
                body=body,
                options={"timeout": self._timeout},
            )
        finally:
            _DEADLINE.at = None
        try:
            choices = response.choices
            if not choices or not isinstance(choices, list):
                raise ValueError(f"no choices in the response: {str(response)[:200]}")
            choice = choices[0]
            content = choice.message.content
            usage = getattr(response, "usage", None)
            tokens = getattr(usage, "completion_tokens", None) if usage is not None else None
            reply = Reply(
                content if content is None or isinstance(content, str) else str(content),
                reasoning_of(choice.message),
                choice.finish_reason,
                int(tokens) if tokens is not None else None,
                e.url,
                0,
            )
        except (TypeError, AttributeError, IndexError, KeyError, OverflowError) as exc:  # not a completion
            raise ValueError(f"not a chat completion ({type(exc).__name__}: {exc})") from exc
        return reply

    def chat(self, body: dict) -> Reply:
        """One chat completion for a request body (model, messages, sampling fields). Raises
        EndpointError after the retries, or at once for a 4xx other than 408/409/429."""
        openai = self._openai
        tried: dict[str, str] = {}
        reason = detail = kind = ""
        for attempt in range(self.max_retries + 1):
            e = self._acquire()
            retry_after = None
            try:
                reply = self._send(e, body)
            except openai.APITimeoutError as exc:
                kind = type(exc).__name__
                reason, detail = "timeout", f"no reply within {self.timeout_s:g} s ({exc})"
                cool = self.cooldown_s  # a hanging endpoint: the others take its requests
            except openai.APIConnectionError as exc:
                kind = type(exc).__name__
                reason, detail, cool = "connection_error", f"{type(exc).__name__}: {exc}", self.cooldown_s
            except openai.APIStatusError as exc:
                kind = type(exc).__name__
                reason, detail = f"http_{exc.status_code}", str(exc)
                retry_after = self._retry_after(exc)
                if exc.status_code not in RETRY_STATUS and exc.status_code < 500:
                    self._release(e, False, error=reason)
                    tried[e.url] = reason
                    raise self._error(reason, detail, attempt + 1, tried, kind, final=False) from None
                cool = self.cooldown_s if exc.status_code >= 500 else 0.0
            except ReplyRefused as exc:
                kind = type(exc).__name__
                reason, detail = exc.reason, exc.detail
                if reason == "redirect":  # asking again goes the same way: refused at once
                    self._release(e, False, error=reason)
                    tried[e.url] = reason
                    raise self._error(reason, detail, attempt + 1, tried, kind, final=False) from None
                cool = 0.0
            except (
                ValueError,
                RecursionError,
                openai.APIResponseValidationError,
            ) as exc:  # 200, not a completion
                kind = "malformed response"
                reason, detail, cool = "bad_response", str(exc), 0.0
            else:
                self._release(e, True)
                return Reply(reply.content, reply.reasoning, reply.finish_reason,
                             reply.completion_tokens, reply.endpoint, attempt + 1)  # fmt: skip
            self._release(e, False, cool, retry_after, reason)
            tried[e.url] = reason
            if attempt < self.max_retries:
                self._sleep(self.backoff(attempt))
        raise self._error(reason, detail, self.max_retries + 1, tried, kind, final=True)

    def _error(self, reason: str, detail: str, attempts: int, tried: dict[str, str], kind: str, final: bool):
        where = ", ".join(f"{url} ({why})" for url, why in tried.items())
        suffix = f" (after {attempts} attempts; tried {where})" if final else f" (at {where})"
        return EndpointError(reason, self.redact(detail + suffix), attempts, list(tried), kind)

    def map(self, fn: Callable, items: Iterable) -> list:
        """[fn(item) for item in items] on a pool of at most `capacity` threads, in order."""
        items = list(items)
        if len(items) <= 1:
            return [fn(item) for item in items]
        with ThreadPoolExecutor(max_workers=min(len(items), self.capacity)) as pool:
            return list(pool.map(fn, items))

    def close(self) -> None:
        for e in self._all:
            e.client.close()
