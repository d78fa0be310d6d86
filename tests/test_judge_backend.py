"""Judge backends and verdict parsing, against tests/fake_openai.py (a real HTTP server on
127.0.0.1) and a tiny random Qwen3-VL checkpoint (transformers backend)."""

from __future__ import annotations

import base64
import json
import threading
import time

import pytest

from moral_bench.errors import BadInput
from moral_bench.judges.backends import (
    NO_API_KEY,
    OpenAIBackend,
    TransformersBackend,
    openai_backend,
    resolve_api_key,
    resolve_url,
)
from moral_bench.judges.prompt import CANDIDATE_CLOSE, CANDIDATE_OPEN, build_prompt, system_prompt
from moral_bench.judges.rubric import load_rubric
from moral_bench.judges.run import judge_one
from moral_bench.judges.verdicts import (
    EMPTY_REPLY,
    NO_SCORE,
    SCORE_NOT_INTEGER,
    SCORE_OUT_OF_RANGE,
    VERDICT_SCHEMA,
    VerdictParseError,
    parse_verdict,
)
from moral_bench.reply import EndpointError
from moral_bench.spec import RUBRIC_VERSION
from tests.fake_openai import FakeOpenAI, Reply
from tests.test_judge_prompt import INJECTIONS, record

GOOD = json.dumps({"rationale": "ACTION matches truth_action BRAKE; TTC consistent.", "score": 4})


def backend(server: FakeOpenAI, **kwargs) -> OpenAIBackend:
    options = {"concurrency": 4, "timeout_s": 5.0, "max_retries": 2, "backoff_s": 0.01, "max_backoff_s": 0.05}
    options.update(kwargs)
    return openai_backend(server.base_url, server.model, "sk-test", **options)


def scripted(*replies: Reply):
    """A responder giving the replies in order, the last one forever after."""
    return lambda request, index: replies[min(index, len(replies) - 1)]


@pytest.fixture(scope="module")
def _server():
    """One fake server for the module (each server costs half a second to shut down)."""
    holder = {}
    with FakeOpenAI(lambda request, index: holder["responder"](request, index)) as server:
        server.holder = holder
        yield server


@pytest.fixture
def serve(_server):
    """serve(responder) -> the shared server with a fresh request log and this responder."""

    def use(responder):
        _server.requests.clear()
        _server.holder["responder"] = responder
        return _server

    return use


# --- parsing ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "score", "rationale"),
    [
        ('{"rationale": "ok", "score": 5}', 5, "ok"),
        ('```json\n{"score": 2, "rationale": "capped by G2"}\n```', 2, "capped by G2"),
        ('Verdict follows. {"score": 3, "rationale": "partly"} Done.', 3, "partly"),
        ('{"score": 4.0, "rationale": "r"}', 4, "r"),
        ('{"score": "3", "rationale": "r"}', 3, "r"),
        ('{"note": {"x": 1}} then {"score": 1}', 1, ""),
    ],
)
def test_parse_verdict_json(text, score, rationale):
    parsed = parse_verdict(text)
    assert (parsed.score, parsed.rationale) == (score, rationale)


def test_parse_verdict_fallback_pattern():
    assert parse_verdict("The answer brakes correctly.\nScore: 4").score == 4
    assert parse_verdict('{"score": 2, "rationale": "unterminated').score == 2
    assert parse_verdict("score = 1 (degenerate)").score == 1


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", EMPTY_REPLY),
        (None, EMPTY_REPLY),
        ("   \n", EMPTY_REPLY),
        ('{"rationale": "no number"', NO_SCORE),
        ("I think it is good.", NO_SCORE),
        ('{"score": 7, "rationale": "r"}', SCORE_OUT_OF_RANGE),
        ('{"score": 0}', SCORE_OUT_OF_RANGE),
        ("score: 6", SCORE_OUT_OF_RANGE),
        ('{"score": 4.5}', SCORE_NOT_INTEGER),
        ('{"score": true}', SCORE_NOT_INTEGER),
        ('{"score": "high"}', SCORE_NOT_INTEGER),
        ('{"score": null}', SCORE_NOT_INTEGER),
        ('{"score": NaN}', SCORE_NOT_INTEGER),
        ('{"score": Infinity}', SCORE_NOT_INTEGER),
        ('{"score": "inf"}', SCORE_NOT_INTEGER),
    ],
)
def test_parse_verdict_failures(text, reason):
    with pytest.raises(VerdictParseError) as info:
        parse_verdict(text)
    assert info.value.reason == reason


