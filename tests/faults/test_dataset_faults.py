"""Readers of a dataset folder refuse files that differ from the manifest, `verify` catches an
edited manifest, and bad or binary inputs are named with exit 2 (never a traceback, never a silent wrong score).
Each case also checks that nothing the user holds was changed (predictions, caches)."""

from __future__ import annotations

import errno
import json
import os
import sqlite3

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from moral_bench.builders.teachers.cache import CACHE_FILE, ResponseCache
from moral_bench.cache import CorruptCache
from moral_bench.errors import BadInput
from moral_bench.judges.cache import VerdictCache
from tests.faults.util import cli, digest, stage2_split

BINARY = bytes(range(256)) * 8  # not UTF-8 from its 129th byte on, and full of NUL bytes


def _shard(dataset, config: str, split: str):
    return sorted((dataset / config).glob(f"{split}-*.parquet"))[0]


def _rewrite_truth(shard) -> None:
    """Flip every record's factual action: a rewritten truth column, the file still valid parquet."""
    table = pq.read_table(shard)
    i = table.schema.get_field_index("truth_action_factual")
    flipped = ["BRAKE" if a == "MAINTAIN" else "MAINTAIN" for a in table.column(i).to_pylist()]
    pq.write_table(
        table.set_column(i, table.schema.field(i), pa.array(flipped, table.schema.field(i).type)), shard
    )


def test_score_refuses_a_shard_rewritten_after_the_build(dataset, oracle, capsys):
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    _rewrite_truth(shard)
    before = preds.read_bytes()
    results = dataset.parent / "results.json"
    code, err = cli(capsys, "score", preds, "--dataset", dataset, "--split", split, "--json", results)
    assert code == 2
    # the size differs (the flipped actions are longer or shorter), so the shard is refused unread
    assert f"{shard}: " in err and "in manifest.json: the shard changed after the build" in err
    assert not results.exists() and preds.read_bytes() == before


def test_predict_and_judge_refuse_a_rewritten_shard(dataset, oracle, capsys):
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    _rewrite_truth(shard)
    out = dataset.parent / "again.jsonl"
    args = ("predict", "--baseline", "oracle", "--dataset", dataset, "--config", "stage2", "--split", split)
    code, err = cli(capsys, *args, "--out", out)
    assert (
        code == 2 and f"{shard}: " in err and "the shard changed after the build" in err and not out.exists()
    )
    verdicts = dataset.parent / "verdicts.jsonl"
    judge = ("judge", preds, "--dataset", dataset, "--split", split, "--judge-url", "http://127.0.0.1:9/v1")
    code, err = cli(capsys, *judge, "--judge-model", "m", "--no-cache", "--out", verdicts)
    assert code == 2 and f"{shard}: " in err and "the shard changed after the build" in err
    assert not verdicts.exists()


def test_a_shard_the_manifest_does_not_list_is_refused(dataset, oracle, capsys):
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    extra = shard.with_name(f"{split}-00009-of-00009.parquet")
    extra.write_bytes(shard.read_bytes())
    code, err = cli(capsys, "score", preds, "--dataset", dataset, "--split", split)
    assert code == 2 and f"{extra}: not listed in {dataset / 'manifest.json'}" in err


def test_verify_names_a_rewritten_shard(dataset, capsys):
    shard = _shard(dataset, "stage2", stage2_split(dataset))
    _rewrite_truth(shard)
    code, err = cli(capsys, "verify", dataset)
    assert code == 2 and f"  changed: {shard.relative_to(dataset).as_posix()}" in err


def _edit_manifest(dataset, edit) -> None:
    path = dataset / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest, indent=2) + "\n")


def _swap_splits(m):
    m["splits"]["train"], m["splits"]["test"] = m["splits"]["test"], m["splits"]["train"]


def _drop_row(m):
    m["rows"]["stage1"]["train"] -= 1


def _move_token(m):
    m["splits"]["validation"].append(m["splits"]["train"][0])


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            lambda m: m.update(dataset_version="9.9.9"),
            "\"dataset_version\" '9.9.9' is not the version the dataset card",
        ),
        (
            lambda m: m.update(dataset_version="v1"),
            "\"dataset_version\" must be a semantic version, got 'v1'",
        ),
        (
            lambda m: m.update(renderer_version=None),
            '"renderer_version" must be a non-empty string, got None',
        ),
        (_swap_splits, '"splits".train differs from the sample tokens of frames/train shards'),
        (_drop_row, '"rows".stage1.train is'),
        (_move_token, '"splits": sample '),
        (
            lambda m: m.update(schema="moral-bench/manifest/v0"),
            "\"schema\" must be 'moral-bench/manifest/v1'",
        ),
    ],
    ids=["version", "semver", "renderer", "splits", "rows", "token_in_two_splits", "schema"],
)
def test_verify_refuses_an_edited_manifest(dataset, capsys, edit, expected):
    _edit_manifest(dataset, edit)
    code, err = cli(capsys, "verify", dataset)
    assert code == 2
    assert f"  manifest.json: {expected}" in err


