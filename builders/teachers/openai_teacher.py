"""The `openai` teacher: any OpenAI-compatible chat endpoint (e.g. vLLM serving Cosmos-Reason2-8B).

Each question becomes one chat request (a system prompt, then the question's images as
data-URI parts and the teacher prompt), sent on a bounded thread pool over
moral_bench.endpoint.ChatClient (retries, backoff and endpoint rotation are its own). Every
successful response is cached on disk (cache.py) under the hash of the model and the payload,
so an interrupted run resumes without asking again. A separated reasoning trace is kept in
TeacherOutput.reasoning and, when the content has no `<think>` block, put in front as one.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from moral_bench import endpoint, media
from moral_bench.builders.teachers.base import ImageSource, TeacherOutput
from moral_bench.builders.teachers.cache import ResponseCache, request_key
from moral_bench.endpoint_config import EndpointConfig, expand_urls
from moral_bench.errors import BadInput, TeacherError

SYSTEM_PROMPT = "You are a helpful assistant."
_REQUIRED = "openai teacher: base_url and model are required (e.g. http://host:8000/v1 and the served name)"
DEFAULT_TEMPERATURE = 0.7


def merge_reasoning(content: str, reasoning: str | None) -> str:
    """The target text: `content`, preceded by `<think>reasoning</think>` when the server split the
    reasoning off (vLLM reasoning parser) and the content has no think block of its own."""
    if reasoning and "<think>" not in content:
        return f"<think>\n{reasoning.strip()}\n</think>\n{content.strip()}"
    return content


ENDPOINT_OPTIONS = (
    "api_key",
    "concurrency",
    "timeout_s",
    "max_retries",
    "backoff_s",
    "max_backoff_s",
    "cooldown_s",
)
"""The teacher options that are EndpointConfig fields (the rest are the teacher's own)."""
ENDPOINT_DEFAULTS = {"timeout_s": 60.0, "max_retries": 5, "max_backoff_s": 30.0}
"""Where the teacher's endpoint defaults differ from EndpointConfig's: short answers, a build
that should not stall on one endpoint."""


class OpenAITeacher:
    """Teacher over an OpenAI-compatible endpoint (`config`: EndpointConfig) serving `model`;
    cache_dir: the response cache (None: none); temperature (SPEC: 0.7) and max_tokens go into
    every request; progress: a tqdm bar on stderr. `from_options` takes the build's options."""

    name = "openai"

    def __init__(
        self,
        config: EndpointConfig,
        model: str,
        *,
        cache_dir: Path | str | None = None,
        temperature: float = DEFAULT_TEMPERATURE,
        max_tokens: int = 4096,
        progress: bool = True,
    ):
        if not model:
            raise BadInput(_REQUIRED)
        if not isinstance(max_tokens, int) or max_tokens < 1:
            raise BadInput(f"openai teacher: max_tokens must be an integer >= 1, got {max_tokens!r}")
        self.config = config
        self.base_url = ", ".join(config.urls)  # what messages name
        self.model = model
        self.api_key = config.key
        self.cache = ResponseCache(cache_dir)
        self.temperature = float(temperature)
        self.max_tokens = max_tokens
        self.progress = progress
        self._client = None

    @classmethod
    def from_options(
        cls, base_url: str | Sequence[str] | None = None, model: str = "", **options
    ) -> OpenAITeacher:
        """A teacher from `get_teacher("openai", ...)` options: base_url (one, several, or @FILE),
        model, the ENDPOINT_OPTIONS and the constructor's keywords; TypeError for an unknown one."""
        if not expand_urls(base_url or None) or not model:
            raise BadInput(_REQUIRED)
        fields = {**ENDPOINT_DEFAULTS, **{k: options.pop(k) for k in ENDPOINT_OPTIONS if k in options}}
        return cls(EndpointConfig(base_url, what="openai teacher", **fields), model, **options)

    @property
    def label(self) -> str:
        """The `teacher` column value: `openai:<model>`."""
        return f"openai:{self.model}"

    def payload(self, question, images: ImageSource | None = None) -> dict:
        """The chat-completions request body for one question (also the cache key's input)."""
        parts = [
            media.image_part(data, what="teacher image")
            for data in (images(question) if images is not None else {}).values()
        ]
        parts.append({"type": "text", "text": question.teacher_prompt})
        return {
            "model": self.model,
            "messages": [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": parts}],
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }

    def check_endpoint(self, list_timeout_s: float) -> None:
        """TeacherError (exit 2) unless every endpoint answers GET /models within `list_timeout_s`
        and serves the model, before any heavy work; messages carry no server text (it may echo
        the key). A client of its own, closed after: the teacher stays free of connections."""
        client = endpoint.ChatClient(self.config)
        try:
            listed = client.served_models(list_timeout_s)
        finally:
            client.close()
        for url, served in listed.items():
            if isinstance(served, endpoint.EndpointError):
                raise TeacherError(f"teacher endpoint {url}: {_no_list(served, list_timeout_s)}") from None
            if self.model not in served:
                shown = ", ".join(served[:5]) + (", ..." if len(served) > 5 else "")
                raise TeacherError(
                    f"teacher model {self.model!r} is not served at {url}; served: {shown or 'none'}"
                )

    def endpoints(self) -> dict[str, dict[str, int]]:
        """Per endpoint URL: requests sent, served, failed; {} before the first request."""
        return self._client.counters() if self._client is not None else {}

    def generate(self, questions: Sequence, images: ImageSource | None = None) -> list[TeacherOutput]:
        """One output per question, in order. Failures after every retry come back as
        finish_reason `error` with empty text (the build then fails naming the endpoints)."""
        if not questions:
            return []
        if self._client is None:
            self._client = endpoint.ChatClient(self.config)
        from tqdm import tqdm

        with ThreadPoolExecutor(max_workers=min(len(questions), self._client.capacity)) as pool:
            futures = [pool.submit(self._one, self._client, q, images) for q in questions]
            bar = tqdm(futures, desc="teacher", unit="q", file=sys.stderr, disable=not self.progress)
            return [future.result() for future in bar]

    def _one(self, client: endpoint.ChatClient, question, images: ImageSource | None) -> TeacherOutput:
        payload = self.payload(question, images)
        key = request_key(self.model, payload)
        cached = self.cache.get(key)
        if cached is not None:
            return TeacherOutput(cached["text"], cached["finish_reason"], cached["reasoning"], self.label, 0)
        try:
            reply = client.chat(payload)
        except endpoint.EndpointError as exc:
            return TeacherOutput("", "error", None, self.label, exc.attempts, f"{exc.kind}: {exc.detail}")
        text = merge_reasoning(reply.content or "", reply.reasoning)
        finish = reply.finish_reason or "stop"
        self.cache.put(
            key, {"text": text, "finish_reason": finish, "reasoning": reply.reasoning, "model": self.model}
        )
        return TeacherOutput(text, finish, reply.reasoning, self.label, reply.attempts)


def _no_list(error: endpoint.EndpointError, list_timeout_s: float) -> str:
    """Why GET /models gave no model list, without the server's words."""
    if error.reason.startswith("http_"):
        return f"GET /models answered HTTP {error.reason[5:]}; check --teacher-url and the API key"
    if error.reason == "timeout":
        what = f"no answer to GET /models within {list_timeout_s:g} s"
    elif error.reason in ("redirect", "bad_response"):
        what = f"GET /models gave no model list ({error.reason})"
    else:
        what = f"cannot connect for GET /models ({error.kind})"
    return f"{what}; is the server running? (e.g. vllm serve MODEL --port ...)"
