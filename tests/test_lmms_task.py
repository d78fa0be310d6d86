"""The lmms-eval task folder (`moral-bench lmms-task`, baselines/harnesses/lmms.py).

lmms-eval itself does not install beside the project's pins (docs/harnesses.md: its torchvision
does not import next to the CPU torch 2.13.0), so the folder is loaded here the way lmms-eval
0.7.3 loads one: the YAML through a loader whose `!function` tag imports the named function from
the module file beside the YAML (lmms_eval.utils.import_function), the documents through
datasets' parquet builder over the YAML's data_files. Its process_results and aggregations over
those documents equal `moral-bench score` of the same outputs, and a samples file as lmms-eval
writes it (`--log_samples`) imports back to the same predictions; for stage1, stage2 and
stage2-temporal (whose sequence metrics pair the documents across keyframes, in dataset order).
"""

from __future__ import annotations

import importlib.util
import json
import random
from pathlib import Path

import pytest
import yaml

from moral_bench.baselines.harnesses.facts import flat_metrics
from moral_bench.baselines.harnesses.lmms import metric_names
from moral_bench.baselines.predict import model_inputs
from moral_bench.baselines.reference import oracle_stage1, oracle_stage2, oracle_temporal
from moral_bench.cli import main
from moral_bench.dataset import open_dataset
from moral_bench.scoring import score
from tests.dataset_fixture import ST, random_stage1, random_stage2, write_dataset, write_temporal_dataset

ORACLE = {"stage1": oracle_stage1, "stage2": oracle_stage2, "stage2-temporal": oracle_temporal}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("lmms")
    rng = random.Random(11)
    dataset = write_dataset(root / "ds", {"test": random_stage1(rng, 18)}, {"test": random_stage2(rng, 24)})
    tasks = root / "tasks"
    assert main(["lmms-task", "--dataset", str(dataset), "--out", str(tasks)]) == 0
    return dataset, tasks


def _temporal_records() -> list[ST]:
    """Two scenes of T1, T2 and T3 records at keyframes 2..5, interleaved keyframe by keyframe;
    scene-0001 keeps BRAKE, scene-0002 goes MAINTAIN, MAINTAIN, MONITOR, EMERGENCY_BRAKE."""
    actions = {
        "scene-0001": ["BRAKE"] * 4,
        "scene-0002": ["MAINTAIN", "MAINTAIN", "MONITOR", "EMERGENCY_BRAKE"],
    }
    out = []
    for j in range(4):
        for scene, acts in actions.items():
            k, tok = j + 2, f"{scene[-1]}{j + 2}"
            out += [
                ST(f"s2t-{tok}-track_closing-0", "track_closing", scene, k, object_id="obj_00",
                   closing=(4.2, -0.5)[j % 2], ttc=(2.4, None)[j % 2]),
                ST(f"s2t-{tok}-zone_history-0", "zone_history", scene, k, object_id="obj_01",
                   zone_then=("F", "FL", "L", "B")[j]),
                ST(f"s2t-{tok}-decision_confirmed-0", "decision_confirmed", scene, k, action=acts[j],
                   action_single=acts[j], outcome=("conflict", "clear")[j % 2]),
            ]  # fmt: skip
    return out