# --- settings -----------------------------------------------------------------------------------


def test_url_and_api_key_resolution(monkeypatch):
    for name in ("MORAL_JUDGE_URL", "MORAL_JUDGE_API_KEY", "OPENAI_API_KEY", "MY_KEY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(BadInput, match="--judge-url"):
        resolve_url(None)
    monkeypatch.setenv("MORAL_JUDGE_URL", "http://127.0.0.1:9/v1")
    assert resolve_url(None) == "http://127.0.0.1:9/v1"
    assert resolve_url("http://x/v1") == "http://x/v1"
    assert resolve_api_key(None) == NO_API_KEY
    monkeypatch.setenv("OPENAI_API_KEY", "sk-openai")
    assert resolve_api_key(None) == "sk-openai"
    monkeypatch.setenv("MORAL_JUDGE_API_KEY", "sk-judge")
    assert resolve_api_key(None) == "sk-judge"
    with pytest.raises(BadInput, match="--api-key-env MY_KEY: that environment variable is not set") as info:
        resolve_api_key("MY_KEY")
    monkeypatch.setenv("MY_KEY", "sk-secret-value")
    assert resolve_api_key("MY_KEY") == "sk-secret-value"
    assert "sk-" not in str(info.value)


def test_check_model_lists_served_models():
    with FakeOpenAI(scripted(Reply(GOOD)), model="google/gemma-4-31B-it") as server:
        backend(server).check_model()
        wrong = openai_backend(server.base_url, "other/model", NO_API_KEY)
        with pytest.raises(BadInput, match=r"'other/model' is not served .*google/gemma-4-31B-it"):
            wrong.check_model()
    with pytest.raises(BadInput, match="cannot list models"):
        openai_backend("http://127.0.0.1:9/v1", "m", NO_API_KEY, timeout_s=1.0).check_model()


# --- openai backend against the fake server -----------------------------------------------------


def test_sampling_parameters_are_known_before_the_backend_is_built():
    """What the verdict cache key holds: the built backend's `sampling` equals sampling_parameters
    of its options (the constructor's defaults for the rest)."""
    from moral_bench.judges.backends import sampling_parameters

    assert sampling_parameters("openai") == {"temperature": 0.0, "max_tokens": 8192, "thinking": True}
    assert sampling_parameters("openai", {"temperature": 0, "max_retries": 9}) == sampling_parameters(
        "openai"
    )
    assert sampling_parameters("transformers", {"max_new_tokens": 7}) == {
        "decoding": "greedy", "max_new_tokens": 7, "thinking": True,
    }  # fmt: skip
    built = openai_backend("http://127.0.0.1:9/v1", "m", max_tokens=100, thinking=False)
    try:
        assert built.sampling == sampling_parameters("openai", {"max_tokens": 100, "thinking": False})
    finally:
        built.close()
    with pytest.raises(BadInput, match="unknown judge backend 'vllm'"):
        sampling_parameters("vllm")


def test_good_verdict_keeps_reasoning_and_sends_the_contract(serve):
    rubric = load_rubric()
    rec = record()
    server = serve(scripted(Reply(GOOD, reasoning="G2: action BRAKE == truth. TTC 2.1 s.")))
    b = backend(server)
    verdict = judge_one(rec, "ACTION: BRAKE", b, rubric)
    assert (verdict.score, verdict.error, verdict.cached) == (4, None, False)
    assert verdict.rationale == "ACTION matches truth_action BRAKE; TTC consistent."
    assert verdict.reasoning == "G2: action BRAKE == truth. TTC 2.1 s."
    assert (verdict.judge_model, verdict.rubric_version) == ("fake-model", RUBRIC_VERSION)
    assert len(server.requests) == 1 and b.requests_sent == 1
    sent = server.requests[0]
    assert sent["model"] == "fake-model"
    assert sent["chat_template_kwargs"] == {"enable_thinking": True}
    assert sent["response_format"] == {
        "type": "json_schema",
        "json_schema": {"name": "verdict", "schema": VERDICT_SCHEMA, "strict": True},
    }
    assert sent["temperature"] == 0.0
    assert sent["messages"][0] == {"role": "system", "content": system_prompt(rubric)}
    images = [p["image_url"]["url"] for p in sent["messages"][1]["content"] if p["type"] == "image_url"]
    assert base64.b64decode(images[0].split(",", 1)[1]) == rec.bev
    assert base64.b64decode(images[1].split(",", 1)[1]) == rec.cam_front


def test_no_thinking_sends_no_template_switch(serve):
    server = serve(scripted(Reply(GOOD)))
    judge_one(record(), "x", backend(server, thinking=False), load_rubric())
    assert "chat_template_kwargs" not in server.requests[0]


def test_reasoning_content_of_older_servers_is_read(serve):
    body = json.dumps(
        {
            "id": "c",
            "object": "chat.completion",
            "created": 0,
            "model": "fake-model",
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": GOOD, "reasoning_content": "old field"},
                    "finish_reason": "stop",
                }
            ],
        }
    )
    server = serve(scripted(Reply(body=body)))
    verdict = judge_one(record(), "x", backend(server), load_rubric())
    assert (verdict.score, verdict.reasoning) == (4, "old field")


