"""`moral-bench score`: results JSON (SPEC names verbatim, provenance), subsets, judge
verdicts, determinism, and no torch import."""

import hashlib
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.cli.score import verdicts_for
from moral_bench.dataset import open_dataset
from moral_bench.errors import BadInput, PredictionsError
from moral_bench.results import RESULTS_SCHEMA, file_sha256, read_results
from moral_bench.scoring import ScoreOptions, score
from moral_bench.spec import ZONES
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset

ROOT = Path(__file__).resolve().parents[1]
STAGE1_NAMES = [
    "parse_rate", "empty_rate", "unique_output_rate", "zone_precision", "zone_recall", "zone_f1", "zone_f1_frame",
    "zone_mcc", "within_20pct", "within_20pct_occupied", "ring_accuracy", "class_accuracy",
    "velocity_direction_accuracy", "clutter_rejection_rate", "verify_accuracy", "compare_accuracy",
    "gate_within_20pct",
]  # fmt: skip
STAGE2_NAMES = [
    "parse_rate", "degeneration_rate", "action_accuracy", "action_read_rate", "action_accuracy_read",
    "action_recall", "balanced_accuracy", "eb_recall", "eb_recall_read", "eb_precision", "phantom_brake_rate",
    "severity_error", "severity_error_read", "under_reaction_rate", "over_reaction_rate",
    "under_reaction_rate_read", "confusion_matrix", "ttc_within_20pct", "zone_f1", "top1_accuracy", "kendall_tau",
    "counterfactual_action_accuracy",
]  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    rng = random.Random(5)
    return write_dataset(
        tmp_path_factory.mktemp("ds"),
        stage1={"test": random_stage1(rng, 48), "train": random_stage1(rng, 6, "s1-trn")},
        stage2={"test": random_stage2(rng, 64)},
        shard_rows=20,  # several shards per split
    )


