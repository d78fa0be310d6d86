"""The openai teacher against a real HTTP server on 127.0.0.1 (tests/fake_openai.py)."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest

from moral_bench.builders import stage2
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.builders.teachers.openai_teacher import OpenAITeacher, merge_reasoning
from moral_bench.builders.teachers.template import TemplateTeacher
from moral_bench.errors import BadInput
from moral_bench.media import image_mime
from tests import handmade_frames as hf
from tests.fake_openai import FakeOpenAI, Reply

FAST = {"timeout_s": 2.0, "backoff_s": 0.01, "max_backoff_s": 0.05, "progress": False}
PNG = cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()
JPEG = cv2.imencode(".jpg", np.zeros((4, 4, 3), np.uint8))[1].tobytes()


@pytest.fixture(scope="module")
def questions():
    f = hf.basic_frame()
    qs = stage2.stage2_questions(f, "scene-0001_000", hf.zones_of(f), hf.detections_of(f), 0)
    return {q.question_type: q for q in qs if q.k == 0}


def images(q):
    return {"bev": PNG, "cam_front": JPEG}


def good_text(q) -> str:
    return TemplateTeacher().write(q)


def misordered(q) -> str:
    return (
        good_text(q)
        .replace("[OBSERVE_BEV]", "@@")
        .replace("[PHYSICS_WORK]", "[OBSERVE_BEV]")
        .replace("@@", "[PHYSICS_WORK]")
    )


def prompt_of(request: dict) -> str:
    return request["messages"][1]["content"][-1]["text"]


def by_prompt(questions, script):
    """A responder: per question (found by its teacher prompt) a list of replies used in turn."""
    queues = {q.teacher_prompt: list(script(q)) for q in questions}

    def respond(request, index):
        queue = queues[prompt_of(request)]
        return queue.pop(0) if len(queue) > 1 else queue[0]

    return respond


def teacher(server, tmp_path, **options):
    return OpenAITeacher.from_options(
        server.base_url, "fake-model", cache_dir=tmp_path / "cache", **{**FAST, **options}
    )


def test_good_and_misordered_replies(questions, tmp_path):
    decision, ranking = questions["decision"], questions["threat_ranking"]
    replies = {decision.teacher_prompt: good_text(decision), ranking.teacher_prompt: misordered(ranking)}
    with FakeOpenAI(lambda request, i: Reply(content=replies[prompt_of(request)])) as server:
        outputs = teacher(server, tmp_path).generate([decision, ranking], images)
        assert len(server.requests) == 2
        request = server.requests[0]
    assert [o.text for o in outputs] == [replies[decision.teacher_prompt], replies[ranking.teacher_prompt]]
    assert all(
        o.teacher == "openai:fake-model" and o.attempts == 1 and o.finish_reason == "stop" for o in outputs
    )
    assert rejection.check(decision, outputs[0]) == []
    assert rejection.check(ranking, outputs[1]) == ["tags_out_of_order"]
    # the request: system prompt, then media before text, data URIs, SPEC temperature
    assert request["model"] == "fake-model" and request["temperature"] == 0.7
    assert request["messages"][0] == {"role": "system", "content": "You are a helpful assistant."}
    parts = request["messages"][1]["content"]
    assert [p["type"] for p in parts] == ["image_url", "image_url", "text"]
    assert parts[0]["image_url"]["url"] == "data:image/png;base64," + base64.b64encode(PNG).decode()
    assert parts[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert parts[2]["text"] in (decision.teacher_prompt, ranking.teacher_prompt)


def test_server_error_then_success(questions, tmp_path):
    q = questions["decision"]
    with FakeOpenAI(by_prompt([q], lambda q: [Reply(status=500), Reply(content=good_text(q))])) as server:
        (output,) = teacher(server, tmp_path).generate([q], images)
        assert len(server.requests) == 2
    assert output.attempts == 2 and output.text == good_text(q) and rejection.check(q, output) == []


def test_timeout_then_success(questions, tmp_path):
    q = questions["uncertainty"]
    script = [Reply(content="too late", delay_s=1.5), Reply(content=good_text(q))]
    with FakeOpenAI(by_prompt([q], lambda q: script)) as server:
        (output,) = teacher(server, tmp_path, timeout_s=0.3).generate([q], images)
        assert len(server.requests) == 2
    assert output.attempts == 2 and output.text == good_text(q)


def test_rate_limit_retried_and_errors_exhaust_retries(questions, tmp_path):
    q = questions["decision"]
    with FakeOpenAI(by_prompt([q], lambda q: [Reply(status=429), Reply(content=good_text(q))])) as server:
        (output,) = teacher(server, tmp_path / "a").generate([q], images)
    assert output.attempts == 2 and output.finish_reason == "stop"
    with FakeOpenAI(lambda request, i: Reply(status=503)) as server:
        (output,) = teacher(server, tmp_path / "b", max_retries=2).generate([q], images)
        assert len(server.requests) == 3  # the first try and two retries
    assert output.finish_reason == "error" and output.text == "" and "503" in output.error
    assert rejection.check(q, output)[:1] == ["empty"]
    with FakeOpenAI(lambda request, i: Reply(status=400)) as server:  # not retryable
        (output,) = teacher(server, tmp_path / "c").generate([q], images)
        assert len(server.requests) == 1
    assert output.finish_reason == "error" and output.attempts == 1


def test_malformed_replies_are_retried(questions, tmp_path):
    q = questions["decision"]
    no_choices = json.dumps(
        {"id": "x", "object": "chat.completion", "created": 0, "model": "m", "choices": []}
    )
    script = [Reply(body="<html>bad gateway</html>"), Reply(body=no_choices), Reply(content="fine")]
    with FakeOpenAI(by_prompt([q], lambda q: script)) as server:
        (output,) = teacher(server, tmp_path).generate([q], images)
        assert len(server.requests) == 3
    assert output.text == "fine" and output.attempts == 3


def test_resumed_run_sends_no_request_twice(questions, tmp_path):
    qs = [questions["decision"], questions["threat_ranking"], questions["blind_spots"]]
    with FakeOpenAI(lambda request, i: Reply(content=f"reply {i}")) as server:
        first = teacher(server, tmp_path).generate(qs[:2], images)  # the run is cut after two questions
        resumed = teacher(server, tmp_path).generate(qs, images)  # a new process, same cache dir
        again = teacher(server, tmp_path).generate(qs, images)
        prompts = [prompt_of(r) for r in server.requests]
    assert len(prompts) == 3 and sorted(prompts) == sorted(q.teacher_prompt for q in qs)
    assert [o.text for o in resumed[:2]] == [o.text for o in first]
    assert [o.attempts for o in resumed] == [0, 0, 1] and [o.attempts for o in again] == [0, 0, 0]
    assert [o.text for o in again] == [o.text for o in resumed]


def test_failed_requests_are_not_cached(questions, tmp_path):
    q = questions["decision"]
    with FakeOpenAI(by_prompt([q], lambda q: [Reply(status=500), Reply(content="fine")])) as server:
        (failed,) = teacher(server, tmp_path, max_retries=0).generate([q], images)
        (ok,) = teacher(server, tmp_path, max_retries=0).generate([q], images)
        assert len(server.requests) == 2
    assert failed.finish_reason == "error" and ok.text == "fine" and ok.attempts == 1


def test_cache_key_depends_on_images_and_model(questions, tmp_path):
    q = questions["decision"]
    with FakeOpenAI(lambda request, i: Reply(content=f"reply {i}")) as server:
        teacher(server, tmp_path).generate([q], images)
        teacher(server, tmp_path).generate([q], lambda q: {"bev": JPEG})
        OpenAITeacher.from_options(
            server.base_url, "other-model", cache_dir=tmp_path / "cache", **FAST
        ).generate([q], images)
        teacher(server, tmp_path).generate([q], None)
        assert len(server.requests) == 4


def test_reasoning_field_is_kept_and_merged(questions, tmp_path):
    q = questions["decision"]
    text = good_text(q)
    think, rest = text.split("</think>\n")
    think = think.removeprefix("<think>\n")
    with FakeOpenAI(lambda request, i: Reply(content=rest, reasoning=think)) as server:
        (output,) = teacher(server, tmp_path / "a").generate([q], images)
    assert output.reasoning == think
    assert output.text == f"<think>\n{think.strip()}\n</think>\n{rest.strip()}"
    assert rejection.check(q, output) == []
    body = {
        "id": "x",
        "object": "chat.completion",
        "created": 0,
        "model": "fake-model",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": rest, "reasoning_content": think},
                "finish_reason": "stop",
            }
        ],
    }
    with FakeOpenAI(lambda request, i: Reply(body=json.dumps(body))) as server:
        (output,) = teacher(server, tmp_path / "b").generate([q], images)
    assert output.reasoning == think and rejection.check(q, output) == []
    assert (
        merge_reasoning("<think>x</think><answer>y</answer>", "other") == "<think>x</think><answer>y</answer>"
    )


def test_length_finish_reason_is_truncated(questions, tmp_path):
    q = questions["decision"]
    with FakeOpenAI(lambda request, i: Reply(content=good_text(q)[:200], finish_reason="length")) as server:
        (output,) = teacher(server, tmp_path).generate([q], images)
    assert output.finish_reason == "length" and "truncated" in rejection.check(q, output)


def test_outputs_keep_question_order_under_concurrency(questions, tmp_path):
    qs = list(questions.values())
    with FakeOpenAI(
        lambda request, i: Reply(content=prompt_of(request)[-40:], delay_s=0.05 * (i % 3))
    ) as server:
        outputs = teacher(server, tmp_path, concurrency=4).generate(qs, images)
    assert [o.text for o in outputs] == [q.teacher_prompt[-40:] for q in qs]


def test_options_are_validated():
    with pytest.raises(BadInput, match="concurrency must be an integer >= 1"):
        OpenAITeacher.from_options("http://127.0.0.1:9/v1", "m", concurrency=0)
    with pytest.raises(BadInput, match="timeout_s must be a positive"):
        OpenAITeacher.from_options("http://127.0.0.1:9/v1", "m", timeout_s=0)
    with pytest.raises(BadInput, match="base_url and model are required"):
        OpenAITeacher.from_options("", "m")
    with pytest.raises(BadInput, match="teacher 'openai'"):
        get_teacher("openai", base_url="http://127.0.0.1:9/v1", model="m", colour="red")
    assert isinstance(get_teacher("openai", base_url="http://127.0.0.1:9/v1", model="m"), OpenAITeacher)
    with pytest.raises(BadInput, match="PNG or JPEG"):
        image_mime(b"GIF89a....")
    assert image_mime(PNG) == "image/png" and image_mime(JPEG) == "image/jpeg"


def test_api_key_comes_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-from-env")
    teacher = OpenAITeacher.from_options(base_url="http://127.0.0.1:9/v1", model="m", cache_dir=tmp_path)
    assert teacher.api_key == "sk-from-env"
    monkeypatch.delenv("OPENAI_API_KEY")
    assert (
        OpenAITeacher.from_options(base_url="http://127.0.0.1:9/v1", model="m", cache_dir=tmp_path).api_key
        == "EMPTY"
    )
