"""What a model call gives back, whoever answers it: the one reply type and the one transport
error of the package (the OpenAI-compatible client in moral_bench.endpoint and the local
Transformers backend in moral_bench.models both answer with a `Reply`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Reply:
    """One model answer: the content, the separated reasoning trace (or None), the finish reason
    ("stop" | "length", or a server's own), generated tokens (None when a server sent no usage),
    which endpoint served it ("" for a local model) and how many requests it took (1: the first
    try)."""

    content: str | None
    reasoning: str | None
    finish_reason: str | None
    completion_tokens: int | None = None
    endpoint: str = ""
    attempts: int = 1


class EndpointError(RuntimeError):
    """No completion: `reason` is a short code (http_429, http_503, http_400, timeout,
    connection_error, bad_response, redirect), `detail` the last error (key redacted), `attempts` the
    requests made, `endpoints` the URLs tried, `kind` the last exception's class name
    (InternalServerError, APITimeoutError, ...)."""

    def __init__(
        self, reason: str, detail: str, attempts: int = 1, endpoints: Sequence[str] = (), kind: str = ""
    ):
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
