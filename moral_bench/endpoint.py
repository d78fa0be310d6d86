"""The one OpenAI-compatible client of the package (teacher, judge and predict are thin adapters).

`ChatClient(config)` sends chat-completions bodies to the base URLs of an EndpointConfig
(moral_bench.endpoint_config; vLLM replicas):

- retries: 408, 409, 429, every 5xx, timeouts, connection errors and malformed 200 bodies are
  retried up to `max_retries` times with exponential backoff (backoff_s * 2^attempt, capped at
  max_backoff_s) times a jitter factor in [1 - jitter, 1] drawn from a seeded generator. Other
  4xx are not retried (asking again cannot help).
- Retry-After: N seconds (capped at max_backoff_s) keep that endpoint idle for N s: with other
  endpoints the retry goes to them at once; alone, the client waits the rest of the N s.
- timeouts: the completion timeout (minutes) is apart from the short connect and model-list
  timeouts, so a server that accepts and never answers is found out in seconds.
- fan-out: each endpoint bounds its requests in flight (`concurrency`); a request goes to the
  healthy endpoint with the fewest in flight (`_acquire`). An endpoint that times out, cannot be
  reached or answers 5xx leaves the rotation for `cooldown_s` (alone, it is retried as a plain
  client). A request that fails everywhere raises EndpointError naming every endpoint it tried.
- the API key and URL passwords are redacted from every message; what a server may send back is
  bounded (moral_bench.endpoint_guard); a reply that is not a completion is a `bad_response`.

The `openai` package is imported only when a ChatClient is built (extra `judge`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import random
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor

from moral_bench.endpoint_config import EndpointConfig
from moral_bench.endpoint_guard import DEADLINE, ReplyRefused, display_url, http_client, redact, url_secrets
from moral_bench.errors import BadInput, require
from moral_bench.reply import EndpointError, Reply, reasoning_of

RETRY_STATUS = frozenset({408, 409, 429})  # plus every status >= 500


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
    """Chat completions over the base URLs of an EndpointConfig (see the module doc). Thread-safe:
    call `chat` from up to `capacity` threads. clock/sleep (and the config's seed) are for tests."""

    def __init__(
        self,
        config: EndpointConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self._openai = openai = require("openai", "judge")
        self.config = config
        self.api_key = config.key
        self._secrets = [secret for url in config.urls for secret in url_secrets(url)]
        self._clock = clock
        self._sleep = sleep
        self._rng = random.Random(config.seed)
        self._timeout = openai.Timeout(
            config.timeout_s, connect=min(config.connect_timeout_s, config.timeout_s)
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
                    http_client=http_client(url, config.max_reply_bytes),
                ),
                config.concurrency,
            )
            for url in config.urls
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
        return self.config.concurrency * len(self._endpoints)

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

    def served_models(self, list_timeout_s: float | None = None) -> dict[str, list[str] | EndpointError]:
        """GET /models on every endpoint in rotation, within the list timeout (or
        `list_timeout_s`): URL -> the model ids served there, or the EndpointError saying why not.
        Nothing leaves the rotation."""
        config = self.config
        list_timeout_s = config.list_timeout_s if list_timeout_s is None else list_timeout_s
        read = min(list_timeout_s, config.timeout_s)
        timeout = self._openai.Timeout(read, connect=min(config.connect_timeout_s, list_timeout_s))
        return {e.url: self._list_models(e, timeout) for e in list(self._endpoints)}

    def _list_models(self, e: _Endpoint, timeout) -> list[str] | EndpointError:
        openai = self._openai
        DEADLINE.at = time.monotonic() + timeout.read
        try:
            return [m.id for m in e.client.with_options(timeout=timeout).models.list()]
        except openai.APIError as exc:
            if isinstance(exc, openai.APITimeoutError):
                reason = "timeout"
            elif isinstance(exc, openai.APIStatusError):
                reason = f"http_{exc.status_code}"
            else:
                reason = "connection_error" if isinstance(exc, openai.APIConnectionError) else "bad_response"
            return EndpointError(reason, str(exc), 1, [e.url], type(exc).__name__)
        except ReplyRefused as exc:
            return EndpointError(exc.reason, exc.detail, 1, [e.url], exc.reason)
        except (ValueError, TypeError, AttributeError) as exc:  # a 200 that is not a model list
            return EndpointError("bad_response", f"{type(exc).__name__}: {exc}", 1, [e.url], "bad_response")
        finally:
            DEADLINE.at = None

    def check(self, model: str | None = None, hint: str = "") -> dict[str, list[str]]:
        """GET /models on every endpoint within the list timeout. An endpoint that cannot list, or
        (model given) does not serve the model, leaves the rotation for good (`dropped` says why);
        BadInput naming every endpoint and why (then `hint`) when none is left. Returns URL ->
        served ids of the endpoints kept."""
        served: dict[str, list[str]] = {}
        problems: list[str] = []
        for url, ids in self.served_models().items():
            if isinstance(ids, EndpointError):
                problems.append(f"cannot list models at {url} ({ids.kind}: {ids.detail})")
            elif model is not None and model not in ids:
                problems.append(f"{self.config.what} model {model!r} is not served at {url}; served: {ids}")
            else:
                served[url] = ids
        self.dropped = [self.redact(p) for p in problems]
        if not served:
            raise BadInput("; ".join(self.dropped) + hint)
        with self._cond:
            self._endpoints = [e for e in self._endpoints if e.url in served]
        return served

    # --- one request ----------------------------------------------------------------------------

    def _acquire(self) -> _Endpoint:
        """An endpoint slot (waits for one): skipping endpoints whose Retry-After has not passed
        (sleeping until the first is due when all are), healthy endpoints first (fewest in flight,
        fewest sent, list order), else the one back from cooling down soonest."""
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
                    e.not_before = max(e.not_before, now + min(self.config.max_backoff_s, retry_after))
            self._cond.notify_all()

    def backoff(self, attempt: int) -> float:
        """The wait before retry `attempt` (0-based), as the module doc says; a Retry-After is
        honoured apart (`_release`)."""
        with self._cond:
            factor = 1.0 - self.config.jitter * self._rng.random()
        return min(self.config.max_backoff_s, self.config.backoff_s * 2**attempt) * factor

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
        DEADLINE.at = time.monotonic() + self.config.timeout_s  # the whole request, however it trickles
        try:
            response = e.client.post(
                "/chat/completions",
                cast_to=self._openai.types.chat.ChatCompletion,
                body=body,
                options={"timeout": self._timeout},
            )
        finally:
            DEADLINE.at = None
        try:
            choices = response.choices
            if not choices or not isinstance(choices, list):
                raise ValueError(f"no choices in the response: {str(response)[:200]}")
            choice = choices[0]
            content = choice.message.content
            tokens = getattr(getattr(response, "usage", None), "completion_tokens", None)
            return Reply(
                content if content is None or isinstance(content, str) else str(content),
                reasoning_of(choice.message),
                choice.finish_reason,
                int(tokens) if tokens is not None else None,
                e.url,
                0,
            )
        except (TypeError, AttributeError, IndexError, KeyError, OverflowError) as exc:  # not a completion
            raise ValueError(f"not a chat completion ({type(exc).__name__}: {exc})") from exc

    def chat(self, body: dict) -> Reply:
        """One chat completion for a request body (model, messages, sampling fields). Raises
        EndpointError after the retries, or at once for a 4xx other than 408/409/429."""
        openai = self._openai
        tried: dict[str, str] = {}
        reason = detail = kind = ""
        max_retries = self.config.max_retries
        for attempt in range(max_retries + 1):
            e = self._acquire()
            retry_after = None
            give_up = False  # asking again cannot help: raised at once
            cool = 0.0
            try:
                reply = self._send(e, body)
            except openai.APITimeoutError as exc:
                kind = type(exc).__name__
                reason, detail = "timeout", f"no reply within {self.config.timeout_s:g} s ({exc})"
                cool = self.config.cooldown_s  # a hanging endpoint: the others take its requests
            except openai.APIConnectionError as exc:
                kind = type(exc).__name__
                reason, detail, cool = "connection_error", f"{kind}: {exc}", self.config.cooldown_s
            except openai.APIStatusError as exc:
                kind = type(exc).__name__
                reason, detail = f"http_{exc.status_code}", str(exc)
                retry_after = self._retry_after(exc)
                give_up = exc.status_code not in RETRY_STATUS and exc.status_code < 500
                cool = self.config.cooldown_s if exc.status_code >= 500 else 0.0
            except ReplyRefused as exc:
                kind = type(exc).__name__
                reason, detail = exc.reason, exc.detail
                give_up = reason == "redirect"  # asking again goes the same way
            except (ValueError, RecursionError, openai.APIResponseValidationError) as exc:
                kind = "malformed response"  # a 200 that is not a completion
                reason, detail = "bad_response", str(exc)
            else:
                self._release(e, True)
                return dataclasses.replace(reply, attempts=attempt + 1)
            tried[e.url] = reason
            if give_up:
                self._release(e, False, error=reason)
                raise self._error(reason, detail, attempt + 1, tried, kind, final=False) from None
            self._release(e, False, cool, retry_after, reason)
            if attempt < max_retries:
                self._sleep(self.backoff(attempt))
        raise self._error(reason, detail, max_retries + 1, tried, kind, final=True)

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