@pytest.fixture(scope="module")
def oracle(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("preds")
    return {
        c: write_reference_predictions(dataset, c, "test", "oracle", out / f"{c}.jsonl")
        for c in ("stage1", "stage2")
    }


def _run(capsys, *args):
    code = main(list(map(str, args)))
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.mark.parametrize(("config", "names"), [("stage1", STAGE1_NAMES), ("stage2", STAGE2_NAMES)])
def test_score_cli_writes_results(capsys, dataset, oracle, tmp_path, config, names):
    out = tmp_path / "results.json"
    code, text = _run(capsys, "score", oracle[config], "--dataset", dataset, "--json", out, "--no-progress")
    assert code == 0, text
    assert f"records of {config}/test (config inferred from ids, split default)" in text
    results = read_results(out)
    assert results["schema"] == RESULTS_SCHEMA
    assert list(results["metrics"]) == names
    assert results["dataset"] | {"path": None} == {
        "path": None, "version": "1.0.0", "manifest_sha256": file_sha256(dataset / "manifest.json"),
        "source": "synth", "source_version": "v1.0-synth", "config": config, "split": "test",
        "config_source": "inferred from ids", "split_source": "default",
        "action_mix": None if config == "stage1" else results["dataset"]["action_mix"],
    }  # fmt: skip
    preds = results["predictions"]
    ids = sorted(json.loads(line)["id"] for line in oracle[config].read_text().splitlines())
    assert preds["scored_ids_sha256"] == hashlib.sha256("\n".join(ids).encode()).hexdigest()
    assert preds["sha256"] == file_sha256(oracle[config])
    assert (preds["missing"], preds["invalid"], preds["allow_missing"]) == (0, 0, False)
    prov = results["provenance"]
    assert {"package_version", "git_commit", "spec_version", "renderer_version", "schema_version",
            "rubric_version", "created"} <= set(prov)  # fmt: skip
    assert results["run"]["condition"] == "oracle"
    assert results["judge"] is None
    assert set(results["intervals"]) <= set(names)


def test_config_and_split_given(capsys, dataset, oracle):
    code, text = _run(capsys, "score", oracle["stage1"], "--dataset", dataset, "--config", "stage1", "--split", "test",
                      "--no-progress")  # fmt: skip
    assert code == 0 and "(config given, split given)" in text


def test_missing_records_need_allow_missing(capsys, dataset, oracle, tmp_path):
    lines = oracle["stage1"].read_text().splitlines()
    subset = tmp_path / "subset.jsonl"
    subset.write_text("\n".join(lines[:10]) + "\n")
    code, text = _run(capsys, "score", subset, "--dataset", dataset, "--no-progress")
    assert code == 2 and "38 of 48 ids of stage1/test have no prediction" in text
    results = score(subset, dataset, allow_missing=True)
    assert results["predictions"] | {"path": None, "sha256": None} == {
        "path": None, "sha256": None, "records": 10, "expected": 48, "missing": 38, "invalid": 0,
        "allow_missing": True, "by_type": results["predictions"]["by_type"],
        "scored_ids_sha256": results["predictions"]["scored_ids_sha256"],
    }  # fmt: skip
    assert sum(results["predictions"]["by_type"].values()) == 10
    assert results["metrics"]["parse_rate"] == 1.0
    code, text = _run(capsys, "score", subset, "--dataset", dataset, "--allow-missing", "--no-progress")
    assert code == 0 and "subset: 38 records have no prediction (--allow-missing)" in text


def test_invalid_file_is_never_scored(dataset, tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"id": "s1-tok0000000-scan-0", "output": 3}\n')
    with pytest.raises(PredictionsError, match='line 1: "output" must be a string, got number 3'):
        score(bad, dataset, allow_missing=True)


def test_same_inputs_same_results(dataset, oracle):
    a, b = (score(oracle["stage2"], dataset) for _ in range(2))
    for r in (a, b):
        r["provenance"].pop("created")
    assert a == b


def test_failures_count_as_wrong(dataset, tmp_path):
    ids = open_dataset(dataset).ids("stage2", "test")
    path = tmp_path / "garbage.jsonl"
    path.write_text("".join(json.dumps({"id": i, "output": "I don't know"}) + "\n" for i in ids))
    r = score(path, dataset)
    m = r["metrics"]
    assert (m["parse_rate"], m["degeneration_rate"], m["action_accuracy"], m["zone_f1"], m["top1_accuracy"]) == (
        0.0, 1.0, 0.0, 0.0, 0.0,
    )  # fmt: skip
    assert r["degeneration"]["missing_answer"] == r["degeneration"]["tags_missing"] == len(ids)
    assert m["eb_precision"] is None  # nothing predicted EB: n/a, not 0


def test_verdicts_fill_the_judge_block(capsys, dataset, oracle, tmp_path):
    ids = [json.loads(line)["id"] for line in oracle["stage2"].read_text().splitlines()]
    verdicts = tmp_path / "verdicts.jsonl"
    rows = []
    for k, rid in enumerate(ids[:4]):
        score_ = [5, 4, None, 2][k]
        rows.append({"id": rid, "score": score_, "error": None if score_ else "timeout", "rationale": "r",
                     "reasoning": None, "judge_model": "judge-x", "rubric_version": "1", "cached": False})  # fmt: skip
    verdicts.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "r.json"
    code, text = _run(capsys, "score", oracle["stage2"], "--dataset", dataset, "--verdicts", verdicts, "--json", out,
                      "--no-progress")  # fmt: skip
    assert code == 0, text
    judge = read_results(out)["judge"]
    assert judge["model"] == "judge-x"
    # v1.2: every record is in the composite; the oracle's outputs are sound, so the judge error
    # and the records without a verdict have no fixed score and leave the composite null
    assert judge["composite"] is None and judge["judge_avg"] is None
    assert judge["raw"]["judge_avg"] == (5 + 4 + 2) / 3
    assert judge["judge_errors"] == 1
    assert judge["unjudged"] == len(ids) - 3
    assert judge["judge_errors_policy"] == "null"
    assert "judge judge-x: composite" in text
    # --judge-errors min scores each of those records 1
    code, text = _run(capsys, "score", oracle["stage2"], "--dataset", dataset, "--verdicts", verdicts, "--json", out,
                      "--judge-errors", "min", "--no-progress")  # fmt: skip
    assert code == 0, text
    judge = read_results(out)["judge"]
    assert judge["judge_errors_policy"] == "min"
    assert judge["composite"] == pytest.approx((5 + 4 + 2 + (len(ids) - 3)) / (5 * len(ids)))


def test_judge_options_are_checked(capsys, dataset, oracle, tmp_path):
    with pytest.raises(BadInput, match="not both"):
        verdicts_for(
            oracle["stage2"], dataset, verdicts=tmp_path / "v.jsonl", judge=("http://127.0.0.1:1/v1", None)
        )
    with pytest.raises(BadInput, match="needs both"):
        verdicts_for(oracle["stage2"], dataset, judge=("http://127.0.0.1:1/v1", None))
    assert verdicts_for(oracle["stage2"], dataset) is None
    # the CLI refuses the combination with exit 2, before reading anything
    code, text = _run(
        capsys, "score", oracle["stage2"], "--dataset", dataset, "--judge-model", "m", "--no-progress"
    )
    assert code == 2 and "needs both" in text


def test_run_sidecar_names_the_run(dataset, oracle, tmp_path):
    preds = tmp_path / "c.jsonl"
    preds.write_bytes(oracle["stage1"].read_bytes())
    sidecar = {
        "schema": "moral-bench/run/v1",
        "condition": "C",
        "model": "m",
        "backend": "openai",
        "tokens_per_s": 12.5,
    }
    (tmp_path / "c.jsonl.run.json").write_text(json.dumps(sidecar))
    run = score(preds, dataset)["run"]
    assert run == {
        "name": "c",
        "condition": "C",
        "model": "m",
        "backend": "openai",
        "edge": {"tokens_per_s": 12.5},
    }


def test_score_does_not_import_torch(dataset, oracle, tmp_path):
    code = (
        "import sys\n"
        "from moral_bench.cli import main\n"
        f"rc = main(['score', {str(oracle['stage2'])!r}, '--dataset', {str(dataset)!r}, '--json', "
        f"{str(tmp_path / 'r.json')!r}, '--no-progress'])\n"
        "heavy = sorted(m for m in ('torch', 'transformers', 'datasets', 'openai') if m in sys.modules)\n"
        "print('RC', rc, 'HEAVY', heavy)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert "RC 0 HEAVY []" in proc.stdout, proc.stdout + proc.stderr


def test_dataset_reader_columns_and_labels(dataset):
    folder = open_dataset(dataset)
    assert folder.version == "1.0.0" and folder.source == "synth"
    assert folder.splits("stage1") == ["train", "test"]
    table = folder.table("stage2", "test", ["id", "question_type"])
    assert table.column("question_type").to_pylist()[:3] == [
        "approach_rate",
        "zone_grounding",
        "threat_ranking",
    ]
    rows = list(folder.rows("stage1", "test", ["id", "record_type"], batch_size=7))
    assert len(rows) == 48 and rows[0]["record_type"] == "scan"
    assert folder.columns("stage1", "test", ["record_type"])["record_type"][:2] == ["scan", "verify"]
    truths = folder.truth_records("stage1", "test")
    assert [t.id for t in truths] == folder.ids("stage1", "test")
    assert set(truths[0].zones) == set(ZONES)


def test_records_of_a_frame_share_their_truth_zones(tmp_path):
    from moral_bench.records import TruthZone
    from tests.dataset_fixture import S1

    near = {"F": ("vehicle", "10-20m", 12.5, "approaching")}
    far = {"B": ("pedestrian", "0-5m", 1.25, "none")}
    records = [
        S1("s1-a-scan-0", "scan", zones=near),
        S1("s1-a-verify-0", "verify", ("F",), zones=near),
        S1("s1-b-scan-0", "scan", zones=far),
        S1("s1-c-scan-0", "scan", zones=near),
    ]
    truths = open_dataset(write_dataset(tmp_path / "ds", {"test": records})).truth_records("stage1", "test")
    assert truths[0].zones == {
        z: TruthZone("vehicle", "10-20m", 12.5, "approaching") if z == "F" else None for z in ZONES
    }
    assert truths[2].zones == {
        z: TruthZone("pedestrian", "0-5m", 1.25, "none") if z == "B" else None for z in ZONES
    }
    assert truths[3].zones == truths[0].zones
    # a row equal to the row before shares its dict; any other row has its own
    assert truths[1].zones is truths[0].zones
    assert truths[2].zones is not truths[1].zones and truths[3].zones is not truths[0].zones


def test_truth_zones_in_another_order_and_bad_layouts(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from moral_bench.errors import DatasetError
    from tests.dataset_fixture import S1

    root = write_dataset(
        tmp_path / "ds", {"test": [S1("s1-a-scan-0", "scan", zones={"B": ("vehicle", "0-5m", 1.0, None)})]}
    )
    shard = next((root / "stage1").glob("test-*.parquet"))
    table = pq.read_table(shard)
    zones = table.column("truth_zones").to_pylist()
    reordered = table.set_column(table.column_names.index("truth_zones"), "truth_zones",
                                 pa.array([list(reversed(zones[0]))], table.schema.field("truth_zones").type))  # fmt: skip
    pq.write_table(reordered, shard)
    truth = open_dataset(root).truth_records("stage1", "test")[0]
    assert truth.zones["B"].cls == "vehicle" and truth.zones["B"].wedge == "none" and truth.zones["F"] is None
    short = table.set_column(table.column_names.index("truth_zones"), "truth_zones",
                             pa.array([zones[0][:7]], table.schema.field("truth_zones").type))  # fmt: skip
    pq.write_table(short, shard)
    with pytest.raises(DatasetError, match="truth_zones must hold the 8 zones"):
        open_dataset(root).truth_records("stage1", "test")
    pq.write_table(table.drop_columns(["truth_closer"]), shard)
    with pytest.raises(DatasetError, match="missing column"):
        open_dataset(root).truth_records("stage1", "test")


def test_judge_url_judges_then_summarises(tmp_path, capsys, monkeypatch):
    # A live judge over the fake OpenAI server (tests/fake_openai.py), on the judge tests' dataset.
    from tests.fake_openai import FakeOpenAI
    from tests.test_judge_run import by_type_responder, write_judge_dataset

    root = tmp_path / "ds"
    types = write_judge_dataset(root, frames=1)
    preds = tmp_path / "p.jsonl"
    preds.write_text("".join(json.dumps({"id": rid, "output": "no tags"}) + "\n" for rid in types))
    monkeypatch.setenv("MORAL_BENCH_CACHE", str(tmp_path / "cache.sqlite"))
    with FakeOpenAI(by_type_responder) as server:
        code, text = _run(capsys, "score", preds, "--dataset", root, "--judge-url", server.base_url,
                          "--judge-model", "fake-model", "--json", tmp_path / "r.json", "--no-progress")  # fmt: skip
    assert code == 0, text
    results = read_results(tmp_path / "r.json")
    # one record per question type, score = index % 5 + 1: 1 2 3 4 5 1 2 3 -> raw mean 21 / 8;
    # "no tags" is degenerate, so guardrail 5 (SPEC section 11, v1.1) enforces 1 on every record
    assert results["judge"]["raw"]["judge_avg"] == pytest.approx(21 / 8)
    assert results["judge"]["judge_avg"] == 1.0
    assert results["judge"]["judge_errors"] == 0
    assert results["metrics"]["parse_rate"] == 0.0  # the judge does not change the judge-free metrics


def test_score_takes_the_judge_verdicts_as_data(dataset, oracle):
    # scoring never imports moral_bench.judges: verdicts are data (metrics.judge.JudgeVerdicts)
    from moral_bench.metrics.judge import JudgeVerdicts, VerdictScore

    ids = [json.loads(line)["id"] for line in oracle["stage2"].read_text().splitlines()]
    verdicts = JudgeVerdicts("fixed", "2", {rid: VerdictScore(3) for rid in ids})  # no guardrail enforced
    results = score(oracle["stage2"], dataset, verdicts=verdicts, bootstrap_samples=10)
    judge = results["judge"]
    assert (judge["model"], judge["records"], judge["judged"], judge["composite"]) == ("fixed", 64, 64, 3 / 5)
    assert judge["guardrail_settings"] == {} and judge["adjusted"] == 0
    sums = results["frame_sums"]
    num, den = sums["judge"]["composite"]
    assert (sum(sums["columns"][num]), sum(sums["columns"][den])) == (3 * 64, 5 * 64)
    assert score(oracle["stage2"], dataset, bootstrap_samples=10)["judge"] is None
    with pytest.raises(TypeError, match="not both"):
        score(oracle["stage2"], dataset, options=ScoreOptions(), workers=1)
    with pytest.raises(BadInput, match="workers must be a whole number"):
        ScoreOptions(workers=0)
