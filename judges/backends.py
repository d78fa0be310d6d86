"""Judge backends behind one interface: `complete(prompt) -> Completion`.

- `OpenAIBackend`: any OpenAI-compatible endpoint (vLLM serving Gemma 4 31B by default).
  Structured output (response_format json_schema), thinking switched on through
  chat_template_kwargs, the separated reasoning read from message.reasoning (vLLM's reasoning
  parser; older servers: reasoning_content). Transport is moral_bench.endpoint.ChatClient:
  one or more URLs, at most `concurrency` requests in flight per endpoint, retries with
  backoff on 408/409/429/5xx (Retry-After honoured), timeouts, connection errors and
  unparseable bodies, failing endpoints taken out of rotation, the API key redacted.
- `TransformersBackend`: any local image-text-to-text checkpoint folder, greedy decoding,
  one generation at a time. It has no constrained decoding: verdict parsing (verdicts.py)
  decides, and nonsense comes out as a parse failure.
A transport failure that survives the retries raises JudgeTransportError(reason).
"""

from __future__ import annotations

import inspect
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from moral_bench import endpoint
from moral_bench.errors import BadInput, require
from moral_bench.judges.prompt import JudgePrompt
from moral_bench.judges.verdicts import VERDICT_SCHEMA

DEFAULT_JUDGE_MODEL = "google/gemma-4-31B-it"
URL_ENV = "MORAL_JUDGE_URL"
JUDGE_API_KEY_ENV = "MORAL_JUDGE_API_KEY"
API_KEY_ENVS: tuple[str, ...] = (JUDGE_API_KEY_ENV, endpoint.OPENAI_API_KEY_ENV)
NO_API_KEY = endpoint.NO_API_KEY


@dataclass(frozen=True)
class Completion:
    content: str | None
    reasoning: str | None
    finish_reason: str | None


MODEL_LIST_TIMEOUT_S = endpoint.LIST_TIMEOUT_S  # the up-front GET /models check: seconds, not minutes


