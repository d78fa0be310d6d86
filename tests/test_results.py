"""The results contract (schemas/results.schema.json): what score writes validates; the one reader
refuses a file with a field removed or of the wrong type, naming the field and the file."""

import json
import random
from pathlib import Path

import jsonschema
import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.errors import BadInput
from moral_bench.results import RESULTS_SCHEMA, read_results, results_schema, write_results
from moral_bench.scoring import score
from moral_bench.spec import SPEC_VERSION
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Results of the oracle and blind baselines on both configs, as score computes them."""
    tmp = tmp_path_factory.mktemp("results")
    rng = random.Random(2)
    root = write_dataset(
        tmp / "ds", stage1={"test": random_stage1(rng, 24)}, stage2={"test": random_stage2(rng, 32)}
    )
    out = {}
    for config in ("stage1", "stage2"):
        for baseline in ("oracle", "blind"):
            preds = write_reference_predictions(
                root, config, "test", baseline, tmp / f"{baseline}.{config}.jsonl"
            )
            out[(config, baseline)] = score(preds, root, bootstrap_samples=50)
    return out


def test_the_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(results_schema())
    assert results_schema()["properties"]["schema"] == {"enum": [RESULTS_SCHEMA]}


@pytest.mark.parametrize(
    "key", [("stage1", "oracle"), ("stage1", "blind"), ("stage2", "oracle"), ("stage2", "blind")]
)
def test_what_score_writes_validates_and_reads_back(written, tmp_path, key):
    results = written[key]
    jsonschema.Draft202012Validator(results_schema()).validate(json.loads(json.dumps(results)))
    path = write_results(results, tmp_path / "r.json")
    back = read_results(path)
    assert back == json.loads(path.read_text())
    assert back["provenance"]["spec_version"] == SPEC_VERSION == "1.2"
    assert back["provenance"]["bootstrap_unit"] == "scene"
    clusters = back["frame_sums"]["clusters"]
    assert len(clusters) == back["provenance"]["bootstrap_clusters"] == len(set(clusters))
    assert back["provenance"]["few_clusters"] is (len(clusters) < 10)


def _refused(tmp_path, results, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(results))
    with pytest.raises(BadInput, match=match) as info:
        read_results(path)
    assert str(path) in str(info.value)
    return str(info.value)


@pytest.mark.parametrize(
    ("field", "match"),
    [
        (("frame_sums",), 'field "frame_sums"'),
        (("dataset", "manifest_sha256"), 'field "dataset.manifest_sha256"'),
        (("provenance", "spec_version"), 'field "provenance.spec_version"'),
        (("metrics",), 'field "metrics"'),
    ],
)
def test_a_removed_field_is_refused_by_name(written, tmp_path, field, match):
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    node = results
    for part in field[:-1]:
        node = node[part]
    del node[field[-1]]
    assert "is a required property" in _refused(tmp_path, results, match)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        (("predictions", "records"), "12", 'field "predictions.records"'),
        (("metrics", "action_accuracy"), "high", 'field "metrics.action_accuracy"'),
        (("intervals", "action_accuracy"), [0.1], 'field "intervals.action_accuracy"'),
        (("dataset", "config"), "stage3", 'field "dataset.config"'),
        (("frame_sums", "clusters"), "f1", 'field "frame_sums.clusters"'),
        (("predictions", "scored_ids_sha256"), "abc", 'field "predictions.scored_ids_sha256"'),
    ],
)
def test_a_field_of_the_wrong_type_is_refused_by_name(written, tmp_path, field, value, match):
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    results[field[0]][field[1]] = value
    _refused(tmp_path, results, match)


def test_frame_sums_must_be_consistent(written, tmp_path):
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    results["frame_sums"]["columns"][0].pop()
    n = len(results["frame_sums"]["clusters"])
    _refused(tmp_path, results, rf'field "frame_sums.columns.0": {n - 1} sums for {n} clusters')
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    columns = len(results["frame_sums"]["columns"])
    results["frame_sums"]["metrics"]["parse_rate"] = [0, columns]
    _refused(
        tmp_path, results, rf'field "frame_sums.metrics.parse_rate": column {columns} of {columns} columns'
    )


def test_other_files_and_old_results_are_refused(written, tmp_path):
    results = json.loads(json.dumps(written[("stage1", "oracle")]))
    for old in ("v1", "v2"):
        results["schema"] = f"moral-bench/results/{old}"
        _refused(
            tmp_path,
            results,
            "results v1 and v2 predate SPEC v1.2's scene bootstrap: score the predictions again",
        )
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    with pytest.raises(BadInput, match='"schema" must be "moral-bench/results/v3", got \'list\''):
        read_results(path)
    path.write_text("{not json")
    with pytest.raises(BadInput, match="not a readable results JSON file"):
        read_results(path)


def test_the_writer_refuses_to_write_what_the_reader_would_refuse(written, tmp_path):
    results = json.loads(json.dumps(written[("stage1", "blind")]))
    del results["run"]["name"]
    with pytest.raises(ValueError, match='field "run.name"'):
        write_results(results, tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()


def test_the_results_fixtures_are_what_the_writer_writes_now(tmp_path):
    # tests/data/results/*.stage?.json (read by the leaderboard tests) come from generate.py; a
    # change of the scorer or the contract shows here first: regenerate them, then the goldens.
    import importlib.util

    path = Path(__file__).parent / "data" / "results" / "generate.py"
    spec = importlib.util.spec_from_file_location("results_fixtures", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    drifted = [
        p.name for p in module.generate(tmp_path) if p.read_bytes() != (path.parent / p.name).read_bytes()
    ]
    assert not drifted, f"run `.venv/bin/python {path.relative_to(path.parents[3])}`: {drifted} drifted"
    for p in path.parent.glob("*.stage?.json"):
        read_results(p)


def test_frame_sums_are_written_one_line_per_column_and_read_back_exactly(written, tmp_path):
    results = written[("stage2", "oracle")]
    path = write_results(results, tmp_path / "r.json")
    lines = path.read_text().splitlines()
    columns = results["frame_sums"]["columns"]
    assert sum(
        line.strip().startswith("[") and line.strip().rstrip(",").endswith("]") for line in lines
    ) >= len(columns)
    assert read_results(path)["frame_sums"] == json.loads(json.dumps(results["frame_sums"]))
    odd = json.loads(json.dumps(results))
    odd["run"]["name"] = "@@moral-bench frame_sums clusters@@"  # the writer's own placeholder, as data
    assert read_results(write_results(odd, tmp_path / "odd.json")) == odd


def test_frame_ids_and_sums_are_checked_by_the_reader(written, tmp_path):
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    results["frame_sums"]["columns"][0][0] = "8"
    _refused(tmp_path, results, r'field "frame_sums.columns.0": every per-cluster sum must be a number')
    results = json.loads(json.dumps(written[("stage2", "oracle")]))
    results["frame_sums"]["clusters"].reverse()
    _refused(
        tmp_path, results, r'field "frame_sums.clusters": must be distinct cluster id strings in sorted order'
    )
