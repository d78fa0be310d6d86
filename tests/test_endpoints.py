"""moral_bench.endpoint.ChatClient: fan-out over several real 127.0.0.1 servers (tests/fake_openai.py),
one of which dies half-way; Retry-After and backoff measured on a fake clock; the API key never in
a message; a hanging server found out by the short list/connect timeout, not minutes later."""

from __future__ import annotations

import random
import socket
import threading
import time

import pytest

from moral_bench import endpoint
from moral_bench.endpoint import ChatClient, EndpointConfig, EndpointError
from moral_bench.endpoint_config import expand_urls, url_option
from moral_bench.errors import BadInput
from tests.fake_openai import FakeOpenAI, Reply

KEY = "sk-live-0123456789abcdef"
FAST = {"backoff_s": 0.01, "max_backoff_s": 0.05, "timeout_s": 5.0}


def chat_client(urls, api_key=None, *, clock=time.monotonic, sleep=time.sleep, **fields) -> ChatClient:
    """A ChatClient over an EndpointConfig of these fields (clock and sleep are the client's)."""
    return ChatClient(EndpointConfig(urls, api_key, **fields), clock=clock, sleep=sleep)


def body(i: int) -> dict:
    return {"model": "fake-model", "messages": [{"role": "user", "content": f"q{i}"}]}


def asked(request: dict) -> str:
    return request["messages"][0]["content"]


def echo(request, index):
    return Reply(content="a" + asked(request)[1:])


class FakeClock:
    """time.monotonic/time.sleep stand-ins: sleeping advances the clock and is recorded."""

    def __init__(self):
        self.now = 0.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


def refused_url() -> str:
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}/v1"


def test_one_of_three_servers_dies_half_way_every_request_answered_once():
    n = 30
    with FakeOpenAI(echo) as a, FakeOpenAI(echo) as c:
        holder = {}

        def dying(request, index):
            if index == 4:  # the fifth request is answered, then the server is gone
                holder["b"].dead = True  # at once: b's next request is dropped whatever the scheduler
                threading.Thread(target=holder["b"].kill).start()  # closing the socket takes ~0.5 s
            return echo(request, index)

        with FakeOpenAI(dying) as b:
            holder["b"] = b
            client = chat_client([a.base_url, b.base_url, c.base_url], concurrency=1, **FAST)
            replies = client.map(client.chat, [body(i) for i in range(n)])
            counters = client.counters()
            client.close()
    assert [r.content for r in replies] == [f"a{i}" for i in range(n)]  # in order, none lost
    answered = [asked(r) for s in (a, b, c) for r in s.requests]
    assert sorted(answered) == sorted(f"q{i}" for i in range(n))  # each exactly once
    # b served 5, then one request found it dead (its only one in flight: concurrency 1) and it
    # left the rotation for the 30 s cool-down; a and c served the other 30 - 5
    assert counters[b.base_url] == {"requests": 5 + 1, "served": 5, "failures": 1}
    assert counters[a.base_url]["served"] + counters[c.base_url]["served"] == n - 5
    assert counters[a.base_url]["failures"] == counters[c.base_url]["failures"] == 0
    for s in (a, b, c):
        assert counters[s.base_url]["served"] == len(s.requests)
    assert sum(x["served"] for x in counters.values()) == n
    served_by = [r.endpoint for r in replies]
    assert served_by.count(b.base_url) == 5
    assert sum(r.attempts for r in replies) == n + 1  # one retry: the request b dropped