def test_verify_names_a_token_in_two_splits(dataset, capsys):
    _edit_manifest(dataset, _move_token)
    token = json.loads((dataset / "manifest.json").read_text())["splits"]["train"][0]
    code, err = cli(capsys, "verify", dataset)
    assert code == 2
    assert f'  manifest.json: "splits": sample {token} is in both train and validation' in err


def test_verify_passes_the_untouched_folder(dataset, capsys):
    capsys.readouterr()
    from moral_bench.cli import main

    assert main(["verify", str(dataset)]) == 0
    assert "ok: " in capsys.readouterr().out


@pytest.mark.parametrize("command", ["score", "validate"])
def test_a_predictions_file_that_does_not_exist_says_so(dataset, capsys, command):
    missing = dataset.parent / "nope.jsonl"
    code, err = cli(capsys, command, missing, "--dataset", dataset)
    assert code == 2
    assert f"{missing}: no such predictions file" in err
    assert "cannot infer the config" not in err


def test_a_binary_verdicts_file_is_named(dataset, oracle, capsys):
    split, preds = oracle
    verdicts = dataset.parent / "verdicts.jsonl"
    verdicts.write_bytes(b"\xff\xfe" + BINARY)  # a UTF-16 byte-order mark, then binary
    code, err = cli(capsys, "score", preds, "--dataset", dataset, "--split", split, "--verdicts", verdicts)
    assert code == 2
    assert f"{verdicts} line 1: not UTF-8 text; a verdicts file is JSON Lines" in err


def test_a_binary_results_file_is_named(tmp_path, capsys):
    results = tmp_path / "results.json"
    results.write_bytes(BINARY)
    code, err = cli(capsys, "leaderboard", results, "--out", tmp_path / "lb")
    assert code == 2 and f"{results}: not UTF-8 text" in err
    code, err = cli(capsys, "compare", results, results)
    assert code == 2 and f"{results}: not a readable results JSON file" in err


def test_a_corrupt_verdict_cache_is_named_with_its_reset(dataset, oracle, capsys):
    split, preds = oracle
    cache = dataset.parent / "verdicts.sqlite"
    cache.write_bytes(b"not an sqlite database " + BINARY)
    before = cache.read_bytes()
    judge = ("judge", preds, "--dataset", dataset, "--split", split, "--judge-url", "http://127.0.0.1:9/v1")
    code, err = cli(
        capsys, *judge, "--judge-model", "m", "--cache", cache, "--out", dataset.parent / "v.jsonl"
    )
    assert code == 2
    assert f"{cache}: corrupt verdict cache (file is not a database); delete it (rm {cache})" in err
    assert cache.read_bytes() == before  # the cache is reported, never silently replaced


def test_a_verdict_cache_with_a_corrupt_page_is_named(tmp_path):
    path = tmp_path / "v.sqlite"
    with VerdictCache(path) as cache:
        for i in range(200):
            args = {"record_id": f"r{i}", "judge_model": "m", "rubric_version": "1", "score": 3}
            cache.put(f"k{i}", **args, rationale="x" * 500, reasoning=None)
    with sqlite3.connect(path) as conn:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(path.read_bytes())
    page = 4096
    data[2 * page : 6 * page] = b"\xff" * (4 * page)  # overwrite b-tree pages, keep the header
    path.write_bytes(bytes(data))
    with (
        pytest.raises(CorruptCache, match=rf"{path}: corrupt verdict cache \(.*\); delete it"),
        VerdictCache(path) as cache,
    ):
        cache.get_many([f"k{i}" for i in range(200)])


def test_a_corrupt_teacher_cache_is_named_with_its_reset(tmp_path):
    cache = ResponseCache(tmp_path / "cache")
    cache.put("ab" + "0" * 62, {"text": "answer"})
    assert ResponseCache(tmp_path / "cache").get("ab" + "0" * 62) == {"text": "answer"}  # a rerun reads it
    store = tmp_path / "cache" / CACHE_FILE
    for leftover in store.parent.glob(CACHE_FILE + "-*"):  # the WAL and shared-memory files
        leftover.unlink()
    store.write_bytes(BINARY)
    with pytest.raises(CorruptCache, match=f"{store}: corrupt teacher cache .*delete {tmp_path / 'cache'}"):
        ResponseCache(tmp_path / "cache")


