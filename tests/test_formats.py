"""One contract per file format: the dataset manifest, verdicts.jsonl and its run sidecar, train.json,
the predictions sidecar; and the schema-drift check of schemas/. For each: what the writer writes
validates against its schema in schemas/, and a file with one field removed or of the wrong type is refused by the one reader with exit 2 (BadInput)
and the field named. (Results JSON has its own test: tests/test_results.py.)"""

from __future__ import annotations

import dataclasses
import json
import shutil
from importlib import resources
from pathlib import Path

import jsonschema
import msgspec
import pytest

from moral_bench import spec
from moral_bench.baselines.train import (
    TrainConfig,
    TrainResult,
    read_train_record,
    write_train_record,
)
from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.judges.run import write_verdicts
from moral_bench.judges.verdicts import Verdict, read_verdicts, read_verdicts_run
from moral_bench.manifest import read_manifest
from moral_bench.results import sidecar_path


def _validator(name: str) -> jsonschema.Draft202012Validator:
    schema = json.loads(resources.files("moral_bench.schemas").joinpath(name).read_text("utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _refused(read, path, *named: str) -> str:
    """`read(path)` raises BadInput (exit 2) whose message names every string of `named`."""
    with pytest.raises(BadInput) as info:
        read(path)
    message = str(info.value)
    assert info.value.exit_code == 2
    assert all(name in message for name in named), message
    return message


# --- the dataset manifest ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def built(synth_root, tmp_path_factory) -> Path:
    from moral_bench.builders import build

    dataroot, version = synth_root
    out = tmp_path_factory.mktemp("formats") / "moral-bench"
    build.build_dataset(dataroot, version, out, frames=5, workers=1, seed=0, progress=False)
    return out


def _with_manifest(tmp_path: Path, manifest: dict) -> Path:
    folder = tmp_path / "ds"
    folder.mkdir(exist_ok=True)
    (folder / spec.MANIFEST_FILE).write_text(json.dumps(manifest), "utf-8")
    return folder


def test_manifest_written_by_build_validates(built):
    data = json.loads((built / spec.MANIFEST_FILE).read_text("utf-8"))
    _validator("manifest.schema.json").validate(data)
    manifest = read_manifest(built)
    assert manifest.built and manifest.data == data
    # the provenance a manifest carries (no commit: its SHA-256 names the dataset)
    assert (data["package_version"], data["spec_version"]) == ("0.1.0", spec.SPEC_VERSION)


def test_manifest_record_is_the_writers_type_and_the_readers(built):
    """The build writes the Manifest record; the reader gives it back, field for field, and
    writing it again gives the very bytes of manifest.json."""
    from moral_bench.builders import folder
    from moral_bench.errors import DatasetError
    from moral_bench.manifest import Manifest

    record = read_manifest(built).record
    assert isinstance(record, Manifest) and record.schema == spec.MANIFEST_SCHEMA
    again = built.parent / "again.json"
    folder.write_json(again, msgspec.to_builtins(record))
    assert again.read_bytes() == (built / spec.MANIFEST_FILE).read_bytes()
    with pytest.raises(DatasetError, match="not written by `moral-bench build`"):
        _ = read_manifest(_with_manifest(built.parent, {"files": {}})).record


@pytest.mark.parametrize("field", ["dataset_version", "files", "rows", "source"])
def test_manifest_with_a_field_removed_is_refused(built, tmp_path, field):
    data = json.loads((built / spec.MANIFEST_FILE).read_text("utf-8"))
    del data[field]
    _refused(read_manifest, _with_manifest(tmp_path, data), spec.MANIFEST_FILE, f'field "{field}"')


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("seed", "0", "seed"),
        ("dataset_version", 1.1, "dataset_version"),
        ("rows", {"stage1": {"test": -1}}, "rows.stage1.test"),
        ("files", {"README.md": {"sha256": "abc", "bytes": 1}}, "files.README.md.sha256"),
    ],
)
def test_manifest_with_a_wrong_type_is_refused(built, tmp_path, field, value, named):
    data = json.loads((built / spec.MANIFEST_FILE).read_text("utf-8"))
    data[field] = value
    _refused(read_manifest, _with_manifest(tmp_path, data), f'field "{named}"')


