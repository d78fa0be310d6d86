"""`moral-bench import-log` (baselines/harnesses/logs.py): a harness log as a predictions file, and
every log it must refuse (exit 2, each problem named)."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import pytest

from moral_bench.cli import main
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset

if not os.environ.get("CI"):  # CI installs the [inspect] extra (make test): there the tests must run
    pytest.importorskip("inspect_ai", reason="the [inspect] extra is not installed")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A dataset and the inspect log of moral_bench/stage2 over it (mockllm answering MAINTAIN)."""
    from inspect_ai import eval as inspect_eval
    from inspect_ai.model import ModelOutput, ModelUsage, get_model

    root = tmp_path_factory.mktemp("import-log")
    rng = random.Random(7)
    dataset = write_dataset(root / "ds", {"test": random_stage1(rng, 6)}, {"test": random_stage2(rng, 16)})

    def answer(input, tools, tool_choice, config) -> ModelOutput:
        out = ModelOutput.from_content(model="mockllm", content="<answer>ACTION: MAINTAIN</answer>")
        out.usage = ModelUsage(input_tokens=1, output_tokens=3, total_tokens=4)
        return out

    with pytest.MonkeyPatch.context() as env:
        env.setenv("INSPECT_DISPLAY", "none")
        env.setenv("XDG_DATA_HOME", str(root / "xdg"))
        env.delenv("INSPECT_TELEMETRY", raising=False)
        [log] = inspect_eval(
            "moral_bench/stage2",
            model=get_model("mockllm/model", custom_outputs=answer),
            task_args={"dataset": str(dataset)},
            log_dir=str(root / "logs"),
            display="none",
        )
    assert log.status == "success", log.error
    return dataset, Path(log.location)


def _edited(log_path: Path, out: Path, edit) -> Path:
    """The log, edited by `edit(log)`, written as a .json log (inspect's own writer)."""
    from inspect_ai.log import read_eval_log, write_eval_log

    log = read_eval_log(str(log_path))
    edit(log)
    write_eval_log(log, str(out), format="json")
    return out


def _import(args, capsys) -> tuple[int, str]:
    code = main(["import-log", *map(str, args)])
    return code, capsys.readouterr().err


def test_a_log_imports_to_the_same_bytes_from_eval_and_json(run, tmp_path, capsys):
    dataset, log = run
    as_json = _edited(log, tmp_path / "log.json", lambda log: None)
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(["import-log", str(log), "--out", str(a)]) == 0
    assert main(["import-log", str(as_json), "--out", str(b), "--format", "inspect"]) == 0
    assert a.read_bytes() == b.read_bytes()
    first = json.loads(a.read_text().splitlines()[0])
    assert first["output"] == "<answer>ACTION: MAINTAIN</answer>"
    assert first["meta"]["condition"] == "B" and first["meta"]["model"] == "mockllm/model"
    assert first["meta"]["generated_tokens"] == 3 and first["meta"]["finish_reason"] == "stop"
    again = tmp_path / "again.jsonl"
    assert main(["import-log", str(log), "--out", str(again)]) == 0
    sidecar = a.with_name(a.name + ".run.json").read_bytes()
    assert again.with_name(again.name + ".run.json").read_bytes() == sidecar  # the log's time, not now
    assert main(["validate", str(a), "--dataset", str(dataset)]) == 0


def test_a_missing_sample_is_named_unless_a_subset_is_allowed(run, tmp_path, capsys):
    dataset, log = run
    dropped: list[str] = []

    def drop(log):
        dropped.extend(str(s.id) for s in log.samples[3:5])
        del log.samples[3:5]

    partial = _edited(log, tmp_path / "partial.json", drop)
    code, err = _import([partial, "--out", tmp_path / "p.jsonl"], capsys)
    assert code == 2
    assert f"2 of 16 records of stage2/test have no sample: {dropped[0]}, {dropped[1]}" in err
    assert "--allow-missing" in err and not (tmp_path / "p.jsonl").exists()
    assert main(["import-log", str(partial), "--out", str(tmp_path / "p.jsonl"), "--allow-missing"]) == 0
    assert len((tmp_path / "p.jsonl").read_text().splitlines()) == 14


def test_a_duplicated_id_an_unknown_id_and_an_errored_sample_are_each_named(run, tmp_path, capsys):
    from inspect_ai.log import EvalError

    dataset, log = run
    names: dict[str, str] = {}

    def spoil(log):
        names["twice"] = str(log.samples[0].id)
        log.samples.append(log.samples[0].model_copy())
        names["unknown"] = "s2-not-a-record-0"
        log.samples[1] = log.samples[1].model_copy(update={"id": names["unknown"]})
        names["errored"] = str(log.samples[2].id)
        log.samples[2].error = EvalError(
            message="boom: the server went away", traceback="", traceback_ansi=""
        )

    spoiled = _edited(log, tmp_path / "spoiled.json", spoil)
    code, err = _import([spoiled, "--out", tmp_path / "s.jsonl"], capsys)
    assert code == 2 and "Traceback" not in err
    assert f"1 sample ids given twice: {names['twice']}" in err
    assert f"1 ids are not records of stage2/test: {names['unknown']}" in err
    assert f"sample {names['errored']} errored in the run (boom: the server went away)" in err
    assert "1 of 16 records of stage2/test have no sample" in err  # the renamed record's own id