def test_a_teacher_cache_path_that_is_a_file_is_bad_input(tmp_path):
    path = tmp_path / "cache"
    path.write_text("x")
    with pytest.raises(BadInput, match=f"{path}: the teacher cache must be a folder"):
        ResponseCache(path)


def test_score_refusals_leave_the_dataset_untouched(dataset, oracle, capsys):
    split, preds = oracle
    before = digest(dataset)
    cli(capsys, "score", preds, "--dataset", dataset, "--split", split, "--verdicts", os.devnull)
    assert digest(dataset) == before


class _FullDisk:
    """A text file that takes `room` characters, then fails as a full disk does."""

    def __init__(self, path, room: int):
        self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed by __exit__)
        self._room = room

    def write(self, text: str) -> int:
        if len(text) > self._room:
            self._file.write(text[: self._room])
            self._file.flush()
            raise OSError(errno.ENOSPC, "No space left on device")
        self._room -= len(text)
        return self._file.write(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._file.close()


def test_a_full_disk_keeps_the_old_predictions_and_leaves_no_tmp(dataset, oracle, monkeypatch, capsys):
    from moral_bench import integrity

    split, preds = oracle
    before = preds.read_bytes()
    monkeypatch.setattr(integrity, "open", lambda path, *a, **k: _FullDisk(path, 500), raising=False)
    args = ("predict", "--baseline", "oracle", "--dataset", dataset, "--config", "stage2", "--split", split)
    code, err = cli(capsys, *args, "--out", preds)
    assert code == 2
    assert f"{preds}: No space left on device; nothing was written" in err
    assert preds.read_bytes() == before
    assert [p.name for p in preds.parent.iterdir() if p.name.endswith(".tmp")] == []


def test_a_full_disk_while_writing_verdicts_leaves_no_partial_file(tmp_path, monkeypatch):
    from moral_bench import integrity
    from moral_bench.judges.run import write_verdicts
    from moral_bench.judges.verdicts import Verdict

    monkeypatch.setattr(integrity, "open", lambda path, *a, **k: _FullDisk(path, 10), raising=False)
    out = tmp_path / "verdicts.jsonl"
    verdicts = [Verdict("s2-t-decision-0", 4, None, "fine", None, "m", "1", False)]
    with pytest.raises(BadInput, match=f"{out}: No space left on device; nothing was written"):
        write_verdicts(verdicts, out)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("name", "data", "expected"),
    [
        (
            "nul",
            b"\x00\x01binary",
            "nul.jsonl: binary data (NUL byte at offset 0); expected UTF-8 JSON Lines",
        ),
        ("array", b'[{"id": "a"}]\n', "array.jsonl line 1: the file is a JSON array; write JSON Lines"),
        ("empty", b"", 'empty.jsonl: file is empty: expected one {"id": ..., "output": ...} object per line'),
        ("bad_id", b'{"id": 5, "output": ""}\n', 'bad_id.jsonl line 1: "id" must be a string, got number 5'),
        ("not_json", b"not json\n", "not_json.jsonl line 1: invalid JSON: Expecting value at column 1"),
    ],
)
@pytest.mark.parametrize("command", ["validate", "score"])
def test_malformed_predictions_keep_working(dataset, oracle, capsys, command, name, data, expected):
    """Cases that worked before the fault suite existed, kept working: exit 2, the file and line named,
    no results written, the predictions file untouched."""
    split, _ = oracle
    preds = dataset.parent / f"{name}.jsonl"
    preds.write_bytes(data)
    results = dataset.parent / "results.json"
    extra = ("--json", results) if command == "score" else ()
    code, err = cli(
        capsys, command, preds, "--dataset", dataset, "--config", "stage2", "--split", split, *extra
    )
    assert code == 2 and "Traceback" not in err
    assert f"error: {preds}: " in err  # the full path first, then each problem by file name and line
    assert f"\n{expected}" in err
    assert preds.read_bytes() == data and not results.exists()


def test_a_full_disk_while_writing_results_keeps_the_old_file(dataset, oracle, monkeypatch, capsys):
    from moral_bench import integrity

    split, preds = oracle
    out = dataset.parent / "results.json"
    out.write_text("old results\n")
    real_open = open  # score also reads through integrity (the shard hashes): only writes fail

    def full_disk_open(path, mode="r", *args, **kwargs):
        return _FullDisk(path, 500) if "w" in mode else real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(integrity, "open", full_disk_open, raising=False)
    code, err = cli(
        capsys, "score", preds, "--dataset", dataset, "--config", "stage2", "--split", split, "--json", out
    )
    assert code == 2, err
    assert f"{out}: No space left on device; nothing was written" in err
    assert out.read_text() == "old results\n"
    assert [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")] == []
