"""Judge endpoints: the model-list check fails within seconds, and an API key a server echoes
back never reaches a message or verdicts.jsonl (a key is a secret: redacted wherever text is shown or kept)."""

from __future__ import annotations

import json
import socket
import time

import pytest

from moral_bench.errors import BadInput
from moral_bench.judges import backends
from moral_bench.judges.backends import openai_backend
from moral_bench.judges.prompt import build_prompt
from moral_bench.reply import EndpointError
from tests.fake_openai import FakeOpenAI, Reply
from tests.test_judge_prompt import record

KEY = "sk-live-0123456789abcdef"


def test_a_judge_server_that_never_answers_fails_the_model_check_within_seconds(monkeypatch):
    monkeypatch.setattr(backends, "MODEL_LIST_TIMEOUT_S", 0.5)
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)  # connections are accepted by the kernel; nobody answers
        url = f"http://127.0.0.1:{server.getsockname()[1]}/v1"
        judge = openai_backend(url, "m", timeout_s=600.0)  # the completion timeout stays long
        started = time.monotonic()
        with pytest.raises(BadInput, match=f"cannot list models at {url} \\(APITimeoutError"):
            judge.check_model()
        assert time.monotonic() - started < 5.0
        judge.close()


@pytest.mark.parametrize("status", [400, 503])
def test_an_echoed_api_key_is_redacted_from_judge_errors(status):
    body = json.dumps({"error": {"message": f"bad request; headers were Authorization: Bearer {KEY}"}})
    with FakeOpenAI(lambda request, index: Reply(status=status, body=body)) as server:
        judge = openai_backend(server.base_url, "fake-model", api_key=KEY, max_retries=0)
        with pytest.raises(EndpointError) as info:
            judge.complete(build_prompt(record(), "x"))
        judge.close()
    assert info.value.reason == f"http_{status}"
    assert KEY not in str(info.value) and "Bearer ***" in info.value.detail
