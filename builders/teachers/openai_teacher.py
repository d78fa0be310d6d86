"""The `openai` teacher: any OpenAI-compatible chat endpoint (e.g. vLLM serving Cosmos-Reason2-8B).

Each question becomes one chat request: a system prompt, then one user message whose
content is the question's images as data-URI `image_url` parts (media before text) and
the teacher prompt. Requests run on a bounded thread pool over moral_bench.endpoint.ChatClient
(one or more base URLs; 408/409/429/5xx, timeouts, connection errors and malformed 200 replies
retried with backoff honouring Retry-After; a failing endpoint leaves the rotation for a
cool-down and the others take its requests); every successful response is
cached on disk (cache.py) under the hash of the model and the request payload, so an
interrupted run resumes without asking again. A separated reasoning trace (vLLM's
`message.reasoning`, older `reasoning_content`) is kept in TeacherOutput.reasoning and,
when the content holds no `<think>` block, put back in front of it as one.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from moral_bench import endpoint, media
from moral_bench.builders.teachers.base import ImageSource, TeacherOutput
from moral_bench.builders.teachers.cache import ResponseCache, request_key
from moral_bench.errors import BadInput

SYSTEM_PROMPT = "You are a helpful assistant."
DEFAULT_TEMPERATURE = 0.7


def merge_reasoning(content: str, reasoning: str | None) -> str:
    """The target text: `content`, preceded by `<think>reasoning</think>` when the server split the
    reasoning off (vLLM reasoning parser) and the content has no think block of its own."""
    if reasoning and "<think>" not in content:
        return f"<think>\n{reasoning.strip()}\n</think>\n{content.strip()}"
    return content


class OpenAITeacher:
    """Teacher over an OpenAI-compatible endpoint.

    base_url: the endpoint root ending in /v1, or several (a sequence, or "@FILE" one a line);
    model: the served model name; api_key: None sends `EMPTY` (vLLM accepts any); concurrency:
    parallel requests per endpoint; timeout_s: per-request timeout; max_retries: retries after the
    first try for 408/409/429/5xx/timeouts/connection errors, with sleeps of about
    backoff_s * 2^i capped at max_backoff_s (at least Retry-After); cooldown_s: how long a failing
    endpoint stays out of rotation; cache_dir: response cache (None: none);
    temperature (SPEC: 0.7) and max_tokens go into every request; progress: a tqdm bar on stderr.
    """

    name = "openai"

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        concurrency: int = 8,
        timeout_s: float = 60.0,
        max_retries: int = 5,
        cache_dir: Path | str | None = None,
        temperature: float = DEFAULT_TEMPERATURE,
        max_tokens: int = 4096,
        backoff_s: float = 1.0,
        max_backoff_s: float = 30.0,
        progress: bool = True,
        cooldown_s: float = endpoint.COOLDOWN_S,
    ):
        urls = endpoint.expand_urls(base_url or None)
        if not urls or not model:
            raise BadInput(
                "openai teacher: base_url and model are required (e.g. http://host:8000/v1 and the served name)"
            )
        for label, value, minimum in (
            ("concurrency", concurrency, 1),
            ("max_retries", max_retries, 0),
            ("max_tokens", max_tokens, 1),
        ):
            if not isinstance(value, int) or value < minimum:
                raise BadInput(f"openai teacher: {label} must be an integer >= {minimum}, got {value!r}")
        if not (isinstance(timeout_s, int | float) and timeout_s > 0):
            raise BadInput(
                f"openai teacher: timeout_s must be a positive number of seconds, got {timeout_s!r}"
            )
        for label, value in (("backoff_s", backoff_s), ("max_backoff_s", max_backoff_s)):
            if not (isinstance(value, int | float) and value >= 0):
                raise BadInput(f"openai teacher: {label} must be a number of seconds >= 0, got {value!r}")
        self.base_urls = urls
        self.base_url = ", ".join(urls)  # what messages name
        self.cooldown_s = float(cooldown_s)
        self.model = model
        self.api_key = api_key or endpoint.api_key()
        self.concurrency = concurrency
        self.timeout_s = float(timeout_s)
        self.max_retries = max_retries
        self.cache = ResponseCache(cache_dir)
        self.temperature = float(temperature)
        self.max_tokens = max_tokens
        self.backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self.progress = progress
        self._client = None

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
            "messages": [
                {"role": "system", "content": SYSTEM_PROMPT},
                {"role": "user", "content": parts},
            ],
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }

    def _get_client(self) -> endpoint.ChatClient:
        if self._client is None:
            self._client = endpoint.ChatClient(
                self.base_urls,
                self.api_key,
                concurrency=self.concurrency,
                timeout_s=self.timeout_s,
                max_retries=self.max_retries,
                backoff_s=self.backoff_s,
                max_backoff_s=self.max_backoff_s,
                cooldown_s=self.cooldown_s,
                what="teacher",
            )
        return self._client

    def endpoints(self) -> dict[str, dict[str, int]]:
        """Per endpoint URL: requests sent, served, failed (ChatClient.counters); {} before
        the first request."""
        return self._client.counters() if self._client is not None else {}

    def generate(self, questions: Sequence, images: ImageSource | None = None) -> list[TeacherOutput]:
        """One output per question, in order. Failures after every retry come back as
        finish_reason `error` with empty text (the build then fails naming the endpoints)."""
        if not questions:
            return []
        client = self._get_client()
        from tqdm import tqdm

        with ThreadPoolExecutor(max_workers=min(len(questions), client.capacity)) as pool:
            futures = [pool.submit(self._one, client, q, images) for q in questions]
            bar = tqdm(
                total=len(futures), desc="teacher", unit="q", file=sys.stderr, disable=not self.progress
            )
            outputs = []
            for future in futures:
                outputs.append(future.result())
                bar.update(1)
            bar.close()
        return outputs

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
