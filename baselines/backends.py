"""Generation backends for conditions A-D: local transformers (the core's
moral_bench.models.TransformersBackend), or any OpenAI-compatible endpoint (images as data URIs).
Both decode greedily with repetition penalty 1.3 (SPEC section 12) and answer each ModelInput
with one moral_bench.reply.Reply.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

from moral_bench import endpoint, media
from moral_bench.baselines.conditions import ModelInput
from moral_bench.endpoint_config import EndpointConfig
from moral_bench.errors import BadInput
from moral_bench.models import REPETITION_PENALTY, LoadInfo, TransformersBackend
from moral_bench.reply import Reply

BACKENDS: tuple[str, ...] = ("transformers", "openai")
PREDICT_FLAGS = {"urls": "--base-url"}
"""The `moral-bench predict` flag of each endpoint setting it takes, named when a value is refused."""


class OpenAIBackend:
    """Generation over one or more OpenAI-compatible chat endpoints (e.g. `vllm serve
    nvidia/Cosmos-Reason2-2B`): a thin adapter over moral_bench.endpoint.ChatClient (concurrency,
    retries, fan-out). Temperature 0, repetition_penalty 1.3 in the body (vLLM's sampling
    parameter); the endpoints are checked up front, BadInput when none answers."""

    name = "openai"

    def __init__(self, model: str, config: EndpointConfig):
        start = time.perf_counter()
        self.client = endpoint.ChatClient(config)
        self.base_url = ", ".join(self.client.urls)
        try:
            self.client.check()
        except BadInput as exc:
            raise BadInput(f"cannot reach {self.base_url}: {exc}; is the server running?") from None
        self.model_name = model
        self.load_info = LoadInfo(
            load_s=time.perf_counter() - start, device="remote", extra={"base_url": self.base_url}
        )

    @classmethod
    def connect(cls, model: str, base_url: str | Sequence[str] | None, **settings) -> OpenAIBackend:
        """The backend for `--backend openai --base-url URL`: an EndpointConfig of these
        settings (EndpointConfig fields; the key from $OPENAI_API_KEY)."""
        if not base_url:
            raise BadInput("--backend openai needs --base-url (e.g. http://127.0.0.1:8000/v1)")
        return cls(model, EndpointConfig(base_url, what="predict", flags=PREDICT_FLAGS, **settings))

    def endpoints(self) -> dict[str, dict[str, int]]:
        """Per endpoint URL: requests sent, served, failed (ChatClient.counters)."""
        return self.client.counters()

    def _one(self, item: ModelInput, max_new_tokens: int) -> Reply:
        parts = [media.image_part(image.data, image.mime) for image in item.images]
        body = {
            "model": self.model_name,
            "messages": item.messages(parts),
            "temperature": 0.0,
            "max_tokens": max_new_tokens,
            "repetition_penalty": REPETITION_PENALTY,
        }
        try:
            reply = self.client.chat(body)
        except endpoint.EndpointError as exc:
            raise BadInput(f"record {item.id}: no reply from {self.base_url}: {exc}") from None
        return dataclasses.replace(
            reply,
            content=reply.content or "",
            finish_reason="length" if reply.finish_reason == "length" else "stop",
            completion_tokens=reply.completion_tokens or 0,
        )

    def generate(self, inputs: list[ModelInput], max_new_tokens: int) -> list[Reply]:
        return self.client.map(lambda item: self._one(item, max_new_tokens), inputs)

    def peak_memory_bytes(self) -> int | None:
        return None  # the server's memory is not ours to measure


def make_backend(
    backend: str, model: str, base_url: str | Sequence[str] | None = None
) -> TransformersBackend | OpenAIBackend:
    """A backend by name (one of BACKENDS, as PredictConfig checked) for a model path/id (base_url:
    one URL or several)."""
    if backend == "openai":
        return OpenAIBackend.connect(model, base_url)
    return TransformersBackend.load(model)