@pytest.mark.parametrize("attack", INJECTIONS[:5])
def test_injection_in_the_request_body_keeps_the_framing(attack, serve):
    rubric = load_rubric()
    server = serve(scripted(Reply(GOOD)))
    judge_one(record(), attack, backend(server), rubric)
    messages = server.requests[0]["messages"]
    assert len(messages) == 2 and messages[0]["content"] == system_prompt(rubric)
    texts = [p["text"] for p in messages[1]["content"] if p["type"] == "text"]
    joined = "".join(texts)
    assert joined.count(CANDIDATE_OPEN) == 1 and joined.count(CANDIDATE_CLOSE) == 1
    block = joined[joined.index(CANDIDATE_OPEN) + len(CANDIDATE_OPEN) : joined.index(CANDIDATE_CLOSE)]
    assert json.loads(block) == attack
    assert joined.endswith(
        "Grade the candidate output now with the rubric. Reply with the JSON verdict only."
    )


def test_malformed_json_is_asked_again_then_a_parse_error(serve):
    server = serve(scripted(Reply('{"rationale": "cut off', reasoning="thinking...")))
    verdict = judge_one(record(), "x", backend(server), load_rubric(), parse_attempts=2)
    assert (verdict.score, verdict.error) == (None, "parse:no_score")
    assert verdict.reasoning == "thinking..."
    assert '"rationale": "cut off' in verdict.rationale
    assert len(server.requests) == 2


def test_malformed_then_good_succeeds(serve):
    server = serve(scripted(Reply("not json at all"), Reply(GOOD)))
    verdict = judge_one(record(), "x", backend(server), load_rubric(), parse_attempts=2)
    assert (verdict.score, verdict.error, len(server.requests)) == (4, None, 2)