def test_hand_made_manifest_needs_only_types_and_what_the_caller_requires(tmp_path):
    folder = _with_manifest(tmp_path, {"dataset_version": "1.0.0", "source": "handmade"})
    assert not read_manifest(folder).built
    _refused(lambda f: read_manifest(f, require=("files",)), folder, 'field "files"')
    _with_manifest(tmp_path, {"dataset_version": "1.0.0", "seed": "zero"})
    _refused(read_manifest, folder, 'field "seed"')
    (folder / spec.MANIFEST_FILE).write_text("[1, 2]", "utf-8")
    _refused(read_manifest, folder, spec.MANIFEST_FILE, "expected a JSON object, got list")


def test_a_command_refuses_a_bad_manifest_with_exit_2(built, tmp_path, capsys):
    folder = tmp_path / "ds"
    shutil.copytree(built, folder)
    data = json.loads((folder / spec.MANIFEST_FILE).read_text("utf-8"))
    data["rows"] = "many"
    (folder / spec.MANIFEST_FILE).write_text(json.dumps(data), "utf-8")
    preds = tmp_path / "p.jsonl"
    preds.write_text(json.dumps({"id": "s1-x-scan-0", "output": "F: empty"}) + "\n", "utf-8")
    assert main(["score", str(preds), "--dataset", str(folder), "--config", "stage1"]) == 2
    assert 'field "rows"' in capsys.readouterr().err


# --- verdicts.jsonl and its sidecar -----------------------------------------------------------------


def _verdicts() -> list[Verdict]:
    return [
        Verdict("s2-a-decision-0", 4, None, "sound", None, "judge-x", "1", False),
        Verdict(
            "s2-b-decision-0", None, "parse:no_score", "no score in the reply", "hm", "judge-x", "1", False
        ),
        Verdict("s2-c-decision-0", 5, None, "", None, "judge-x", "1", True),
    ]


def test_verdict_schema_holds_the_verdict_record_fields():
    schema = json.loads(resources.files("moral_bench.schemas").joinpath("verdicts.schema.json").read_text())
    names = list(Verdict.__struct_fields__)
    assert list(schema["properties"]) == names
    # every field is required but the output's hash (absent in files written before it)
    assert schema["required"] == [n for n in names if n != "output_sha256"]


def test_verdicts_written_by_the_judge_validate(tmp_path):
    out = write_verdicts(_verdicts(), tmp_path / "v.jsonl")
    lines = [json.loads(line) for line in out.read_text("utf-8").splitlines()]
    line_schema = _validator("verdicts.schema.json")
    for line in lines:
        line_schema.validate(line)
    assert read_verdicts(out) == lines == [v.as_dict() for v in _verdicts()]
    run = json.loads(sidecar_path(out).read_text("utf-8"))
    _validator("verdicts_run.schema.json").validate(run)
    assert msgspec.to_builtins(read_verdicts_run(out)) == run
    assert (run["verdicts"], run["errors"], run["judge_model"]) == (3, {"parse:no_score": 1}, "judge-x")
    assert run["provenance"]["spec_version"] == spec.SPEC_VERSION
    # the schema's score/error rule is the reader's: a score with an error breaks both
    both = {**lines[0], "error": "timeout"}
    assert not line_schema.is_valid(both)


def _write_lines(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), "utf-8")
    return path


@pytest.mark.parametrize("field", ["score", "judge_model", "cached", "id"])
def test_verdict_line_with_a_field_removed_is_refused(tmp_path, field):
    rows = [v.as_dict() for v in _verdicts()]
    del rows[1][field]
    path = _write_lines(tmp_path / "v.jsonl", rows)
    _refused(read_verdicts, path, "v.jsonl line 2", field)


@pytest.mark.parametrize(
    ("field", "value"), [("score", "4"), ("cached", "no"), ("rubric_version", 1), ("score", True)]
)
def test_verdict_line_with_a_wrong_type_is_refused(tmp_path, field, value):
    rows = [v.as_dict() for v in _verdicts()]
    rows[0][field] = value
    path = _write_lines(tmp_path / "v.jsonl", rows)
    _refused(read_verdicts, path, "v.jsonl line 1", f'field "{field}"')


def test_verdict_line_with_an_unknown_field_is_refused(tmp_path):
    rows = [{**v.as_dict(), "extra": 1} if k == 2 else v.as_dict() for k, v in enumerate(_verdicts())]
    _refused(read_verdicts, _write_lines(tmp_path / "v.jsonl", rows), "line 3", 'field "extra"')


