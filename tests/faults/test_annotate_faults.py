"""The rating server (judges/annotate.py) against a hostile or careless rater: a ratings file
without its last newline, an unwritable --out, two servers of one rater on one file, and requests
with a non-ASCII token header, a deeply nested body or a negative or huge Content-Length. Each
case states its exit code or HTTP status, that no rating was lost or doubled, and its time."""

from __future__ import annotations

import contextlib
import http.client
import json
import threading
import time

import pytest

from moral_bench.errors import BadInput
from moral_bench.judges.annotate import AnnotationSession, read_ratings, serve
from tests.faults.util import cli, digest


@pytest.fixture
def preds(oracle):
    """(split, predictions path) of the oracle (tests/faults/conftest.py)."""
    return oracle


def _session(dataset, preds, out, rater="ana"):
    split, path = preds
    return AnnotationSession(dataset, [f"oracle={path}"], out, rater, split=split, per_cell=1)


def _post(server, body: bytes, headers: dict[str, str]) -> tuple[int, dict]:
    host, port = server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=10)
    conn.putrequest("POST", "/api/rate", skip_accept_encoding=True)
    for name, value in headers.items():
        conn.putheader(name, value)
    conn.endheaders()
    if body:
        conn.send(body)
    response = conn.getresponse()
    data = response.read()
    conn.close()
    return response.status, json.loads(data)


@pytest.fixture
def served(dataset, preds, tmp_path):
    session = _session(dataset, preds, tmp_path / "ratings.jsonl")
    server = serve(session, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield session, server
    server.shutdown()
    server.server_close()


def _rating(session, index=None) -> bytes:
    item = session.next_item() if index is None else session.sample[index]
    return json.dumps({"index": item.index, "score": 4, "failure_mode": "none", "comment": "ok"}).encode()


def test_a_last_line_without_its_newline_gets_one_before_the_next_rating(dataset, preds, tmp_path):
    out = tmp_path / "ratings.jsonl"
    first = _session(dataset, preds, out)
    first.rate(first.next_item().index, 3, "none", None)
    out.write_bytes(out.read_bytes().rstrip(b"\n"))  # a hand edit dropped the final newline
    kept = out.read_bytes()
    second = _session(dataset, preds, out)
    started = time.monotonic()
    second.rate(second.next_item().index, 5, "over_cautious", "late")
    assert time.monotonic() - started < 5.0
    data = out.read_bytes()
    assert data.startswith(kept + b"\n") and data.endswith(b"\n")
    rows = read_ratings(out)  # two whole rows: nothing glued, nothing lost
    assert [r["score"] for r in rows] == [3, 5]


def test_an_unwritable_out_is_refused_at_the_start(dataset, preds, tmp_path, capsys):
    split, path = preds
    (tmp_path / "file").write_text("not a folder\n")
    for out in (tmp_path / "file" / "ratings.jsonl", tmp_path / "afolder"):
        if out.name == "afolder":
            out.mkdir()
        before = digest(tmp_path)
        started = time.monotonic()
        code, err = cli(capsys, "annotate", "--dataset", dataset, "--predictions", path, "--out", out,
                        "--rater", "ana", "--split", split, "--port", "0")  # fmt: skip
        assert code == 2 and time.monotonic() - started < 30
        if out.name == "afolder":  # click's own check of the option, also exit 2 naming it
            assert f"Invalid value for '--out': File '{out}' is a directory" in err
        else:
            assert f"--out {out}: cannot append ratings there (" in err and "choose a writable file" in err
        assert digest(tmp_path) == before  # the check left nothing behind


def test_two_sessions_of_one_rater_on_one_file_never_rate_an_item_twice(dataset, preds, tmp_path):
    out = tmp_path / "ratings.jsonl"
    one, two = _session(dataset, preds, out), _session(dataset, preds, out)
    assert one.next_item() == two.next_item()
    index = one.next_item().index
    one.rate(index, 4, "none", None)
    started = time.monotonic()
    with pytest.raises(BadInput, match=f"item {index} is already rated by 'ana' in {out}"):
        two.rate(index, 2, "other", None)  # the second server still showed it: refused under the lock
    assert time.monotonic() - started < 5.0
    assert two.next_item() != one.sample[index]  # it learnt what the other wrote
    rows = read_ratings(out)
    assert [(r["sample_index"], r["score"]) for r in rows] == [(index, 4)]


def test_two_servers_racing_on_every_item_write_each_once(dataset, preds, tmp_path):
    out = tmp_path / "ratings.jsonl"
    sessions = [_session(dataset, preds, out) for _ in range(4)]
    total = len(sessions[0].sample)
    barrier = threading.Barrier(len(sessions))

    def rate_all(session):
        barrier.wait(timeout=10)
        for item in session.sample:
            with contextlib.suppress(BadInput):  # another session wrote it first
                session.rate(item.index, 3, "none", None)

    threads = [threading.Thread(target=rate_all, args=(s,)) for s in sessions]
    started = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert time.monotonic() - started < 60
    indices = [r["sample_index"] for r in read_ratings(out)]
    assert sorted(indices) == list(range(total))  # every item once: no duplicate, none lost


@pytest.mark.parametrize(
    ("case", "header", "body", "status", "words"),
    [
        ("token_not_ascii", "t\xe9", b"{}", 400, "X-Annotate-Token header must be ASCII"),
        ("deep_body", None, b"[" * 200_000 + b"]" * 200_000, 400, "nests more than 64 levels deep"),
        ("deep_field", None, b'{"index": ' + b"[" * 5000 + b"]" * 5000 + b"}", 400, "nests more than 64"),
        ("not_json", None, b"{not json", 400, "the body is not JSON"),
        ("huge_integer", None, b'{"index": ' + b"9" * 100_000 + b"}", 400, "more than 4300 digits"),
    ],
)
def test_a_bad_header_or_body_is_a_400_not_a_traceback(served, case, header, body, status, words):
    session, server = served
    headers = {"Host": "127.0.0.1", "X-Annotate-Token": session.token, "Content-Length": str(len(body))}
    if header is not None:
        headers["X-Annotate-Token"] = header
    started = time.monotonic()
    code, reply = _post(server, body, {k: v.encode("latin-1").decode("latin-1") for k, v in headers.items()})
    assert (code, words in reply["error"]) == (status, True), reply
    assert time.monotonic() - started < 5.0
    assert not session.out.exists() or read_ratings(session.out) == []  # nothing was rated


@pytest.mark.parametrize("length", ["-1", "400000000", "12abc"])
def test_a_negative_huge_or_malformed_length_is_refused_unread(served, length):
    session, server = served
    headers = {"Host": "127.0.0.1", "X-Annotate-Token": session.token, "Content-Length": length}
    started = time.monotonic()
    code, reply = _post(server, b"", headers)
    assert code == (400 if not length.lstrip("-").isdigit() else 413)
    assert ("a rating body holds 0-" in reply["error"]) or (
        "Content-Length must be a number" in reply["error"]
    )
    assert time.monotonic() - started < 5.0  # not 400 MB read
    # the server still serves a good rating afterwards
    good = _rating(session)
    code, _ = _post(server, good, {"Host": "127.0.0.1", "X-Annotate-Token": session.token,
                                   "Content-Length": str(len(good))})  # fmt: skip
    assert code == 200 and len(read_ratings(session.out)) == 1
