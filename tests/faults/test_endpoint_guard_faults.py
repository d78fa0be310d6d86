"""A hostile endpoint, tried against the one client (moral_bench.endpoint.ChatClient) over real
127.0.0.1 servers: a redirect to another origin is refused before anything is sent there, a reply
that trickles in times out as a whole, a reply too large or nested too deeply is a bad_response
read no further than the cap, and credentials in a URL never reach a message or the counters.
Every case states the time it ends within."""

from __future__ import annotations

import contextlib
import json
import socket
import sqlite3
import threading
import time
import tracemalloc

import pytest

from moral_bench import endpoint
from moral_bench.cache import CorruptCache, ResponseStore
from moral_bench.endpoint import ChatClient, EndpointConfig, EndpointError
from moral_bench.endpoint_config import MAX_REPLY_BYTES
from moral_bench.errors import BadInput
from tests.fake_openai import FakeOpenAI, Reply

BODY = {"model": "fake-model", "messages": [{"role": "user", "content": "the prompt with the truth"}]}
FAST = {"backoff_s": 0.01, "max_backoff_s": 0.05, "max_retries": 0}


def chat_client(urls, api_key=None, *, clock=time.monotonic, sleep=time.sleep, **fields) -> ChatClient:
    """A ChatClient over an EndpointConfig of these fields (clock and sleep are the client's)."""
    return ChatClient(EndpointConfig(urls, api_key, **fields), clock=clock, sleep=sleep)


def completion(content: str = "ok") -> bytes:
    return json.dumps(
        {
            "id": "c",
            "object": "chat.completion",
            "created": 0,
            "model": "fake-model",
            "choices": [
                {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
            ],
        }
    ).encode()


class RawServer:
    """A 127.0.0.1 server whose `reply(conn)` writes whatever bytes it likes after reading the
    request (headers and Content-Length body); counts what it managed to send."""

    def __init__(self, reply):
        self.reply = reply
        self.sent = 0
        self.requests = 0
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(8)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._stop = False

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self._sock.getsockname()[1]}/v1"

    def send(self, conn, data: bytes) -> None:
        conn.sendall(data)
        self.sent += len(data)

    def _serve(self) -> None:
        while not self._stop:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            with conn:
                data = b""
                while b"\r\n\r\n" not in data:
                    chunk = conn.recv(65536)
                    if not chunk:
                        break
                    data += chunk
                head, _, rest = data.partition(b"\r\n\r\n")
                length = next(
                    (
                        int(line.split(b":")[1])
                        for line in head.split(b"\r\n")
                        if line.lower().startswith(b"content-length")
                    ),
                    0,
                )
                while len(rest) < length:
                    rest += conn.recv(65536)
                self.requests += 1
                with contextlib.suppress(OSError):  # the client hung up: what it refused to read
                    self.reply(self, conn)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self._sock.close()


def test_a_redirect_to_another_origin_is_refused_naming_both_and_nothing_reaches_it():
    with FakeOpenAI(lambda r, i: Reply(content="the other server's verdict")) as other:
        target = other.base_url + "/chat/completions"
        with FakeOpenAI(lambda r, i: Reply(status=307, body="", headers={"Location": target})) as server:
            client = chat_client(server.base_url, timeout_s=5.0, **FAST)
            started = time.monotonic()
            with pytest.raises(EndpointError) as info:
                client.chat(BODY)
            elapsed = time.monotonic() - started
    assert info.value.reason == "redirect" and info.value.attempts == 1  # not retried
    here, there = server.base_url.rsplit("/", 1)[0], other.base_url.rsplit("/", 1)[0]
    assert f"redirects to another origin, {there}" in str(info.value)
    assert f"(the endpoint's is {here})" in str(info.value)
    assert other.requests == []  # the prompt never left for the other origin
    assert elapsed < 2.0


def test_a_redirect_within_the_origin_is_followed():
    def responder(request, index):
        return (
            Reply(content="fine")
            if index
            else Reply(status=307, body="", headers={"Location": "completions2"})
        )

    with FakeOpenAI(responder) as server:
        # the fake serves any path ending in /v1/chat/completions: point the redirect there
        def moved(request, index):
            if index == 0:
                return Reply(status=308, body="", headers={"Location": f"{server.base_url}/chat/completions"})
            return Reply(content="fine")

        server.responder = moved
        reply = chat_client(server.base_url, timeout_s=5.0, **FAST).chat(BODY)
    assert reply.content == "fine" and len(server.requests) == 2


@pytest.mark.parametrize("where", ["body", "headers"])
def test_a_server_that_trickles_its_reply_times_out_as_a_whole(where):
    """One byte every 0.1 s never trips a per-read timeout; the 1 s request deadline stops it."""
    stop = threading.Event()

    def trickle(server, conn):
        head = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n"
        if where == "body":
            server.send(conn, head)
            data = b" " * 100000
        else:
            data = head
        for byte in data:
            if stop.is_set():
                return
            server.send(conn, bytes([byte]))
            time.sleep(0.1)

    with RawServer(trickle) as server:
        client = chat_client(server.base_url, timeout_s=1.0, **FAST)
        started = time.monotonic()
        with pytest.raises(EndpointError) as info:
            client.chat(BODY)
        elapsed = time.monotonic() - started
        stop.set()
    assert info.value.reason == "timeout"
    assert 0.9 < elapsed < 2.5  # the deadline, not 100000 reads x 0.1 s