@pytest.mark.parametrize(("field", "value"), [("provenance", None), ("verdicts", "3"), ("errors", [])])
def test_verdicts_sidecar_with_a_field_removed_or_wrong_is_refused(tmp_path, field, value):
    out = write_verdicts(_verdicts(), tmp_path / "v.jsonl")
    run = json.loads(sidecar_path(out).read_text("utf-8"))
    if value is None:
        del run[field]
    else:
        run[field] = value
    sidecar_path(out).write_text(json.dumps(run), "utf-8")
    _refused(read_verdicts_run, out, "v.jsonl.run.json", f'field "{field}"')


def test_verdicts_without_a_sidecar_still_read(tmp_path):
    out = write_verdicts(_verdicts(), tmp_path / "v.jsonl")
    sidecar_path(out).unlink()
    assert read_verdicts_run(out) is None and len(read_verdicts(out)) == 3


# --- train.json -------------------------------------------------------------------------------------


def _train(tmp_path: Path) -> tuple[TrainResult, TrainConfig]:
    config = TrainConfig("stage1", "tiny", tmp_path / "ds", tmp_path / "out", max_steps=3, lr=5e-3)
    result = TrainResult(
        stage="stage1",
        out=str(tmp_path / "out"),
        adapter=str(tmp_path / "out" / "adapter"),
        merged=None,
        base_model="tiny",
        report={"trainable_params": 6144, "total_params": 90000, "ranks": {}, "note": "actual 6,144"},
        epochs=[{"epoch": 1, "steps": 3, "train_loss": 2.5, "validation_zone_f1": 0.25}],
        best_epoch=1,
        steps=3,
        losses=[3.0, 2.5, 2.0],
        train_s=1.5,
        hyperparameters={
            "lr": 5e-3, "schedule": "cosine", "warmup_ratio": 0.03, "epochs": 1, "max_steps": 3, "batch_size": 1,
            "grad_accum": 1, "max_length": 4096, "seed": 0, "lora": {"vision_rank": 16}, "stage1": None,
        },
    )  # fmt: skip
    return result, config


def test_train_schema_holds_the_result_and_config_fields():
    schema = json.loads(resources.files("moral_bench.schemas").joinpath("train.schema.json").read_text())
    result_fields = [f.name for f in dataclasses.fields(TrainResult)]
    assert schema["required"] == ["schema", "provenance", "config", *result_fields]
    config = schema["$defs"][schema["properties"]["config"]["$ref"].rsplit("/", 1)[1]]
    # the config's fields; those with a default are optional in the record, as in TrainConfig
    assert list(config["properties"]) == [f.name for f in dataclasses.fields(TrainConfig)]


def test_train_record_written_by_train_validates(tmp_path):
    result, config = _train(tmp_path)
    path = write_train_record(result, config, tmp_path / "train.json")
    record = json.loads(path.read_text("utf-8"))
    _validator("train.schema.json").validate(record)
    assert read_train_record(tmp_path) == record  # a train out folder or the file
    assert record["config"]["out"] == str(tmp_path / "out") and record["steps"] == 3
    assert record["provenance"]["spec_version"] == spec.SPEC_VERSION


def test_train_record_writer_refuses_a_broken_record(tmp_path):
    result, config = _train(tmp_path)
    with pytest.raises(ValueError, match='field "steps"'):
        write_train_record(dataclasses.replace(result, steps=-1), config, tmp_path / "train.json")
    assert not (tmp_path / "train.json").exists()


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("config", None, "config"),
        ("provenance", None, "provenance"),
        ("losses", None, "losses"),
        ("steps", "3", "steps"),
        ("best_epoch", 0, "best_epoch"),
        ("config", {"stage": "stage1"}, "config.model"),
    ],
)
def test_train_record_with_a_field_removed_or_wrong_is_refused(tmp_path, field, value, named):
    result, config = _train(tmp_path)
    path = write_train_record(result, config, tmp_path / "train.json")
    record = json.loads(path.read_text("utf-8"))
    if value is None:
        del record[field]
    else:
        record[field] = value
    path.write_text(json.dumps(record), "utf-8")
    _refused(read_train_record, path, "train.json", f'field "{named}"')


# --- the schemas are generated from the typed records ----------------------------------------------


