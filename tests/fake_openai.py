"""A real HTTP server on 127.0.0.1 speaking the OpenAI chat API, for tests.

The honest test double for teachers, judges and the openai prediction backend: the
code under test talks HTTP to it exactly as it would to vLLM. Replies are scripted by
a `responder(request_json, index) -> Reply` callable; every request is recorded.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Reply:
    content: str | None = ""
    reasoning: str | None = None
    finish_reason: str = "stop"
    status: int = 200
    delay_s: float = 0.0
    body: str | None = None  # raw body overriding everything else (e.g. broken JSON)
    completion_tokens: int = 5
    headers: dict[str, str] | None = None  # extra response headers (e.g. Retry-After)
    echo_authorization: bool = False  # an error body that quotes the request's Authorization header


class FakeOpenAI:
    """Context manager: `with FakeOpenAI(responder) as server: server.base_url` (ends in /v1)."""

    def __init__(self, responder: Callable[[dict, int], Reply], model: str = "fake-model"):
        self.responder = responder
        self.model = model
        self.requests: list[dict] = []
        self.dead = False  # after kill(): every request, on any connection, is dropped unanswered
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = (
                True  # as real servers do; else each reply waits ~40 ms on a delayed ACK
            )

            def log_message(self, *args):  # keep test output quiet
                pass

            def _send(self, status: int, body: str, headers: dict[str, str] | None = None) -> None:
                data = body.encode()
                self.send_response(status)
                for name, value in (headers or {}).items():
                    self.send_header(name, value)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self.wfile.write(data)

            def do_GET(self):
                if self.path.rstrip("/").endswith("/v1/models"):
                    self._send(
                        200, json.dumps({"object": "list", "data": [{"id": outer.model, "object": "model"}]})
                    )
                else:
                    self._send(404, json.dumps({"error": {"message": "not found"}}))

            def do_POST(self):
                length = int(self.headers.get("Content-Length", 0))
                request = json.loads(self.rfile.read(length) or b"{}")
                if outer.dead:  # a crashed server: the connection drops, nothing is answered
                    self.close_connection = True
                    return
                if not self.path.rstrip("/").endswith("/v1/chat/completions"):
                    self._send(404, json.dumps({"error": {"message": "not found"}}))
                    return
                with outer._lock:
                    index = len(outer.requests)
                    outer.requests.append(request)
                reply = outer.responder(request, index)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.echo_authorization:
                    said = f"scripted {reply.status}; you sent Authorization: {self.headers.get('Authorization')}"
                    self._send(reply.status, json.dumps({"error": {"message": said}}), reply.headers)
                elif reply.body is not None:
                    self._send(reply.status, reply.body, reply.headers)
                elif reply.status != 200:
                    message = {"error": {"message": f"scripted {reply.status}"}}
                    self._send(reply.status, json.dumps(message), reply.headers)
                else:
                    message = {"role": "assistant", "content": reply.content}
                    if reply.reasoning is not None:
                        message["reasoning"] = reply.reasoning
                    self._send(
                        200,
                        json.dumps(
                            {
                                "id": f"chatcmpl-{index}",
                                "object": "chat.completion",
                                "created": 0,
                                "model": request.get("model", outer.model),
                                "choices": [
                                    {"index": 0, "message": message, "finish_reason": reply.finish_reason}
                                ],
                                "usage": {
                                    "prompt_tokens": 10,
                                    "completion_tokens": reply.completion_tokens,
                                    "total_tokens": 10 + reply.completion_tokens,
                                },
                            }
                        ),
                    )

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/v1"

    def kill(self) -> None:
        """The server dies: new connections are refused, open ones dropped without a reply (a
        request already past the check is still answered)."""
        self.dead = True
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> FakeOpenAI:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if not self.dead:
            self._server.shutdown()
            self._server.server_close()