def test_a_reply_over_the_size_cap_is_not_read_and_is_a_bad_response():
    """A 200 MB chunked reply (no Content-Length): the client stops at the 16 MiB cap, so the
    server manages to send little more than the cap and the client holds at most that."""
    chunk = b" " * (1 << 20)

    def flood(server, conn):
        server.send(
            conn, b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
        )
        for _ in range(200):
            server.send(conn, b"%x\r\n%s\r\n" % (len(chunk), chunk))
        server.send(conn, b"0\r\n\r\n")

    with RawServer(flood) as server:
        client = chat_client(server.base_url, timeout_s=30.0, **FAST)
        tracemalloc.start()
        started = time.monotonic()
        with pytest.raises(EndpointError) as info:
            client.chat(BODY)
        elapsed = time.monotonic() - started
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        time.sleep(0.2)
    assert info.value.reason == "bad_response"
    assert f"is larger than {MAX_REPLY_BYTES} bytes: not read" in str(info.value)
    assert server.sent < 40 << 20  # of 200 MiB: the cap plus what the socket buffers took
    assert peak < 3 * MAX_REPLY_BYTES  # bounded by the cap, not the reply
    assert elapsed < 10.0


def test_a_declared_length_over_the_cap_is_refused_before_reading():
    def big(server, conn):
        server.send(
            conn, b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 1000000000\r\n\r\n"
        )
        server.send(conn, b"{" * 1000)

    with RawServer(big) as server:
        started = time.monotonic()
        with pytest.raises(EndpointError) as info:
            chat_client(server.base_url, timeout_s=30.0, **FAST).chat(BODY)
    assert info.value.reason == "bad_response" and "larger than" in info.value.detail
    assert time.monotonic() - started < 2.0


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ('{"choices": ' + "[" * 200_000 + "]" * 200_000 + "}", "nests more than 64 levels deep"),
        ('{"choices": [{"message": {"content": ' + "7" * 100_000 + "}}]}", "Exceeds the limit"),
        ('{"choices": "not a list"}', "no choices"),
        ('{"choices": [{"message": 5}]}', "not a chat completion"),
        ('{"choices": [', "Expecting"),
        ("\udcff", ""),
    ],
    ids=["deep", "huge_integer", "choices_string", "message_number", "truncated", "not_utf8"],
)
def test_every_reply_that_does_not_decode_is_a_bad_response(body, words):
    data = body.encode("utf-8", "surrogateescape")

    def reply(server, conn):
        server.send(
            conn,
            b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: %d\r\n\r\n" % len(data),
        )
        server.send(conn, data)

    with RawServer(reply) as server:
        started = time.monotonic()
        with pytest.raises(EndpointError) as info:
            chat_client(server.base_url, timeout_s=10.0, **FAST).chat(BODY)
    assert info.value.reason == "bad_response", info.value
    assert words in info.value.detail
    assert time.monotonic() - started < 3.0


def test_credentials_in_a_url_are_redacted_from_messages_and_counters():
    secret = "KEY-0123456789abcdef"
    with FakeOpenAI(lambda r, i: Reply(status=400, echo_authorization=True)) as server:
        url = server.base_url.replace("http://", f"http://user:{secret}@")
        client = chat_client(url, timeout_s=5.0, **FAST)
        with pytest.raises(EndpointError) as info:
            client.chat(BODY)
        counters = client.counters()
        shown = server.base_url.replace("http://", "http://user:***@")
    assert secret not in str(info.value) and shown in str(info.value)
    assert list(counters) == [shown] and client.urls == [shown]
    assert endpoint.redact(f"see {url} and {secret}", None, [secret]).count(secret) == 0
    assert endpoint.display_url("https://tok123456@h:1/v1") == "https://***@h:1/v1"
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        dead = f"http://user:{secret}@127.0.0.1:{free.getsockname()[1]}/v1"
    with pytest.raises(BadInput) as listed:
        chat_client(dead, timeout_s=5.0, **FAST).check()
    assert secret not in str(listed.value) and "user:***@127.0.0.1" in str(listed.value)


def test_a_value_too_big_for_sqlite_is_not_called_a_corrupt_cache(tmp_path):
    store = ResponseStore(tmp_path / "c.sqlite", what="verdict cache")
    store._conn().setlimit(sqlite3.SQLITE_LIMIT_LENGTH, 200)
    store.put("big", {"rationale": "x" * 1000})  # over the limit: not stored, no CorruptCache
    store.put("small", {"r": 1})
    assert store.get("big") is None and store.get("small") == {"r": 1}
    with pytest.raises(sqlite3.DataError), store._named():
        raise sqlite3.DataError("string or blob too big")
    with pytest.raises(CorruptCache), store._named():
        raise sqlite3.DatabaseError("file is not a database")
    store.close()