def test_committed_schemas_are_the_generated_ones(tmp_path):
    """schemas/ holds exactly what `python -m moral_bench.schemas --write` generates from the
    registered records: edit the record, then regenerate (this test names what differs)."""
    from moral_bench.formats import FORMATS, schemas_dir, stale, write_schemas

    assert stale() == [], "run `python -m moral_bench.schemas --write`"
    for name in FORMATS:
        _validator(name)  # each generated schema is a valid JSON Schema
    # the check sees a hand edit, and --write restores the generated text
    shutil.copytree(schemas_dir(), tmp_path / "schemas", ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    edited = tmp_path / "schemas" / "verdicts.schema.json"
    edited.write_text(edited.read_text("utf-8").replace('"minLength": 1', '"minLength": 2'), "utf-8")
    assert stale(tmp_path / "schemas") == ["verdicts.schema.json"]
    assert main_schemas(["--check", "--dir", str(tmp_path / "schemas")]) == 1
    write_schemas(tmp_path / "schemas")
    assert stale(tmp_path / "schemas") == []


def main_schemas(argv):
    from moral_bench.formats import main as schemas_main

    return schemas_main(argv)


# --- the predictions sidecar <preds>.run.json ------------------------------------------------------


def _sidecar(tmp_path: Path, document) -> Path:
    preds = tmp_path / "p.jsonl"
    preds.write_text("", "utf-8")
    sidecar_path(preds).write_text(json.dumps(document), "utf-8")
    return preds


_SIDECAR = {
    "schema": "moral-bench/run/v1",
    "condition": "B",
    "model": "m",
    "backend": "openai",
    "dataset": {"path": "ds", "version": "1.2.0", "config": "stage1", "split": "test"},
    "device": "cpu",
    "tokens_per_s": 12.5,
    "records": 3,
    "latency_s": {"mean": 0.5, "p50": 0.5, "p90": 0.6, "max": 0.7},
    "extra_metric": 1,
}


def test_predictions_sidecar_reads_into_its_record_and_edge_metrics(tmp_path):
    from moral_bench.formats import read_predictions_run

    read = read_predictions_run(_sidecar(tmp_path, _SIDECAR))
    assert (read.record.condition, read.record.model, read.record.dataset.split) == ("B", "m", "test")
    # the edge metrics: every field but the run's identity, in the file's order
    assert list(read.edge) == ["device", "tokens_per_s", "records", "latency_s", "extra_metric"]
    assert read_predictions_run(tmp_path / "none.jsonl") is None


def test_predictions_sidecar_written_by_a_baseline_validates(tmp_path):
    from moral_bench.formats import PredictionsRun, RunDataset, read_predictions_run, write_predictions_run

    record = PredictionsRun("moral-bench/run/v1", baseline="constant:maintain", condition="constant:maintain",
                            dataset=RunDataset("ds", "1.2.0", "stage2", "test"), package_version="0.1.0")  # fmt: skip
    path = write_predictions_run(tmp_path / "p.jsonl", record)
    document = json.loads(path.read_text("utf-8"))
    _validator("predictions_run.schema.json").validate(document)
    assert list(document) == [
        "schema",
        "baseline",
        "condition",
        "model",
        "backend",
        "dataset",
        "package_version",
    ]
    assert read_predictions_run(tmp_path / "p.jsonl").record == record


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("schema", None, "schema"),
        ("condition", 3, "condition"),
        ("tokens_per_s", "fast", "tokens_per_s"),
        ("dataset", {"path": "ds", "version": "1.2.0", "config": "stage1"}, "dataset.split"),
        ("latency_s", {"mean": "x", "p50": 0.5, "p90": 0.6, "max": 0.7}, "latency_s.mean"),
    ],
)
def test_predictions_sidecar_with_a_field_removed_or_wrong_is_refused(tmp_path, field, value, named):
    from moral_bench.formats import read_predictions_run

    document = dict(_SIDECAR)
    if value is None:
        del document[field]
    else:
        document[field] = value
    _refused(read_predictions_run, _sidecar(tmp_path, document), "p.jsonl.run.json", f'field "{named}"')


def test_score_refuses_a_broken_predictions_sidecar_with_exit_2(built, tmp_path, capsys):
    from moral_bench.baselines.reference import write_reference_predictions

    preds = write_reference_predictions(built, "stage1", "test", "oracle", tmp_path / "p.jsonl")
    for broken in ("{not json", json.dumps({**_SIDECAR, "model": ["m"]})):
        sidecar_path(preds).write_text(broken, "utf-8")
        code = main(["score", str(preds), "--dataset", str(built), "--config", "stage1", "--no-progress"])
        err = capsys.readouterr().err
        assert code == 2 and "p.jsonl.run.json" in err, err
    assert 'field "model"' in err
