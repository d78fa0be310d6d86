"""Verdicts belong to the outputs they judged: each verdict records the SHA-256 of its output and the
verdicts' sidecar the predictions file; `score --verdicts` and the viewer refuse (exit 2, naming the
verdicts file and the first mismatching id) verdicts of other outputs."""

from __future__ import annotations

import hashlib
import json
import random

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.judges.run import write_verdicts
from moral_bench.judges.verdicts import Verdict, output_sha256, read_verdicts, read_verdicts_run
from moral_bench.results import file_sha256
from tests.dataset_fixture import random_stage2, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds"), stage2={"test": random_stage2(random.Random(3), 12)})


@pytest.fixture(scope="module")
def oracle(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("preds") / "oracle.jsonl"
    return write_reference_predictions(dataset, "stage2", "test", "oracle", out)


def _lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text("utf-8").splitlines()]


def _judged(predictions, out):
    """Verdicts (score 4) of every output of `predictions`, each recording the output it judged."""
    verdicts = [
        Verdict(row["id"], 4, None, "ok", None, "judge-x", "2", False).judged(row["output"])
        for row in _lines(predictions)
    ]
    return write_verdicts(verdicts, out, predictions)


def _edited(predictions, out, index: int):
    """A copy of `predictions` whose line `index` holds another output; returns (path, its id)."""
    rows = _lines(predictions)
    rows[index]["output"] += " (edited)"
    out.write_text("".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows), "utf-8")
    return out, rows[index]["id"]


def test_a_verdict_records_the_sha256_of_the_output_it_judged(oracle, tmp_path):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    first = _lines(oracle)[0]
    row = read_verdicts(verdicts)[0]
    assert row["output_sha256"] == hashlib.sha256(first["output"].encode("utf-8")).hexdigest()
    assert row["output_sha256"] == output_sha256(first["output"])
    judged = read_verdicts_run(verdicts).predictions
    assert (judged.path, judged.sha256) == (str(oracle), file_sha256(oracle))


def test_score_takes_the_verdicts_of_its_own_outputs(dataset, oracle, tmp_path, capsys):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    out = tmp_path / "r.json"
    assert main(["score", str(oracle), "--dataset", str(dataset), "--verdicts", str(verdicts),
                 "--json", str(out), "--no-progress"]) == 0  # fmt: skip
    assert json.loads(out.read_text("utf-8"))["judge"]["model"] == "judge-x"


def test_score_refuses_verdicts_of_other_outputs(dataset, oracle, tmp_path, capsys):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    other, rid = _edited(oracle, tmp_path / "other.jsonl", 3)
    out = tmp_path / "r.json"
    code = main(["score", str(other), "--dataset", str(dataset), "--verdicts", str(verdicts),
                 "--json", str(out), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and str(verdicts) in err and repr(rid) in err, err
    assert not out.exists()


def test_the_first_mismatching_id_is_named(oracle, tmp_path):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    rows = _lines(oracle)
    for k in (5, 2):
        rows[k]["output"] = "F: empty"
    other = tmp_path / "other.jsonl"
    other.write_text("".join(json.dumps(r) + "\n" for r in rows), "utf-8")
    with pytest.raises(BadInput) as info:
        read_verdicts(verdicts, belonging_to=other)
    assert repr(rows[2]["id"]) in str(info.value) and repr(rows[5]["id"]) not in str(info.value)


def test_a_verdict_of_an_id_the_predictions_lack_is_refused(oracle, tmp_path):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    rows = _lines(oracle)[1:]
    fewer = tmp_path / "fewer.jsonl"
    fewer.write_text("".join(json.dumps(r) + "\n" for r in rows), "utf-8")
    with pytest.raises(BadInput, match="no output of that id"):
        read_verdicts(verdicts, belonging_to=fewer)


def test_a_recorded_hash_of_the_wrong_shape_is_refused(oracle, tmp_path):
    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    rows = _lines(verdicts)
    rows[0]["output_sha256"] = "abc"
    verdicts.write_text("".join(json.dumps(r) + "\n" for r in rows), "utf-8")
    with pytest.raises(BadInput, match='line 1: field "output_sha256"'):
        read_verdicts(verdicts)


def test_the_viewer_refuses_verdicts_of_other_outputs(dataset, oracle, tmp_path):
    from moral_bench.leaderboard.viewer.load import load_run

    verdicts = _judged(oracle, tmp_path / "v.jsonl")
    other, rid = _edited(oracle, tmp_path / "other.jsonl", 0)
    results = tmp_path / "r.json"
    assert (
        main(["score", str(other), "--dataset", str(dataset), "--json", str(results), "--no-progress"]) == 0
    )
    with pytest.raises(BadInput) as info:
        load_run(results, other, verdicts)
    assert info.value.exit_code == 2 and str(verdicts) in str(info.value) and repr(rid) in str(info.value)
    assert load_run(results, other, _judged(other, tmp_path / "w.jsonl")).verdicts
