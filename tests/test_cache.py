"""The one response cache (moral_bench/cache.py): content keys, first writer wins, writers in
threads and forked processes, corruption named with its reset."""

from __future__ import annotations

import hashlib
import multiprocessing
from concurrent.futures import ThreadPoolExecutor

import pytest

from moral_bench.cache import CorruptCache, ResponseStore, content_key
from moral_bench.errors import BadInput


def test_content_key_writes_each_part_with_its_length():
    assert content_key("ab", "c") == hashlib.sha256(b"2:ab1:c").hexdigest()
    assert content_key("a", "bc") != content_key("ab", "c")  # the lengths keep the tuples apart


def test_put_get_and_first_writer_wins(tmp_path):
    with ResponseStore(tmp_path / "c.sqlite") as store:
        assert store.get("k") is None
        store.put("k", {"text": "first", "n": 1})
        store.put("k", {"text": "second"})  # same key = same content: the second write is ignored
        assert store.get("k") == {"text": "first", "n": 1}
        assert store.get_many(["k", "missing", "k"]) == {"k": {"text": "first", "n": 1}}
        assert (store.hits, store.misses, len(store)) == (1 + 1, 1 + 1, 1)


def test_threads_write_concurrently(tmp_path):
    with ResponseStore(tmp_path / "c.sqlite") as store, ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda i: store.put(f"k{i}", {"i": i}), range(200)))
        assert len(store) == 200 and store.get("k117") == {"i": 117}


def _child_writes(store: ResponseStore, start: int) -> None:
    for i in range(start, start + 50):
        store.put(f"k{i}", {"i": i})


def test_forked_workers_open_their_own_connection(tmp_path):
    # The build makes its teacher (and so the cache) before forking its workers.
    store = ResponseStore(tmp_path / "c.sqlite")
    store.put("parent", {"i": -1})
    ctx = multiprocessing.get_context("fork")
    children = [ctx.Process(target=_child_writes, args=(store, k * 50)) for k in range(2)]
    for child in children:
        child.start()
    for child in children:
        child.join(60)
    assert [c.exitcode for c in children] == [0, 0]
    assert len(store) == 1 + 100 and store.get("k99") == {"i": 99} and store.get("parent") == {"i": -1}
    store.close()


def test_a_corrupt_file_is_named_with_its_reset(tmp_path):
    path = tmp_path / "c.sqlite"
    path.write_bytes(b"not a database" * 100)
    with pytest.raises(CorruptCache, match=f"{path}: corrupt response cache .*rm {path}"):
        ResponseStore(path)


def test_a_folder_is_no_cache_file(tmp_path):
    with pytest.raises(BadInput, match="must be a file, this is a folder"):
        ResponseStore(tmp_path)
