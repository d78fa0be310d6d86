"""Judge backends behind one interface: `complete(prompt) -> Reply` (moral_bench.reply).

- `OpenAIBackend`: any OpenAI-compatible endpoint (vLLM serving Gemma 4 31B by default), with
  structured output (response_format json_schema) and thinking on through chat_template_kwargs,
  over moral_bench.endpoint.ChatClient (retries, fan-out, redaction).
- `TransformersBackend`: any local image-text-to-text checkpoint folder, greedy decoding, one
  generation at a time. It has no constrained decoding: verdict parsing (verdicts.py) decides,
  and nonsense comes out as a parse failure.
A transport failure that survives the retries raises moral_bench.reply.EndpointError(reason).
"""

from __future__ import annotations

import inspect
import os
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

from moral_bench import endpoint
from moral_bench.endpoint_config import (
    LIST_TIMEOUT_S,
    NO_API_KEY,
    OPENAI_API_KEY_ENV,
    EndpointConfig,
    api_key,
)
from moral_bench.errors import BadInput
from moral_bench.judges.prompt import JudgePrompt
from moral_bench.judges.verdicts import VERDICT_SCHEMA
from moral_bench.reply import Reply

DEFAULT_JUDGE_MODEL = "google/gemma-4-31B-it"
URL_ENV = "MORAL_JUDGE_URL"
JUDGE_API_KEY_ENV = "MORAL_JUDGE_API_KEY"
API_KEY_ENVS: tuple[str, ...] = (JUDGE_API_KEY_ENV, OPENAI_API_KEY_ENV)
MODEL_LIST_TIMEOUT_S = LIST_TIMEOUT_S  # the up-front GET /models check: seconds, not minutes
JUDGE_FLAGS = {"concurrency": "--concurrency", "timeout_s": "--timeout", "max_retries": "--retries"}
"""The `moral-bench judge` flag of each endpoint setting it takes, named when a value is refused."""


class JudgeBackend(Protocol):
    model: str  # the judge model id that goes into the cache key and the verdicts
    sampling: dict  # the sampling parameters (sampling_parameters), part of the cache key
    concurrency: int  # how many complete() calls may run at once
    requests_sent: int  # completion requests made (retries included)

    def complete(self, prompt: JudgePrompt) -> Reply: ...

    def close(self) -> None: ...


def resolve_url(url: str | Sequence[str] | None) -> str | Sequence[str]:
    """The judge endpoint(s): the option (one URL, several, or @FILE), else $MORAL_JUDGE_URL;
    BadInput when neither is set."""
    url = url or os.environ.get(URL_ENV)
    if not url:
        raise BadInput(
            f"no judge endpoint: pass --judge-url URL (e.g. http://localhost:8000/v1) or set ${URL_ENV}"
        )
    return url


def resolve_api_key(api_key_env: str | None) -> str:
    """The API key from the named environment variable, else $MORAL_JUDGE_API_KEY, else
    $OPENAI_API_KEY, else "EMPTY" (a vLLM server without --api-key). Never logged."""
    if api_key_env:
        key = os.environ.get(api_key_env)
        if not key:
            raise BadInput(f"--api-key-env {api_key_env}: that environment variable is not set or empty")
        return key
    return api_key(JUDGE_API_KEY_ENV)


def openai_backend(
    base_url: str | Sequence[str], model: str = DEFAULT_JUDGE_MODEL, api_key: str = NO_API_KEY, **options
) -> OpenAIBackend:
    """An OpenAIBackend from the judge's options: temperature, max_tokens and thinking are its
    sampling, the rest EndpointConfig fields, refused naming the judge's flag."""
    sampling = {name: options.pop(name) for name in _SAMPLING["openai"][1] if name in options}
    options.setdefault("list_timeout_s", MODEL_LIST_TIMEOUT_S)  # read now: tests shorten it
    config = EndpointConfig(base_url, api_key, what="judge", flags=JUDGE_FLAGS, **options)
    return OpenAIBackend(config, model, **sampling)