class JudgeTransportError(RuntimeError):
    """No completion after the retries; `reason` is a short code (http_429, http_503, timeout,
    connection_error, bad_response, http_400, ...) and `detail` the last error message."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class JudgeBackend(Protocol):
    model: str  # the judge model id that goes into the cache key and the verdicts
    sampling: dict  # the sampling parameters (sampling_parameters), part of the cache key
    concurrency: int  # how many complete() calls may run at once
    requests_sent: int  # completion requests made (retries included)

    def complete(self, prompt: JudgePrompt) -> Completion: ...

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
    return endpoint.api_key(JUDGE_API_KEY_ENV)


class OpenAIBackend:
    """A judge on one or more OpenAI-compatible endpoints: a thin adapter over
    moral_bench.endpoint.ChatClient (retries, Retry-After, per-endpoint bounds, fan-out,
    redaction). Thread-safe: run.py calls complete() from `concurrency` threads, the per-endpoint
    concurrency times the number of endpoints."""

    def __init__(
        self,
        base_url: str | Sequence[str],
        model: str = DEFAULT_JUDGE_MODEL,
        api_key: str = NO_API_KEY,
        *,
        concurrency: int = 8,
        timeout_s: float = 600.0,
        max_retries: int = 4,
        backoff_s: float = 1.0,
        max_backoff_s: float = 60.0,
        temperature: float = 0.0,
        max_tokens: int = 8192,
        thinking: bool = True,
        cooldown_s: float = endpoint.COOLDOWN_S,
    ):
        if concurrency < 1:
            raise BadInput(f"--concurrency must be >= 1, got {concurrency}")
        if timeout_s <= 0:
            raise BadInput(f"--timeout must be > 0 seconds, got {timeout_s}")
        self.client = endpoint.ChatClient(
            base_url,
            api_key,
            concurrency=concurrency,
            timeout_s=timeout_s,
            connect_timeout_s=endpoint.CONNECT_TIMEOUT_S,
            list_timeout_s=MODEL_LIST_TIMEOUT_S,  # read now: tests shorten it
            max_retries=max_retries,
            backoff_s=backoff_s,
            max_backoff_s=max_backoff_s,
            cooldown_s=cooldown_s,
            what="judge",
        )
        self.model = model
        self.sampling = sampling_parameters(
            "openai", {"temperature": temperature, "max_tokens": max_tokens, "thinking": thinking}
        )
        self.base_url = ", ".join(self.client.urls)
        self.timeout_s = timeout_s
        self.max_retries = max_retries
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

    def request_body(self, prompt: JudgePrompt) -> dict:
        """The JSON body of one chat-completions request."""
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
        return body

    def complete(self, prompt: JudgePrompt) -> Completion:
        try:
            reply = self.client.chat(self.request_body(prompt))
        except endpoint.EndpointError as exc:
            raise JudgeTransportError(exc.reason, exc.detail) from None
        return Completion(reply.content, reply.reasoning, reply.finish_reason)

    def close(self) -> None:
        self.client.close()


def _load_processor(path: Path):
    """AutoProcessor for the checkpoint; for a Qwen3-VL folder whose processor cannot load
    (Qwen3VLProcessor wants a video processor, which needs torchvision), the project's
    image-only Qwen3-VL processor (moral_bench.models)."""
    transformers = require("transformers", "train")
    processor = transformers.AutoProcessor.from_pretrained(path)
    if hasattr(processor, "image_processor"):
        return processor
    # AutoProcessor fell back to the bare tokenizer: the folder's processor class is not importable.
    config = transformers.AutoConfig.from_pretrained(path)
    if config.model_type not in ("qwen3_vl", "qwen3_vl_moe"):
        raise BadInput(f"{path}: no image processor could be loaded for model type {config.model_type!r}")
    from moral_bench.models import load_processor

    return load_processor(path)


class TransformersBackend:
    """A judge from a local checkpoint folder (AutoModelForImageTextToText), greedy decoding."""

    concurrency = 1

    def __init__(
        self,
        model_path: str | Path,
        *,
        device: str | None = None,
        max_new_tokens: int = 4096,
        thinking: bool = True,
    ):
        path = Path(model_path)
        if not (path / "config.json").is_file():
            raise BadInput(f"--judge-model {model_path}: not a checkpoint folder (no config.json)")
        torch = require("torch", "train")
        transformers = require("transformers", "train")
        self.model = str(model_path)
        self.sampling = sampling_parameters(
            "transformers", {"max_new_tokens": max_new_tokens, "thinking": thinking}
        )
        self.max_new_tokens = max_new_tokens
        self.thinking = thinking
        self.requests_sent = 0
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self._torch = torch
        self._lock = threading.Lock()
        self.processor = _load_processor(path)
        self.network = transformers.AutoModelForImageTextToText.from_pretrained(path, dtype="auto").to(
            self.device
        )
        self.network.eval()

    def _split_reasoning(self, new_ids, prompt_ids) -> tuple[str, str | None]:
        tokenizer = getattr(self.processor, "tokenizer", self.processor)
        if getattr(tokenizer, "response_template", None) is not None:
            # The checkpoint ships its own response parser (e.g. Gemma 4's thinking channel).
            parsed = self.processor.parse_response(new_ids, prefix=prompt_ids)
            thinking = parsed.get("thinking") or parsed.get("reasoning_content") or parsed.get("reasoning")
            return parsed.get("content") or "", thinking
        text = self.processor.decode(new_ids, skip_special_tokens=True)
        if "</think>" in text:
            reasoning, _, content = text.partition("</think>")
            return content.strip(), reasoning.replace("<think>", "", 1).strip()
        return text, None

    def complete(self, prompt: JudgePrompt) -> Completion:
        with self._lock:
            self.requests_sent += 1
            inputs = self.processor.apply_chat_template(
                prompt.hf_messages(),
                add_generation_prompt=True,
                tokenize=True,
                return_dict=True,
                return_tensors="pt",
                # control tokens inside the texts (a candidate writing <|im_end|>) stay plain text
                sanitize_control_tokens=True,
                enable_thinking=self.thinking,
            ).to(self.device)
            with self._torch.inference_mode():
                output = self.network.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False)
            prompt_len = inputs["input_ids"].shape[1]
            new_ids = output[0, prompt_len:].tolist()
            content, reasoning = self._split_reasoning(new_ids, inputs["input_ids"][0].tolist())
            eos = self.network.generation_config.eos_token_id
            eos_ids = set(eos if isinstance(eos, list) else [eos])
            finished = bool(new_ids) and new_ids[-1] in eos_ids
            return Completion(content, reasoning, "stop" if finished else "length")

    def close(self) -> None:
        pass


_SAMPLING: dict[str, tuple[type, tuple[str, ...], dict]] = {
    "openai": (OpenAIBackend, ("temperature", "max_tokens", "thinking"), {}),
    "transformers": (TransformersBackend, ("max_new_tokens", "thinking"), {"decoding": "greedy"}),
}


def sampling_parameters(backend: str, options: Mapping[str, object] | None = None) -> dict:
    """The sampling parameters a backend of this kind decodes with, given its keyword options
    (JudgeConfig.backend_options; the rest take the constructor's defaults): part of the verdict
    cache key, known before any backend is built, and equal to the built backend's `sampling`.
    openai: temperature, max_tokens, thinking; transformers: greedy, max_new_tokens, thinking."""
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