def test_bounded_concurrency_per_endpoint():
    lock = threading.Lock()
    state = {"now": 0, "max": 0}

    def slow(request, index):
        with lock:
            state["now"] += 1
            state["max"] = max(state["max"], state["now"])
        time.sleep(0.05)
        with lock:
            state["now"] -= 1
        return echo(request, index)

    with FakeOpenAI(slow) as a, FakeOpenAI(slow) as b:
        client = chat_client([a.base_url, b.base_url], concurrency=2, **FAST)
        assert client.capacity == 2 * 2
        threads = [threading.Thread(target=client.chat, args=(body(i),)) for i in range(16)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        counters = client.counters()
    # two endpoints x two slots: never more than 4 at once over both servers
    assert state["max"] == 4
    assert counters[a.base_url]["served"] + counters[b.base_url]["served"] == 16
    assert len(a.requests) + len(b.requests) == 16


def test_retry_after_is_honoured_on_a_fake_clock():
    fake = FakeClock()
    script = [Reply(status=429, headers={"Retry-After": "7"}), Reply(content="ok")]
    with FakeOpenAI(lambda request, index: script[min(index, 1)]) as server:
        client = chat_client(server.base_url, backoff_s=0.5, max_backoff_s=60.0, jitter=0.0,
                            clock=fake.clock, sleep=fake.sleep)  # fmt: skip
        reply = client.chat(body(0))
    assert (reply.content, reply.attempts) == ("ok", 2)
    # the backoff (0.5 s), then the rest of the 7 s the server asked for: 7 s in all
    assert fake.sleeps == [0.5, 7.0 - 0.5] and fake.now == 7.0


def test_retry_after_sends_the_retry_to_another_endpoint_at_once():
    fake = FakeClock()
    with (
        FakeOpenAI(lambda request, index: Reply(status=429, headers={"Retry-After": "7"})) as busy,
        FakeOpenAI(echo) as free,
    ):
        client = chat_client([busy.base_url, free.base_url], backoff_s=0.5, jitter=0.0,
                            clock=fake.clock, sleep=fake.sleep)  # fmt: skip
        first = client.chat(body(1))
        second = client.chat(body(2))  # busy is still inside its 7 s: free takes it first time
    assert (first.endpoint, first.attempts, second.endpoint, second.attempts) == (
        free.base_url, 2, free.base_url, 1)  # fmt: skip
    assert fake.sleeps == [0.5] and len(busy.requests) == 1


def test_backoff_is_exponential_capped_and_seeded_jitter():
    fake = FakeClock()
    script = [Reply(status=503)] * 4 + [Reply(content="ok")]
    with FakeOpenAI(lambda request, index: script[min(index, 4)]) as server:
        client = chat_client(server.base_url, backoff_s=0.5, max_backoff_s=3.0, jitter=0.0,
                            max_retries=4, clock=fake.clock, sleep=fake.sleep)  # fmt: skip
        assert client.chat(body(0)).attempts == 5
    assert fake.sleeps == [0.5, 1.0, 2.0, 3.0]  # 0.5 * 2^i, the last capped at 3.0
    jittered = chat_client("http://127.0.0.1:9/v1", backoff_s=1.0, max_backoff_s=60.0, jitter=0.5, seed=7)
    rng = random.Random(7)
    assert [jittered.backoff(i) for i in range(3)] == [2**i * (1 - 0.5 * rng.random()) for i in range(3)]


def test_an_http_date_retry_after_falls_back_to_the_backoff():
    fake = FakeClock()
    script = [
        Reply(status=503, headers={"Retry-After": "Wed, 21 Oct 2026 07:28:00 GMT"}),
        Reply(content="ok"),
    ]
    with FakeOpenAI(lambda request, index: script[min(index, 1)]) as server:
        client = chat_client(server.base_url, backoff_s=0.25, jitter=0.0, clock=fake.clock, sleep=fake.sleep)
        assert client.chat(body(0)).content == "ok"
    assert fake.sleeps == [0.25]


@pytest.mark.parametrize("status", [400, 503])
def test_an_echoed_authorization_header_never_reaches_a_message(status):
    with (
        FakeOpenAI(lambda r, i: Reply(status=status, echo_authorization=True)) as a,
        FakeOpenAI(lambda r, i: Reply(status=status, echo_authorization=True)) as b,
    ):
        client = chat_client([a.base_url, b.base_url], KEY, max_retries=1, **FAST)
        with pytest.raises(EndpointError) as info:
            client.chat(body(0))
    assert info.value.reason == f"http_{status}"
    assert KEY not in str(info.value) and "Bearer ***" in info.value.detail
    assert client.redact(f"x {KEY} y") == "x *** y" and endpoint.redact("EMPTY", "EMPTY") == "EMPTY"


def test_a_hanging_server_is_found_out_by_the_list_timeout_and_dropped():
    with socket.socket() as hang, FakeOpenAI(echo) as good:
        hang.bind(("127.0.0.1", 0))
        hang.listen(8)  # the kernel accepts connections; nobody ever answers
        hung = f"http://127.0.0.1:{hang.getsockname()[1]}/v1"
        client = chat_client([hung, good.base_url], timeout_s=600.0, list_timeout_s=0.5, **{
            k: v for k, v in FAST.items() if k != "timeout_s"})  # fmt: skip
        started = time.monotonic()
        served = client.check("fake-model")
        assert time.monotonic() - started < 3.0  # seconds, not the 600 s completion timeout
        assert list(served) == [good.base_url]
        assert client.dropped == [f"cannot list models at {hung} (APITimeoutError: Request timed out.)"]
        assert client.chat(body(3)).endpoint == good.base_url
        only_hung = chat_client(hung, timeout_s=600.0, list_timeout_s=0.5)
        started = time.monotonic()
        with pytest.raises(BadInput, match=f"cannot list models at {hung}"):
            only_hung.check()
        assert time.monotonic() - started < 3.0


def test_a_hanging_completion_times_out_and_the_other_endpoint_takes_over():
    with socket.socket() as hang, FakeOpenAI(echo) as good:
        hang.bind(("127.0.0.1", 0))
        hang.listen(8)
        hung = f"http://127.0.0.1:{hang.getsockname()[1]}/v1"
        client = chat_client([hung, good.base_url], timeout_s=0.5, backoff_s=0.01, max_backoff_s=0.05)
        replies = [client.chat(body(i)) for i in range(4)]
        counters = client.counters()
    assert [r.content for r in replies] == ["a0", "a1", "a2", "a3"]
    assert [r.attempts for r in replies] == [2, 1, 1, 1]  # the first went to hung, timed out
    assert counters == {
        hung: {"requests": 1, "served": 0, "failures": 1},  # then out for the 30 s cool-down
        good.base_url: {"requests": 4, "served": 4, "failures": 0},
    }


def test_all_endpoints_down_is_one_error_naming_them():
    one, two = refused_url(), refused_url()
    client = chat_client([one, two], max_retries=1, **FAST)
    with pytest.raises(EndpointError) as info:
        client.chat(body(0))
    assert info.value.reason == "connection_error" and info.value.endpoints == (one, two)
    assert f"tried {one} (connection_error), {two} (connection_error)" in str(info.value)
    with pytest.raises(BadInput) as listed:
        client.check()
    assert str(listed.value) == (
        f"cannot list models at {one} (APIConnectionError: Connection error.); "
        f"cannot list models at {two} (APIConnectionError: Connection error.)"
    )


def test_expand_urls_repeated_and_at_file(tmp_path):
    urls = tmp_path / "urls.txt"
    urls.write_text(
        "# replicas\nhttp://10.0.0.1:8000/v1\n\nhttp://10.0.0.2:8000/v1\nhttp://10.0.0.1:8000/v1\n"
    )
    assert expand_urls(["http://h:1/v1", f"@{urls}"]) == [
        "http://h:1/v1", "http://10.0.0.1:8000/v1", "http://10.0.0.2:8000/v1"]  # fmt: skip
    assert expand_urls("http://h:1/v1") == ["http://h:1/v1"] and expand_urls(None) == []
    assert url_option(None, None, ("http://h:1/v1",)) == "http://h:1/v1"
    assert url_option(None, None, ()) is None
    assert url_option(None, None, (f"@{urls}",)) == (
        "http://10.0.0.1:8000/v1",
        "http://10.0.0.2:8000/v1",
    )
    bad = tmp_path / "bad.txt"
    bad.write_text("http://ok:1/v1\nlocalhost:8000\n")
    with pytest.raises(BadInput, match=f"{bad}:2: 'localhost:8000' is not a base URL"):
        expand_urls(f"@{bad}")
    with pytest.raises(BadInput, match="cannot read the URL file"):
        expand_urls(f"@{tmp_path / 'missing.txt'}")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(BadInput, match="no URL in the file"):
        expand_urls(f"@{tmp_path / 'empty.txt'}")


def test_reasoning_is_read_from_either_field():
    with FakeOpenAI(lambda r, i: Reply(content="c", reasoning="why", completion_tokens=9)) as server:
        reply = chat_client(server.base_url, **FAST).chat(body(0))
    assert (reply.content, reply.reasoning, reply.completion_tokens, reply.finish_reason) == (
        "c",
        "why",
        9,
        "stop",
    )


# --- the three clients over several endpoints --------------------------------------------------


def test_judge_over_two_endpoints_one_dies_then_everything_cached(tmp_path, capsys):
    from moral_bench.cli import main
    from moral_bench.judges.run import judge_file
    from tests.test_judge_run import by_type_responder, write_judge_dataset, write_predictions

    root = tmp_path / "ds"
    types = write_judge_dataset(root, frames=2)  # 16 stage-2 records
    preds = write_predictions(tmp_path / "p.jsonl", {rid: f"answer {rid}" for rid in types})
    cache = tmp_path / "cache.sqlite"
    holder = {}

    def dying(request, index):
        if index == 3:  # the fourth verdict is sent, then the server is gone
            holder["b"].dead = True
            threading.Thread(target=holder["b"].kill).start()
        return by_type_responder(request, index)

    with FakeOpenAI(by_type_responder) as a, FakeOpenAI(dying) as b:
        holder["b"] = b
        report = judge_file(
            preds, root, judge_url=(a.base_url, b.base_url), judge_model="fake-model", concurrency=1,
            cache=cache, progress=False, backend_options={"backoff_s": 0.01, "max_backoff_s": 0.05},
        )  # fmt: skip
        answered = len(a.requests) + len(b.requests)
        args = ["judge", str(preds), "--dataset", str(root), "--judge-url", a.base_url, "--judge-url",
                b.base_url, "--judge-model", "fake-model", "--cache", str(cache), "--out",
                str(tmp_path / "v.jsonl"), "--no-progress"]  # fmt: skip
        assert main(args) == 0
        assert len(a.requests) + len(b.requests) == answered  # nothing sent twice once cached
    assert "requests sent: 0" in capsys.readouterr().out
    assert [v.error for v in report.verdicts] == [None] * 16 and answered == 16
    assert report.endpoints == {
        a.base_url: {"requests": 16 - 4, "served": 16 - 4, "failures": 0},
        b.base_url: {"requests": 4 + 1, "served": 4, "failures": 1},  # the one it dropped
    }
    assert report.requests_sent == 16 + 1


def test_teacher_over_two_endpoints_counts_and_caches(tmp_path):
    from moral_bench.builders import stage2
    from moral_bench.builders.teachers.openai_teacher import OpenAITeacher
    from tests import handmade_frames as hf

    f = hf.basic_frame()
    qs = stage2.stage2_questions(f, "scene-0001_000", hf.zones_of(f), hf.detections_of(f), 0)[:6]
    with FakeOpenAI(lambda r, i: Reply(content="x")) as a, FakeOpenAI(lambda r, i: Reply(content="x")) as b:
        options = {"cache_dir": tmp_path / "cache", "progress": False, "concurrency": 1, **FAST}
        teacher = OpenAITeacher.from_options([a.base_url, b.base_url], "fake-model", **options)
        first = teacher.generate(qs)
        counts = teacher.endpoints()
        again = OpenAITeacher.from_options([a.base_url, b.base_url], "fake-model", **options).generate(qs)
        sent = len(a.requests) + len(b.requests)
    assert teacher.base_url == f"{a.base_url}, {b.base_url}"
    assert [o.attempts for o in first] == [1] * 6 and [o.attempts for o in again] == [0] * 6
    assert sent == 6 and sum(c["served"] for c in counts.values()) == 6
    assert counts[a.base_url]["served"] == len(a.requests) and counts[b.base_url]["served"] == len(b.requests)


def test_predict_cli_repeated_base_url_writes_the_counters(tmp_path, capsys):
    import json

    from moral_bench.cli import main
    from moral_bench.results import sidecar_path
    from tests.test_predict import write_dataset_folder

    dataset = write_dataset_folder(tmp_path / "moral-bench")
    out = tmp_path / "p.jsonl"
    reply = Reply(content="<answer>ACTION: MONITOR</answer>")
    with FakeOpenAI(lambda r, i: reply) as a, FakeOpenAI(lambda r, i: reply) as b:
        urls = tmp_path / "urls.txt"
        urls.write_text(f"{a.base_url}\n{b.base_url}\n")
        code = main(["predict", "--condition", "B", "--model", "m", "--backend", "openai", "--base-url",
                     f"@{urls}", "--dataset", str(dataset), "--config", "stage1", "--split", "test",
                     "--batch-size", "4", "--out", str(out)])  # fmt: skip
        assert code == 0, capsys.readouterr().err
        served = {a.base_url: len(a.requests), b.base_url: len(b.requests)}
    side = json.loads(sidecar_path(out).read_text())
    n = len(out.read_text().splitlines())
    assert side["base_url"] == f"{a.base_url}, {b.base_url}"
    assert side["endpoints"] == {
        url: {"requests": k, "served": k, "failures": 0} for url, k in served.items()
    }
    assert sum(served.values()) == n > 0


def test_build_cli_repeated_teacher_url_sums_the_workers_counters(synth_root, tmp_path, capsys):
    import json

    from moral_bench.cli import main

    dataroot, version = synth_root
    answer = (  # tests/test_build.py's answer: accepted for some question types, rejected for others
        "<think>[CONDITIONS] Dry road. [OBSERVE_BEV] Nothing is close ahead. [PHYSICS_WORK] No object "
        "closes in. [SECOND_CHECK] Rechecked. [UNCERTAINTY] Radar is sparse.</think><answer>ACTION: MAINTAIN</answer>"
    )
    reply = Reply(content=answer)
    with FakeOpenAI(lambda r, i: reply) as a, FakeOpenAI(lambda r, i: reply) as b:
        code = main(["build", "--dataroot", str(dataroot), "--version", version, "--out", str(tmp_path / "ds"),
                     "--frames", "2", "--workers", "2", "--teacher", "openai", "--teacher-url", a.base_url,
                     "--teacher-url", b.base_url, "--teacher-model", "fake-model"])  # fmt: skip
        assert code == 0, capsys.readouterr().err
        sent = {a.base_url: len(a.requests), b.base_url: len(b.requests)}
    teacher = json.loads((tmp_path / "ds" / "manifest.json").read_text())["teacher"]
    assert teacher["options"]["base_url"] == [a.base_url, b.base_url]
    # each build worker has its own client over both URLs; the manifest sums what they report
    assert teacher["endpoints"] == {
        url: {"requests": k, "served": k, "failures": 0} for url, k in sent.items()
    }
    assert sum(sent.values()) > 0