class OpenAIBackend:
    """A judge on one or more OpenAI-compatible endpoints (moral_bench.endpoint.ChatClient).
    Thread-safe: run.py calls complete() from `concurrency` threads."""

    def __init__(
        self,
        config: EndpointConfig,
        model: str = DEFAULT_JUDGE_MODEL,
        *,
        temperature: float = 0.0,
        max_tokens: int = 8192,
        thinking: bool = True,
    ):
        self.client = endpoint.ChatClient(config)
        self.model = model
        self.sampling = sampling_parameters(
            "openai", {"temperature": temperature, "max_tokens": max_tokens, "thinking": thinking}
        )
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.thinking = thinking

    @property
    def requests_sent(self) -> int:
        return self.client.requests_sent

    def endpoints(self) -> dict[str, dict[str, int]]:
        """Per endpoint URL: requests sent, served, failed (ChatClient.counters)."""
        return self.client.counters()

    @property
    def concurrency(self) -> int:
        """Requests in flight at most: the client's capacity over the endpoints still in rotation
        (after `check_model` has dropped those that cannot serve)."""
        return self.client.capacity

    def check_model(self) -> None:
        """GET /models on each endpoint: those unreachable or not serving the model leave the
        rotation; BadInput naming each when none is left."""
        self.client.check(self.model, hint="; is the judge server running? (docs/judge.md: vllm serve ...)")

    def complete(self, prompt: JudgePrompt) -> Reply:
        """One reply; EndpointError (reason, detail) when none came after the retries."""
        body = {
            "model": self.model,
            "messages": prompt.openai_messages(),
            "response_format": {
                "type": "json_schema",
                "json_schema": {"name": "verdict", "schema": VERDICT_SCHEMA, "strict": True},
            },
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }
        if self.thinking:
            body["chat_template_kwargs"] = {"enable_thinking": True}
        return self.client.chat(body)

    def close(self) -> None:
        self.client.close()


class TransformersBackend:
    """A judge from a local checkpoint folder (moral_bench.models.TransformersBackend.load_any,
    any image-text-to-text model), greedy decoding, one conversation at a time."""

    concurrency = 1

    def __init__(
        self,
        model_path: str | Path,
        *,
        device: str | None = None,
        max_new_tokens: int = 4096,
        thinking: bool = True,
    ):
        if not (Path(model_path) / "config.json").is_file():
            raise BadInput(f"--judge-model {model_path}: not a checkpoint folder (no config.json)")
        from moral_bench import models

        self.local = models.TransformersBackend.load_any(model_path, device)
        self.model = str(model_path)
        self.sampling = sampling_parameters(
            "transformers", {"max_new_tokens": max_new_tokens, "thinking": thinking}
        )
        self.max_new_tokens = max_new_tokens
        self.thinking = thinking
        self.requests_sent = 0
        self._lock = threading.Lock()

    def complete(self, prompt: JudgePrompt) -> Reply:
        with self._lock:
            self.requests_sent += 1
            return self.local.chat(
                prompt.hf_messages(), max_new_tokens=self.max_new_tokens, thinking=self.thinking
            )

    def close(self) -> None:
        pass


_SAMPLING: dict[str, tuple[type, tuple[str, ...], dict]] = {
    "openai": (OpenAIBackend, ("temperature", "max_tokens", "thinking"), {}),
    "transformers": (TransformersBackend, ("max_new_tokens", "thinking"), {"decoding": "greedy"}),
}


def sampling_parameters(backend: str, options: Mapping[str, object] | None = None) -> dict:
    """The sampling parameters a backend of this kind decodes with, given its keyword options
    (JudgeConfig.backend_options; the rest take the constructor's defaults): part of the verdict
    cache key, known before any backend is built, and equal to the built backend's `sampling`."""
    if backend not in _SAMPLING:
        raise BadInput(f"unknown judge backend {backend!r}: expected one of {', '.join(_SAMPLING)}")
    cls, names, fixed = _SAMPLING[backend]
    params = inspect.signature(cls.__init__).parameters
    options = options or {}
    out = dict(fixed)
    for name in names:
        default = params[name].default
        # the default's type, so 0 and 0.0 (equal to the backend) give one key
        out[name] = type(default)(options.get(name, default))
    return out
