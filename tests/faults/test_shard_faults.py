"""Shards that are not what the manifest says, even when rehashed into it: a FIFO or a link to
/dev/zero in a shard's place (which would block or hash forever), a truth column holding NaN or
of the wrong type. Readers refuse them with exit 2 naming the shard and the column, `verify`
reports them, and nothing else changes. Each case states the time it ends within."""

from __future__ import annotations

import hashlib
import json
import os
import time

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.faults.util import cli, digest

BOUND_S = 30.0  # each refusal is a stat or one shard's read, far under this on a loaded machine


def _shard(dataset, config: str, split: str):
    return sorted((dataset / config).glob(f"{split}-*.parquet"))[0]


def _rehash(dataset, shard) -> None:
    """Record the shard's new bytes in the manifest, as an attacker (or a careless tool) would."""
    manifest = json.loads((dataset / "manifest.json").read_text())
    rel = shard.relative_to(dataset).as_posix()
    manifest["files"][rel] = {
        "sha256": hashlib.sha256(shard.read_bytes()).hexdigest(),
        "bytes": shard.stat().st_size,
    }
    (dataset / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _set_column(shard, name: str, values, kind) -> None:
    table = pq.read_table(shard)
    i = table.schema.get_field_index(name)
    table = table.set_column(i, pa.field(name, kind), pa.array(values, kind))
    pq.write_table(table, shard)


def _timed(capsys, *args):
    started = time.monotonic()
    code, err = cli(capsys, *args)
    return code, err, time.monotonic() - started


@pytest.mark.parametrize("kind", ["fifo", "dev_zero"])
def test_a_fifo_or_a_link_to_dev_zero_in_a_shards_place_is_refused_at_once(dataset, oracle, capsys, kind):
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    shard.unlink()
    if kind == "fifo":
        os.mkfifo(shard)
        words = "a named pipe (FIFO), not a regular file"
    else:
        shard.symlink_to("/dev/zero")
        words = "a symbolic link to /dev/zero, outside the dataset folder"
    before = digest(dataset.parent) if kind == "dev_zero" else None
    results = dataset.parent / "results.json"
    for args in (
        ("score", preds, "--dataset", dataset, "--split", split, "--json", results),
        ("predict", "--baseline", "oracle", "--dataset", dataset, "--config", "stage2", "--split", split,
         "--out", dataset.parent / "again.jsonl"),
    ):  # fmt: skip
        code, err, took = _timed(capsys, *args)
        assert code == 2 and f"{shard}: {words}" in err and took < BOUND_S
    code, err, took = _timed(capsys, "verify", dataset)
    assert code == 2 and f"changed: {shard.relative_to(dataset).as_posix()}" in err and took < BOUND_S
    assert not results.exists() and not (dataset.parent / "again.jsonl").exists()
    if before is not None:
        assert digest(dataset.parent) == before


def test_a_shard_of_another_size_is_refused_without_hashing(dataset, oracle, capsys, monkeypatch):
    from moral_bench import integrity

    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    with shard.open("ab") as fh:
        fh.write(b"\0" * 10)
    monkeypatch.setattr(integrity, "sha256_file", lambda path: pytest.fail(f"hashed {path}"))
    code, err, took = _timed(capsys, "score", preds, "--dataset", dataset, "--split", split)
    assert code == 2 and took < BOUND_S
    assert f"{shard}: {shard.stat().st_size} bytes differ from the {shard.stat().st_size - 10} bytes" in err


def test_a_same_size_change_is_caught_by_the_hash(dataset, oracle, capsys):
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    code, err, _ = _timed(capsys, "score", preds, "--dataset", dataset, "--split", split)
    assert code == 2 and f"{shard}: SHA-256 " in err and "the shard changed after the build" in err


@pytest.mark.parametrize(
    ("column", "values", "kind", "words"),
    [
        ("truth_ttc_s", "nan", pa.float64(), "column 'truth_ttc_s' row 0: nan is not a finite number"),
        (
            "truth_closing_speed_mps",
            "inf",
            pa.float64(),
            "column 'truth_closing_speed_mps' row 0: inf is not a finite number",
        ),
        ("truth_ttc_s", "text", pa.string(), "column 'truth_ttc_s' is string, expected a number column"),
        ("truth_action", "number", pa.int64(), "column 'truth_action' is int64, expected a string column"),
        ("query_zones", "text", pa.string(), "column 'query_zones' is string, expected a list of zone names"),
    ],
)
def test_a_rehashed_shard_with_a_broken_truth_column_is_refused_naming_it(
    dataset, oracle, capsys, column, values, kind, words
):
    """The manifest is rehashed, so the shard passes the hash check: the truth columns are checked
    where they are read (exit 2 naming shard and column), and `verify` reports the same."""
    split, preds = oracle
    shard = _shard(dataset, "stage2", split)
    n = pq.ParquetFile(shard).metadata.num_rows
    made = {"nan": [float("nan")] * n, "inf": [float("inf")] * n, "text": ["2.5"] * n, "number": [1] * n}[
        values
    ]
    _set_column(shard, column, made, kind)
    _rehash(dataset, shard)
    before = digest(dataset.parent)
    results = dataset.parent / "results.json"
    code, err, took = _timed(
        capsys, "score", preds, "--dataset", dataset, "--split", split, "--json", results
    )
    assert code == 2 and took < BOUND_S, err
    assert f"{shard}: {words}" in err and "internal error" not in err
    code, err, took = _timed(capsys, "verify", dataset)
    assert code == 2 and took < BOUND_S
    assert f"{shard.relative_to(dataset).as_posix()}: " in err and column in err
    assert digest(dataset.parent) == before and not results.exists()


def test_verify_checks_the_shard_schema_against_the_features(dataset, capsys):
    shard = _shard(dataset, "stage1", "train")
    table = pq.read_table(shard)
    table = table.append_column("smuggled", pa.array(["x"] * table.num_rows))
    pq.write_table(table, shard)
    _rehash(dataset, shard)
    code, err, took = _timed(capsys, "verify", dataset)
    assert code == 2 and took < BOUND_S
    assert f"{shard.relative_to(dataset).as_posix()}: column 'smuggled' is not in the features" in err


def test_an_untouched_dataset_still_verifies(dataset, capsys):
    code, err, took = _timed(capsys, "verify", dataset)
    assert code == 0 and took < BOUND_S, err