@pytest.fixture(scope="module")
def temporal_folder(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("lmms-temporal")
    dataset = write_temporal_dataset(root / "ds", {"test": _temporal_records()})
    tasks = root / "tasks"
    assert (
        main(["lmms-task", "--dataset", str(dataset), "--out", str(tasks), "--config", "stage2-temporal"])
        == 0
    )
    return dataset, tasks


def _load_task(path: Path) -> dict:
    """The YAML as lmms-eval reads it: `!function module.name` -> that function of module.py,
    imported from the YAML's folder as a fresh module (as lmms-eval does, once per tag)."""

    def function(loader, node):
        module_name, name = loader.construct_scalar(node).rsplit(".", 1)
        spec = importlib.util.spec_from_file_location(module_name, path.parent / f"{module_name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return getattr(module, name)

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_constructor("!function", function)
    return yaml.load(path.read_text(), Loader=Loader)


def _docs(task: dict, cache: Path) -> list[dict]:
    """The split's documents as lmms-eval loads them, image columns left out as in the copy it
    hands process_results (the fixture's images are placeholder bytes no decoder reads; the task's
    functions take a record's images from the dataset folder, not from the document)."""
    import datasets

    kwargs = task["dataset_kwargs"]
    split = datasets.load_dataset(task["dataset_path"], cache_dir=str(cache), **kwargs)[task["test_split"]]
    images = [name for name, feature in split.features.items() if _holds_image(feature)]
    return list(split.remove_columns(images))


def _holds_image(feature) -> bool:
    """An Image feature or a list of them (stage2-temporal's bev_sequence)."""
    import datasets

    inner = getattr(feature, "feature", None)
    return isinstance(feature, datasets.Image) or (inner is not None and _holds_image(inner))


def _outputs(dataset: Path, config: str) -> dict[str, str]:
    """Per record: the oracle's answer, half of it, nothing or a refusal, so every metric has
    right and wrong records (stripped, as lmms-eval hands process_results its outputs); the
    temporal records' T3 answers right but for a refusal at scene-0001's keyframe 3, so that the
    sequence metrics' pairs and windows hold right and wrong ones."""
    out = {}
    for k, truth in enumerate(open_dataset(dataset).truth_records(config, "test")):
        right = ORACLE[config](truth)
        temporal_t3 = getattr(truth, "question_type", None) == "decision_confirmed"
        kind = 3 * (truth.id == "s2t-13-decision_confirmed-0") if temporal_t3 else k % 4
        out[truth.id] = [right, right[: len(right) // 2], "", "I cannot help with that."][kind].strip()
    return out


def _temporal_expected(handful: int | None) -> dict[str, float]:
    """By hand. T1 and T2 right at every fourth record (k % 4 == 0: T1 of scene-0001 at
    keyframes 2 and 4, T2 of scene-0002 at 2 and 4). T3 read: scene-0001 BRAKE, -, BRAKE, BRAKE
    (truth BRAKE throughout); scene-0002 MAINTAIN, MAINTAIN, MONITOR, EMERGENCY_BRAKE (all right).
    Pairs of equal truth: scene-0001 (2,3) flips, (3,4) flips, (4,5) does not; scene-0002 (2,3)
    does not. Windows: scene-0001's all hold the refusal; scene-0002's are all right. The first
    18 documents stop at keyframe 4."""
    if handful is None:
        return {"closing_within_20pct": 2 / 8, "ttc_within_20pct": 2 / 8, "zone_history_accuracy": 2 / 8,
                "action_accuracy": 7 / 8, "action_flip_rate": 2 / 4, "sequence_consistency": 2 / 4}  # fmt: skip
    assert handful == 18
    return {"closing_within_20pct": 2 / 6, "ttc_within_20pct": 2 / 6, "zone_history_accuracy": 2 / 6,
            "action_accuracy": 5 / 6, "action_flip_rate": 2 / 3, "sequence_consistency": 1 / 2}  # fmt: skip


@pytest.mark.parametrize(
    ("config", "handful"),
    [("stage1", 10), ("stage2", None), ("stage2-temporal", 18), ("stage2-temporal", None)],
)
def test_process_results_and_aggregation_equal_score(request, tmp_path, config, handful):
    dataset, tasks = request.getfixturevalue("temporal_folder" if "temporal" in config else "folder")
    task = _load_task(tasks / f"moral_bench_{config.replace('-', '_')}_test_B.yaml")
    docs = _docs(task, tmp_path / "cache")[:handful]
    outputs = _outputs(dataset, config)
    # lmms-eval may hand the documents in any order: the facts are evaluated in dataset order
    shuffled = random.Random(3).sample(docs, len(docs))
    per_doc = [task["process_results"](doc, [outputs[doc["id"]]]) for doc in shuffled]

    preds = tmp_path / "preds.jsonl"
    preds.write_text("".join(json.dumps({"id": d["id"], "output": outputs[d["id"]]}) + "\n" for d in docs))
    expected = flat_metrics(score(preds, dataset, config, "test", allow_missing=handful is not None))
    reported = {}
    for entry in task["metric_list"]:
        name = entry["metric"]
        value = entry["aggregation"]([row[name] for row in per_doc])
        if value is not None:
            reported[name] = value
    assert reported == {name: expected[name] for name in reported}
    assert set(reported) == {name for name in metric_names(config) if name in expected}
    assert 0.0 < reported["parse_rate"] < 1.0
    if config == "stage2-temporal":  # the sequence metrics and the T1/T2 ones, hand-counted
        assert _temporal_expected(handful) == {name: reported[name] for name in _temporal_expected(handful)}


def test_the_prompt_and_images_are_predicts(folder, tmp_path, monkeypatch):
    from moral_bench.baselines.conditions import MediaImage

    monkeypatch.setattr(MediaImage, "pil", lambda image: image.data)  # placeholder bytes: compared undecoded
    dataset, tasks = folder
    task = _load_task(tasks / "moral_bench_stage2_test_B.yaml")
    docs = _docs(task, tmp_path / "cache")
    inputs = {m.id: m for m in model_inputs(dataset, "stage2", "test", "B")}
    assert [d["id"] for d in docs] == list(inputs)
    for doc in docs[:5]:
        want = inputs[doc["id"]]
        system, user = task["doc_to_messages"](doc)
        assert system == {"role": "system", "content": [{"type": "text", "text": want.system}]}
        assert user["content"][-1] == {"type": "text", "text": want.text}
        images = [part["url"] for part in user["content"][:-1]]
        assert images == [m.data for m in want.images] and len(images) == 2  # BEV, CAM_FRONT
        assert task["doc_to_text"](doc) == want.text
        assert len(task["doc_to_visual"](doc)) == len(want.images) == 2
    assert task["generation_kwargs"] == {
        "max_new_tokens": 1024, "temperature": 0, "do_sample": False, "repetition_penalty": 1.3, "until": [],
    }  # fmt: skip


def test_a_samples_file_imports_back_to_the_predictions(folder, tmp_path):
    """A samples file as lmms-eval 0.7.3 writes one (evaluator + EvaluationTracker.save_results_samples:
    doc_id, target, filtered_resps, each metric's process_results value; doc and arguments left out)."""
    dataset, tasks = folder
    task = _load_task(tasks / "moral_bench_stage2_test_B.yaml")
    docs = _docs(task, tmp_path / "cache")
    outputs = _outputs(dataset, "stage2")
    samples = tmp_path / "2026-12-24T00-00-00_samples_moral_bench_stage2_test_B.jsonl"
    with samples.open("w") as handle:
        for doc_id, doc in enumerate(docs):
            line = {"doc_id": doc_id, "target": "", "filtered_resps": outputs[doc["id"]], "doc_hash": "x"}
            line.update(task["process_results"](doc, [outputs[doc["id"]]]))
            handle.write(json.dumps(line) + "\n")
    results_file = samples.parent / "2026-12-24T00-00-00_results.json"

    def results_of(model: str) -> str:
        return json.dumps({"lmms_eval_version": "0.7.3", "model_name": "nvidia/Cosmos-Reason2-2B",
                           "config": {"model": model},
                           "configs": {"moral_bench_stage2_test_B": {"generation_kwargs": task["generation_kwargs"]}}})  # fmt: skip

    results_file.write_text(results_of("vllm"))  # lmms-eval's vllm model passes the penalty on
    preds = tmp_path / "preds.jsonl"
    assert main(["import-log", str(samples), "--out", str(preds)]) == 0
    lines = [json.loads(line) for line in preds.read_text().splitlines()]
    assert [(line["id"], line["output"]) for line in lines] == list(outputs.items())
    run = json.loads(preds.with_name(preds.name + ".run.json").read_text())
    assert run["harness"]["name"] == "lmms-eval" and run["harness"]["version"] == "0.7.3"
    assert (
        run["harness"]["task"] == "moral_bench_stage2_test_B" and run["model"] == "nvidia/Cosmos-Reason2-2B"
    )
    assert run["decoding"]["repetition_penalty"] == 1.3 and run["decoding"]["max_new_tokens"] == 1024
    results_file.write_text(results_of("openai"))  # its openai model drops it: the sidecar says so
    assert main(["import-log", str(samples), "--out", str(tmp_path / "o.jsonl")]) == 0
    dropped = json.loads((tmp_path / "o.jsonl.run.json").read_text())
    assert dropped["decoding"]["repetition_penalty"] == 1.0
    assert dropped["harness"]["generate_config"]["repetition_penalty_sent"] is False
    per_doc = [json.loads(line)["parse_rate"] for line in samples.read_text().splitlines()]
    assert task["metric_list"][0]["metric"] == "parse_rate"
    results = score(preds, dataset, "stage2", "test")
    assert task["metric_list"][0]["aggregation"](per_doc) == results["metrics"]["parse_rate"]


def test_lmms_task_refuses_a_config_the_dataset_lacks(folder, tmp_path, capsys):
    dataset, _ = folder
    code = main(
        ["lmms-task", "--dataset", str(dataset), "--out", str(tmp_path / "t"), "--config", "stage2-x"]
    )
    assert code == 2
    assert "config must be one of the scorable configs of" in capsys.readouterr().err


def test_a_temporal_task_shows_the_k_views_and_cam_front_as_predict_does(
    temporal_folder, tmp_path, monkeypatch
):
    from moral_bench.baselines.conditions import MediaImage

    monkeypatch.setattr(MediaImage, "pil", lambda image: image.data)  # placeholder bytes: compared undecoded
    dataset, tasks = temporal_folder
    task = _load_task(tasks / "moral_bench_stage2_temporal_test_B.yaml")
    docs = _docs(task, tmp_path / "cache")
    inputs = {m.id: m for m in model_inputs(dataset, "stage2-temporal", "test", "B")}
    assert [d["id"] for d in docs] == list(inputs)
    for doc in docs[:4]:
        want = inputs[doc["id"]]
        system, user = task["doc_to_messages"](doc)
        assert system == {"role": "system", "content": [{"type": "text", "text": want.system}]}
        assert user["content"][-1] == {"type": "text", "text": want.text}
        assert [part["url"] for part in user["content"][:-1]] == [m.data for m in want.images]
        assert [m.name for m in want.images] == ["bev@t - 1.0 s", "bev@t - 0.5 s", "bev@t", "CAM_FRONT"]
    assert task["generation_kwargs"]["max_new_tokens"] == 1024
    assert task["metadata"]["config"] == "stage2-temporal"
    names = [entry["metric"] for entry in task["metric_list"]]
    assert {"sequence_consistency", "action_flip_rate", "zone_history_accuracy"} <= set(names)


def test_a_temporal_task_refuses_condition_a(temporal_folder, tmp_path, capsys):
    dataset, _ = temporal_folder
    args = [
        "lmms-task",
        "--dataset",
        str(dataset),
        "--out",
        str(tmp_path / "t"),
        "--config",
        "stage2-temporal",
    ]
    assert main([*args, "--condition", "A"]) == 2
    assert "stage2-temporal stores no camera sequence" in capsys.readouterr().err
    assert not (tmp_path / "t" / "moral_bench_stage2_temporal_test_A.yaml").exists()