def test_a_log_of_another_task_is_refused(run, tmp_path, capsys):
    dataset, log = run

    def foreign(log):
        log.eval.task = "someone/else_task"

    other = _edited(log, tmp_path / "other.json", foreign)
    code, err = _import([other, "--out", tmp_path / "o.jsonl"], capsys)
    assert code == 2
    assert (
        "a log of the task 'someone/else_task', not of moral_bench/stage1, moral_bench/stage2 or "
        "moral_bench/stage2_temporal; import the log of a moral-bench task" in err
    )


def test_unreadable_logs_and_a_moved_dataset_are_bad_input(run, tmp_path, capsys):
    dataset, log = run
    garbage = tmp_path / "garbage.eval"
    garbage.write_bytes(b"not a zip")
    code, err = _import([garbage, "--out", tmp_path / "g.jsonl"], capsys)
    assert code == 2 and f"{garbage}: not a readable inspect log" in err
    code, err = _import([tmp_path / "log.txt", "--out", tmp_path / "g.jsonl"], capsys)
    assert code == 2 and "no such log file" in err
    (tmp_path / "log.txt").write_text("x")
    code, err = _import([tmp_path / "log.txt", "--out", tmp_path / "g.jsonl"], capsys)
    assert code == 2 and "pass --format inspect|lmms-eval" in err

    def moved(log):
        log.eval.task_args["dataset"] = str(tmp_path / "gone")

    elsewhere = _edited(log, tmp_path / "moved.json", moved)
    code, err = _import([elsewhere, "--out", tmp_path / "m.jsonl"], capsys)
    assert code == 2 and "pass --dataset FOLDER" in err
    assert (
        main(["import-log", str(elsewhere), "--out", str(tmp_path / "m.jsonl"), "--dataset", str(dataset)])
        == 0
    )


def test_an_lmms_samples_file_of_another_task_is_refused(tmp_path, capsys):
    samples = tmp_path / "2026_samples_mmmu_val.jsonl"
    samples.write_text(json.dumps({"doc_id": 0, "target": "A", "filtered_resps": "A", "mmmu_acc": 1}) + "\n")
    code, err = _import([samples, "--out", tmp_path / "x.jsonl"], capsys)
    assert code == 2
    assert f"{samples} line 1: no moral-bench record: the samples of another task" in err


def test_a_temporal_log_imports_for_its_config_and_is_refused_for_a_folder_without_it(run, tmp_path, capsys):
    """A log of moral_bench/stage2_temporal (a variant config) imports to predictions that `score`
    takes for that config; against a folder without the config the problem is named."""
    import shutil

    from inspect_ai import eval as inspect_eval
    from inspect_ai.model import ModelOutput, ModelUsage, get_model

    from tests.dataset_fixture import ST, write_temporal_dataset

    records = [
        ST(f"s2t-{k}-decision_confirmed-0", "decision_confirmed", "scene-0001", k, action=action,
           action_single=action, outcome="clear")
        for k, action in enumerate(["MAINTAIN", "MAINTAIN", "BRAKE"], start=2)
    ]  # fmt: skip
    temporal = write_temporal_dataset(tmp_path / "ds", {"test": records})
    shutil.copytree(temporal / "stage2-temporal", temporal / "stage2-temporal-cam_only")

    def answer(input, tools, tool_choice, config) -> ModelOutput:
        out = ModelOutput.from_content(model="mockllm", content="<answer>ACTION: MAINTAIN</answer>")
        out.usage = ModelUsage(input_tokens=1, output_tokens=3, total_tokens=4)
        return out

    with pytest.MonkeyPatch.context() as env:
        env.setenv("INSPECT_DISPLAY", "none")
        env.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
        env.delenv("INSPECT_TELEMETRY", raising=False)
        [log] = inspect_eval(
            "moral_bench/stage2_temporal",
            model=get_model("mockllm/model", custom_outputs=answer),
            task_args={"dataset": str(temporal), "config": "stage2-temporal-cam_only"},
            log_dir=str(tmp_path / "logs"),
            display="none",
        )
    assert log.status == "success", log.error
    preds = tmp_path / "t.jsonl"
    assert main(["import-log", log.location, "--out", str(preds)]) == 0
    assert [json.loads(line)["id"] for line in preds.read_text().splitlines()] == [r.id for r in records]
    sidecar = json.loads(preds.with_name(preds.name + ".run.json").read_text())
    assert sidecar["dataset"]["config"] == "stage2-temporal-cam_only"
    assert sidecar["harness"]["task"] == "moral_bench/stage2_temporal"
    from moral_bench.scoring import score

    metrics = score(preds, temporal, "stage2-temporal-cam_only", "test")["metrics"]
    # MAINTAIN three times: right at keyframes 2 and 3, the pair (2, 3) of equal truth kept
    assert metrics["action_accuracy"] == 2 / 3 and metrics["action_flip_rate"] == 0.0
    assert metrics["sequence_consistency"] == 0.0  # the one window (2, 3, 4) misses the BRAKE

    dataset, _ = run
    code, err = _import([log.location, "--out", tmp_path / "x.jsonl", "--dataset", dataset], capsys)
    assert code == 2
    assert f"config must be one of the scorable configs of {dataset} (stage1, stage2), got " in err
    assert "'stage2-temporal-cam_only'" in err and not (tmp_path / "x.jsonl").exists()