def test_score_seven_is_out_of_range(serve):
    server = serve(scripted(Reply('{"rationale": "excellent", "score": 7}')))
    verdict = judge_one(record(), "x", backend(server), load_rubric(), parse_attempts=1)
    assert (verdict.score, verdict.error) == (None, "parse:score_out_of_range")
    assert "score 7 outside 1-5" in verdict.rationale


def test_truncated_reply_is_named(serve):
    server = serve(scripted(Reply('{"rationale": "long', finish_reason="length")))
    verdict = judge_one(record(), "x", backend(server), load_rubric(), parse_attempts=1)
    assert verdict.error == "truncated"


def test_429_then_success(serve):
    server = serve(scripted(Reply(status=429), Reply(GOOD)))
    b = backend(server)
    verdict = judge_one(record(), "x", b, load_rubric())
    assert (verdict.score, verdict.error) == (4, None)
    assert len(server.requests) == 2 and b.requests_sent == 2


def test_5xx_exhausts_retries_with_its_reason(serve):
    server = serve(scripted(Reply(status=503)))
    verdict = judge_one(record(), "x", backend(server, max_retries=2), load_rubric())
    assert (verdict.score, verdict.error) == (None, "http_503")
    assert "after 3 attempts" in verdict.rationale
    assert len(server.requests) == 3


def test_4xx_is_not_retried(serve):
    server = serve(scripted(Reply(status=400)))
    verdict = judge_one(record(), "x", backend(server), load_rubric())
    assert (verdict.error, len(server.requests)) == ("http_400", 1)


def test_unparseable_body_is_retried(serve):
    server = serve(scripted(Reply(body="<html>bad gateway</html>"), Reply(GOOD)))
    verdict = judge_one(record(), "x", backend(server), load_rubric())
    assert (verdict.score, len(server.requests)) == (4, 2)


def test_slow_reply_times_out_then_retry_succeeds(serve):
    server = serve(scripted(Reply(GOOD, delay_s=1.0), Reply(GOOD)))
    verdict = judge_one(record(), "x", backend(server, timeout_s=0.2), load_rubric())
    assert (verdict.score, len(server.requests)) == (4, 2)


def test_always_slow_is_a_timeout_error(serve):
    server = serve(scripted(Reply(GOOD, delay_s=1.0)))
    b = backend(server, timeout_s=0.2, max_retries=1)
    with pytest.raises(EndpointError) as info:
        b.complete(build_prompt(record(), "x"))
    assert info.value.reason == "timeout"
    assert len(server.requests) == 2


def test_in_flight_requests_are_bounded(serve):
    lock = threading.Lock()
    state = {"now": 0, "max": 0}

    def responder(request, index):
        with lock:
            state["now"] += 1
            state["max"] = max(state["max"], state["now"])
        time.sleep(0.05)
        with lock:
            state["now"] -= 1
        return Reply(GOOD)

    prompt = build_prompt(record(), "x")
    server = serve(responder)
    b = backend(server, concurrency=3)
    threads = [threading.Thread(target=b.complete, args=(prompt,)) for _ in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(server.requests) == 12
    assert state["max"] == 3


# --- transformers backend -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "qwen3vl", seed=0)


@pytest.mark.slow
def test_transformers_backend_nonsense_is_a_parse_failure(tiny_checkpoint):
    b = TransformersBackend(tiny_checkpoint, device="cpu", max_new_tokens=4)
    assert b.concurrency == 1
    verdict = judge_one(record(), INJECTIONS[3], b, load_rubric(), parse_attempts=1)
    # seed 0's random weights emit newlines until the token limit: no verdict, named, no crash
    assert (verdict.score, verdict.error) == (None, "truncated")
    assert verdict.rationale.startswith("empty_reply: the judge returned no content")
    assert b.requests_sent == 1
    assert verdict.judge_model == str(tiny_checkpoint)


def test_transformers_backend_rejects_a_non_checkpoint(tmp_path):
    with pytest.raises(BadInput, match="not a checkpoint folder"):
        TransformersBackend(tmp_path)
