"""What the client takes from a server, and what it shows of a URL (under moral_bench.endpoint).

- redaction: the API key and a URL's password are redacted from every message, whatever a server
  echoes back (`http://user:KEY@host/v1` is shown as `http://user:***@host/v1`).
- `_GuardedTransport`, under each endpoint's openai client: a redirect to another origin is refused
  before it is followed, so the prompt goes nowhere but the configured endpoint; a wall-clock
  deadline is checked on every read, so a server that trickles its reply times out like a silent
  one; a reply is read up to the reply cap (gzip/deflate decoded within it) and refused when it
  nests deeper than jsonlimits.MAX_DEPTH (`ReplyRefused`).

The HTTP library (httpx2 or httpx, what the openai client is built on) is imported only when a
transport is built.
"""

from __future__ import annotations

import re
import threading
import time
import zlib
from collections.abc import Sequence

from moral_bench.endpoint_config import NO_API_KEY
from moral_bench.errors import require
from moral_bench.jsonlimits import MAX_DEPTH, too_deep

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


def url_secrets(url: str) -> list[str]:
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


DEADLINE = threading.local()  # .at: time.monotonic() by which the current request must end


def _origin(url) -> tuple[str, str, int | None]:
    """(scheme, host, port) of an httpx URL, the port filled in for http/https."""
    scheme = url.scheme.lower()
    return scheme, (url.host or "").lower(), url.port or {"http": 80, "https": 443}.get(scheme)


def _origin_text(origin: tuple[str, str, int | None]) -> str:
    return f"{origin[0]}://{origin[1]}:{origin[2]}"


def _left(what: str):
    """Seconds left before the current request's deadline (None: no deadline); raises the
    timeout `what` (an exception class) when it has passed."""
    at = getattr(DEADLINE, "at", None)
    if at is None:
        return None
    left = at - time.monotonic()
    if left <= 0:
        raise what("the request's deadline passed (a reply that trickles in is timed as a whole)")
    return left


def _bounded(timeout: float | None, exc: type[Exception]) -> float | None:
    """A read or write timeout cut to what is left of the request's deadline (`_left`)."""
    left = _left(exc)
    return left if timeout is None or left is None else min(timeout, left)


class _DeadlineStream:
    """A network stream whose reads and writes never wait past the request's deadline."""

    def __init__(self, stream, httpcore):
        self._stream = stream
        self._httpcore = httpcore

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._stream.read(max_bytes, _bounded(timeout, self._httpcore.ReadTimeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        return self._stream.write(buffer, _bounded(timeout, self._httpcore.WriteTimeout))

    def start_tls(self, *args, **kwargs):
        return _DeadlineStream(self._stream.start_tls(*args, **kwargs), self._httpcore)

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _DeadlineBackend:
    """A connection pool's network backend, each stream it connects wrapped in _DeadlineStream."""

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
    """The HTTP transport of one endpoint's client (the module doc): each final reply is read whole
    here, bounded by the deadline (the headers' reads included), the size cap and MAX_DEPTH."""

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


def http_client(base_url: str, max_bytes: int):
    """An httpx client for one endpoint over _GuardedTransport: same-origin redirects followed,
    no compression asked for (the size cap is on what is read)."""
    httpx, _ = _httpx()
    return httpx.Client(
        transport=_GuardedTransport(base_url, max_bytes),
        follow_redirects=True,
        trust_env=False,
        headers={"Accept-Encoding": "identity"},
    )
