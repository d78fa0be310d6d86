"""The verdict cache: content keys, WAL mode, hit/miss counts, concurrent writers."""

from __future__ import annotations

import hashlib
import multiprocessing
import sqlite3
import threading

from moral_bench.judges.cache import VerdictCache, VerdictKey


def cache_key(model, rubric, rails, sampling, rid, candidate, shown) -> str:
    """The content key of one verdict (the package builds it through a run's VerdictKey)."""
    return VerdictKey(model, rubric, rails, sampling).of(rid, candidate, shown)


def put(cache: VerdictCache, key: str, rid: str = "s2-a-decision-0", score: int = 4, reasoning=None) -> None:
    cache.put(
        key,
        record_id=rid,
        judge_model="m",
        rubric_version="1",
        score=score,
        rationale="r",
        reasoning=reasoning,
    )


def test_key_is_sha256_of_the_seven_parts():
    """key = sha256 of (judge model, rubric version, guardrail settings, sampling, record id,
    candidate, SHA-256 of what the judge is shown), each `<length>:<text>`, the mappings as
    canonical JSON (sorted keys, no spaces)."""
    rails, sampling = {"b": [1], "a": True}, {"temperature": 0.0}
    expected = hashlib.sha256(
        b'1:m1:118:{"a":true,"b":[1]}19:{"temperature":0.0}15:s2-a-decision-03:out6:abc123'
    ).hexdigest()
    assert cache_key("m", "1", rails, sampling, "s2-a-decision-0", "out", "abc123") == expected
    base = cache_key("m", "2", rails, sampling, "id", "out", "h")
    # every component changes the key, and no two tuples share an encoding
    variants = {
        cache_key("m2", "2", rails, sampling, "id", "out", "h"),
        cache_key("m", "1", rails, sampling, "id", "out", "h"),
        cache_key("m", "2", {**rails, "a": False}, sampling, "id", "out", "h"),
        cache_key("m", "2", rails, {"temperature": 0.7}, "id", "out", "h"),
        cache_key("m", "2", rails, sampling, "id2", "out", "h"),
        cache_key("m", "2", rails, sampling, "id", "out2", "h"),
        cache_key("m", "2", rails, sampling, "id", "out", "h2"),
    }
    assert len(variants | {base}) == 8
    assert cache_key("a", "1", {}, {}, "ab", "c", "h") != cache_key("a", "1", {}, {}, "a", "bc", "h")
    # the order of a mapping's keys is not part of its identity
    assert base == VerdictKey("m", "2", {"a": True, "b": [1]}, sampling).of("id", "out", "h")


def test_put_get_hits_and_misses(tmp_path):
    with VerdictCache(tmp_path / "sub" / "v.sqlite") as cache:
        assert cache.get("k1") is None
        put(cache, "k1", reasoning="thought")
        hit = cache.get("k1")
        assert (hit.score, hit.rationale, hit.reasoning) == (4, "r", "thought")
        put(cache, "k2", score=2)
        found = cache.get_many(["k1", "k2", "k3", "k1"])
        assert {k: v.score for k, v in found.items()} == {"k1": 4, "k2": 2}
        # get: 1 miss + 1 hit; get_many of 3 distinct keys: 2 hits + 1 miss
        assert (cache.hits, cache.misses) == (3, 2)
        assert len(cache) == 2
    conn = sqlite3.connect(tmp_path / "sub" / "v.sqlite")
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_first_writer_wins_and_survives_reopening(tmp_path):
    path = tmp_path / "v.sqlite"
    with VerdictCache(path) as cache:
        put(cache, "k", score=3)
        put(cache, "k", score=5)
    with VerdictCache(path) as cache:
        assert cache.get("k").score == 3


def test_get_many_spans_chunks(tmp_path):
    with VerdictCache(tmp_path / "v.sqlite") as cache:
        for i in range(1200):
            put(cache, f"k{i}", score=1 + i % 5)
        found = cache.get_many(f"k{i}" for i in range(1300))
    assert len(found) == 1200 and found["k1199"].score == 1 + 1199 % 5


def test_threads_write_concurrently(tmp_path):
    cache = VerdictCache(tmp_path / "v.sqlite")

    def writer(t: int) -> None:
        for i in range(50):
            put(cache, f"t{t}-{i}", score=1 + (t + i) % 5)

    threads = [threading.Thread(target=writer, args=(t,)) for t in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(cache) == 8 * 50
    assert cache.get("t7-49").score == 1 + (7 + 49) % 5
    cache.close()


def _process_writer(path: str, worker: int) -> None:
    with VerdictCache(path) as cache:
        for i in range(40):
            put(cache, f"p{worker}-{i}", score=1 + (worker * i) % 5)
            put(cache, "shared", score=1)  # every process writes this key too


def test_processes_write_concurrently(tmp_path):
    path = str(tmp_path / "v.sqlite")
    VerdictCache(path).close()
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_process_writer, args=(path, w)) for w in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0, 0, 0]
    with VerdictCache(path) as cache:
        assert len(cache) == 4 * 40 + 1
        assert cache.get("p3-39").score == 1 + (3 * 39) % 5
