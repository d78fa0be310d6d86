"""Conditions A-D prediction: inputs per condition, transformers + openai backends, resume, sidecar, CLI."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from moral_bench.baselines import conditions
from moral_bench.baselines.predict import PredictConfig, existing_predictions, predict
from moral_bench.cli import main
from moral_bench.dataset import open_dataset
from moral_bench.errors import BadInput, DatasetError
from moral_bench.predictions import ValidationReport, read_predictions
from moral_bench.results import sidecar_path
from moral_bench.spec import CAMERA_CHANNELS, QUESTION_TYPES, ZONES
from tests.fake_openai import FakeOpenAI, Reply

TELEMETRY = "speed 8.3 m/s, heading 12.0 deg, yaw_rate 0.02 rad/s, steering -1.5 deg"


def _png(size: int, value: int = 0) -> bytes:
    ok, data = cv2.imencode(
        ".png", np.full((size, size, 3), value, np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 3]
    )
    assert ok
    return data.tobytes()


def _jpeg(width: int, height: int, value: int) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), value, np.uint8))
    assert ok
    return data.tobytes()


def _zones(first_class: str | None) -> list[dict]:
    out = []
    for zone in ZONES:
        if zone == "F" and first_class:
            out.append(
                {"zone": zone, "class": first_class, "band": "10-20m", "distance_m": 14.2, "wedge": "none"}
            )
        else:
            out.append({"zone": zone, "class": None, "band": None, "distance_m": None, "wedge": None})
    return out


def _scan_target(zones: list[dict]) -> str:
    lines = []
    for z in zones:
        if z["class"] is None:
            lines.append(f"{z['zone']}: empty")
        else:
            lines.append(f"{z['zone']}: {z['class']} | {z['band']} | {z['distance_m']:.1f}m | {z['wedge']}")
    return "\n".join(lines)


def write_dataset_folder(root: Path, frames_per_split: int = 2) -> Path:
    """A hand-made dataset folder with the architecture.md columns: per split and frame one stage-1
    scan record, one stage-2 decision record and a frames row; real 896 px BEV PNGs, small camera JPEGs."""
    root.mkdir(parents=True, exist_ok=True)
    bev = _png(896)
    manifest = {"dataset_version": "1.0.0", "source": "handmade", "source_version": "v1.0-test", "splits": {}}
    for split_index, split in enumerate(("train", "validation", "test")):
        stage1, stage2, frames = [], [], []
        for k in range(frames_per_split):
            token = f"tok{split_index}{k}" + "0" * 26
            frame_id = f"scene-000{split_index}_{k:03d}"
            zones = _zones("vehicle" if k % 2 == 0 else None)
            common = {"frame_id": frame_id, "sample_token": token, "scene": f"scene-000{split_index}",
                      "telemetry": TELEMETRY}  # fmt: skip
            stage1.append({
                "id": f"s1-{token}-scan-0", **common, "record_type": 0,
                "bev": {"bytes": bev, "path": None},
                "prompt": f"The image is a bird's-eye view.\nEgo telemetry: {TELEMETRY}.\n\nScan every zone.",
                "target": _scan_target(zones), "query_zones": list(ZONES), "truth_zones": zones,
                "truth_closer": None,
            })  # fmt: skip
            stage2.append({
                "id": f"s2-{token}-decision-0", **common,
                "question_type": QUESTION_TYPES.index("decision"),
                "bev": {"bytes": bev, "path": None},
                "cam_front": {"bytes": _jpeg(96, 54, 40 + k), "path": None},
                "question": "What should the ego vehicle do now?",
                "prompt": f"Image 1 is the BEV; image 2 is the front camera.\nEgo telemetry: {TELEMETRY}.\n\n"
                          "Question: What should the ego vehicle do now?",
                "target": "<think>[CONDITIONS] dry [OBSERVE_BEV] a car ahead [PHYSICS_WORK] ttc 4.0 s "
                          "[SECOND_CHECK] ok [UNCERTAINTY] low</think><answer>ACTION: MONITOR</answer>",
                "truth_action": "MONITOR", "truth_action_factual": "MONITOR", "truth_zones": zones,
                "query_zones": [], "truth_ranking": [], "truth_object_id": None,
                "truth_closing_speed_mps": None, "truth_ttc_s": None, "counterfactual": None,
                "teacher": "template",
            })  # fmt: skip
            cams = {
                c: {"bytes": _jpeg(96, 54, 10 * i + k), "path": None} for i, c in enumerate(CAMERA_CHANNELS)
            }
            frames.append({"frame_id": frame_id, "sample_token": token, "scene": common["scene"], "split": split,
                           "bev": {"bytes": bev, "path": None}, **cams})  # fmt: skip
        for config, rows in (("stage1", stage1), ("stage2", stage2), ("frames", frames)):
            (root / config).mkdir(exist_ok=True)
            # One frame per row group: camera lookups (condition A) cross row groups.
            pq.write_table(pa.Table.from_pylist(rows), root / config / f"{split}-00000-of-00001.parquet",
                           row_group_size=1 if config == "frames" else None)  # fmt: skip
        manifest["splits"][split] = [f["sample_token"] for f in frames]  # the build manifest's shape
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset_folder(tmp_path_factory.mktemp("ds") / "moral-bench")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "tiny-qwen3vl")


def _validate(path: Path, dataset: Path, config: str, split: str) -> ValidationReport:
    expected = dict.fromkeys(open_dataset(dataset).ids(config, split))
    report = ValidationReport(path=path, split_label=f"{config}/{split}")
    list(read_predictions(path, expected, report))
    return report


class RecordingEngine:
    """A backend double that answers a fixed text and records what it was asked (for plumbing checks)."""

    name = "recording"
    model_name = "recording-model"

    def __init__(self, output: str = "F: empty", answers: dict[str, str] | None = None):
        from moral_bench.models import LoadInfo

        self.output = output
        self.answers = answers or {}
        self.calls: list[list] = []
        self.load_info = LoadInfo(load_s=0.25, device="cpu")

    def generate(self, inputs, max_new_tokens):
        from moral_bench.reply import Reply

        self.calls.append(list(inputs))
        return [Reply(self.answers.get(item.id, self.output), None, "stop", 3) for item in inputs]

    def peak_memory_bytes(self):
        return None


# --- conditions ----------------------------------------------------------------------------------


def test_condition_inputs(dataset):
    row = next(
        open_dataset(dataset).rows(
            "stage2", "test", ["id", "frame_id", "telemetry", "prompt", "bev", "cam_front"]
        )
    )
    frame = next(open_dataset(dataset).rows("frames", "test", ["frame_id", *CAMERA_CHANNELS]))
    b = conditions.build_input(row, "stage2", "B")
    assert [i.name for i in b.images] == ["bev", "CAM_FRONT"]
    assert [i.mime for i in b.images] == ["image/png", "image/jpeg"]
    assert b.images[0].pil().size == (896, 896)
    assert b.text.endswith(conditions.REASONING_SUFFIX) and b.text.startswith(row["prompt"])
    # C and D see exactly what B sees; only the model differs.
    assert conditions.build_input(row, "stage2", "c") == b == conditions.build_input(row, "stage2", "D")
    a = conditions.build_input(row, "stage2", "A", frame)
    assert [i.name for i in a.images] == list(CAMERA_CHANNELS)
    # No BEV in A: the prompt's image description (before "Ego telemetry:") gives way to the cameras'.
    tail = row["prompt"][row["prompt"].index("Ego telemetry:") :]
    assert a.text == f"{conditions.CAMERAS_DESCRIPTION}\n{tail}\n\n{conditions.REASONING_SUFFIX}"
    messages = a.messages()
    assert messages[0] == {
        "role": "system",
        "content": [{"type": "text", "text": "You are a helpful assistant."}],
    }
    assert [p["type"] for p in messages[1]["content"]] == ["image"] * 6 + ["text"]  # media before text
    with pytest.raises(DatasetError, match="frames config"):
        conditions.build_input(row, "stage2", "A", None)
    with pytest.raises(BadInput, match="one of A, B, C, D"):
        conditions.build_input(row, "stage2", "E")


def test_model_inputs_read_no_row_past_the_last_wanted_id(dataset, monkeypatch):
    """`only` stops the stream at its last id (a further row can mean a further batch of images
    read) and an empty set reads none."""
    from moral_bench.baselines.predict import model_inputs
    from moral_bench.dataset import DatasetFolder

    ids = [row["id"] for row in open_dataset(dataset).rows("stage2", "test", ["id"])]
    assert len(ids) >= 2
    read: list[str] = []
    rows = DatasetFolder.rows

    def counted(self, *args, **kwargs):
        for row in rows(self, *args, **kwargs):
            read.append(row["id"])
            yield row

    monkeypatch.setattr(DatasetFolder, "rows", counted)
    assert [m.id for m in model_inputs(dataset, "stage2", "test", "B", only={ids[0]})] == ids[:1]
    assert read == ids[:1]
    read.clear()
    assert list(model_inputs(dataset, "stage2", "test", "B", only=set())) == []
    assert read == []


def test_frame_cameras_lookup_across_row_groups(dataset):
    from moral_bench.baselines.predict import FrameCameras

    cameras = FrameCameras(
        dataset, "test", cache_groups=1
    )  # 2 frames, one per row group: every switch evicts
    frames = list(open_dataset(dataset).rows("frames", "test", ["frame_id", *CAMERA_CHANNELS]))
    for frame in [*frames, *reversed(frames)]:
        assert cameras.get(frame["frame_id"]) == frame
    assert cameras.get("scene-9999_000") is None


def test_stage1_text_has_telemetry_and_no_reasoning_suffix():
    row = {"id": "s1-x-scan-0", "prompt": "Scan.", "telemetry": TELEMETRY, "bev": {"bytes": _png(8)}}
    item = conditions.build_input(row, "stage1", "B")
    assert item.text == f"Ego telemetry: {TELEMETRY}\nScan."
    assert [i.name for i in item.images] == ["bev"]


# --- transformers backend, end to end -------------------------------------------------------------


@pytest.mark.slow
def test_predict_tiny_stage1_end_to_end(dataset, tiny, tmp_path):
    out = predict(dataset, "stage1", "test", tmp_path / "b.jsonl", condition="B", model=str(tiny),
                  max_new_tokens=6, batch_size=2, progress=False)  # fmt: skip
    report = _validate(out, dataset, "stage1", "test")
    assert report.ok(), report.format()
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["id"] for x in lines] == open_dataset(dataset).ids("stage1", "test")
    for line in lines:
        assert isinstance(line["output"], str)
        assert 1 <= line["meta"]["generated_tokens"] <= 6
        assert line["meta"]["condition"] == "B"
    side = json.loads(sidecar_path(out).read_text())
    assert side["condition"] == "B" and side["backend"] == "transformers" and side["model"] == str(tiny)
    assert side["dataset"] == {"path": str(dataset), "version": "1.0.0", "config": "stage1", "split": "test"}
    assert side["decoding"]["greedy"] is True and side["decoding"]["repetition_penalty"] == 1.3
    assert side["model_load_s"] > 0 and side["vram_load_gb"] is None and side["vram_peak_gb"] is None
    total = sum(x["meta"]["generated_tokens"] for x in lines)
    assert side["generated_tokens"]["total"] == total
    assert side["tokens_per_s"] == pytest.approx(total / sum(x["meta"]["gen_time_s"] for x in lines))
    from moral_bench.degeneration import is_empty, is_non_english

    english = [not is_empty(x["output"]) and not is_non_english(x["output"]) for x in lines]
    assert side["english_output_rate"] == sum(english) / len(lines)
    # They score with the project's scorer (random weights: whatever they say is scored, nothing dropped).
    from moral_bench.scoring import score

    results = score(out, dataset, "stage1", "test", bootstrap_samples=10)
    assert results["predictions"]["records"] == len(lines) and results["run"]["condition"] == "B"
    assert 0.0 <= results["metrics"]["parse_rate"] <= 1.0
    # Greedy: the same inputs give the same text, batched or not.
    again = predict(dataset, "stage1", "test", tmp_path / "b1.jsonl", condition="B", model=str(tiny),
                    max_new_tokens=6, batch_size=1, progress=False)  # fmt: skip
    assert [json.loads(x)["output"] for x in again.read_text().splitlines()] == [x["output"] for x in lines]


@pytest.mark.slow
def test_predict_tiny_condition_a_six_cameras(dataset, tiny, tmp_path):
    out = predict(dataset, "stage2", "test", tmp_path / "a.jsonl", condition="A", model=str(tiny),
                  max_new_tokens=3, progress=False)  # fmt: skip
    assert _validate(out, dataset, "stage2", "test").ok()


@pytest.mark.slow
def test_adapter_folder_loads_merged(tiny, tmp_path):
    """A PEFT adapter folder as --model: base from adapter_config.json, adapter merged in."""
    import peft
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.train import STAGES, apply_lora
    from moral_bench.models import load_model_and_processor

    net = apply_lora(Qwen3VLForConditionalGeneration.from_pretrained(tiny), STAGES["stage1"])
    for name, p in net.named_parameters():
        if "lora_B" in name:
            torch.nn.init.constant_(p, 0.01)
    net.save_pretrained(tmp_path / "adapter")
    expected = {k: v.clone() for k, v in net.merge_and_unload().state_dict().items()}
    loaded, processor = load_model_and_processor(tmp_path / "adapter")
    assert not isinstance(loaded, peft.PeftModel)
    key = "model.visual.blocks.0.attn.qkv.weight"
    assert torch.equal(loaded.state_dict()[key], expected[key])
    assert not torch.equal(
        expected[key], Qwen3VLForConditionalGeneration.from_pretrained(tiny).state_dict()[key]
    )
    assert processor.tokenizer.convert_tokens_to_ids("<|image_pad|>") == 5


def test_predictions_score_with_the_project_scorer(dataset, tmp_path):
    from moral_bench.scoring import score

    folder = open_dataset(dataset)
    targets = {r["id"]: r["target"] for r in folder.rows("stage1", "test", ["id", "target"])}
    perfect = predict(dataset, "stage1", "test", tmp_path / "perfect.jsonl", condition="B", model="m",
                      engine=RecordingEngine(answers=targets), progress=False)  # fmt: skip
    results = score(perfect, dataset, "stage1", "test", bootstrap_samples=10)
    assert results["metrics"]["zone_f1"] == 1.0 and results["metrics"]["parse_rate"] == 1.0
    assert results["run"]["condition"] == "B" and results["run"]["backend"] == "recording"
    assert results["run"]["edge"]["model_load_s"] == 0.25
    # Every output "F: empty": the occupied F zones (frame 0 of each split) are all missed.
    empty = predict(dataset, "stage1", "test", tmp_path / "empty.jsonl", condition="B", model="m",
                    engine=RecordingEngine(output="\n".join(f"{z}: empty" for z in ZONES)), progress=False)  # fmt: skip
    assert score(empty, dataset, "stage1", "test", bootstrap_samples=10)["metrics"]["zone_f1"] == 0.0


# --- resume ---------------------------------------------------------------------------------------


def test_resume_skips_done_ids_and_cuts_a_truncated_line(dataset, tmp_path):
    ids = open_dataset(dataset).ids("stage1", "test")
    out = tmp_path / "p.jsonl"
    first = json.dumps(
        {"id": ids[0], "output": "F: empty", "meta": {"generated_tokens": 2, "gen_time_s": 0.5}}
    )
    out.write_text(first + "\n" + '{"id": "' + ids[1][:10])  # the crash cut the second line
    engine = RecordingEngine()
    predict(dataset, "stage1", "test", out, condition="B", model="m", engine=engine, progress=False)
    assert [item.id for call in engine.calls for item in call] == ids[1:]
    lines = out.read_text().splitlines()
    assert lines[0] == first and [json.loads(x)["id"] for x in lines] == ids
    side = json.loads(sidecar_path(out).read_text())
    assert side["resumed_records"] == 1 and side["generated_this_run"] == len(ids) - 1
    assert "baseline" not in side  # a condition's run; only reference baselines carry the key
    # Stats cover the whole file: 2 tokens in 0.5 s from the first run, 3 tokens per new record.
    n_new = len(ids) - 1
    new_time = sum(json.loads(x)["meta"]["gen_time_s"] for x in lines[1:])
    assert side["generated_tokens"]["total"] == 2 + 3 * n_new
    assert side["tokens_per_s"] == pytest.approx((2 + 3 * n_new) / (0.5 + new_time))
    # Nothing left to do: a rerun generates nothing and leaves the file as it was.
    before = out.read_bytes()
    predict(
        dataset, "stage1", "test", out, condition="B", model="m", engine=RecordingEngine(), progress=False
    )
    assert out.read_bytes() == before


def test_existing_predictions_keeps_a_whole_unterminated_line_and_rejects_bad_middle(tmp_path):
    out = tmp_path / "p.jsonl"
    out.write_text('{"id": "a", "output": ""}\n{"id": "b", "output": ""}')
    assert [r["id"] for r in existing_predictions(out)] == ["a", "b"]
    assert out.read_text().endswith("}\n")
    out.write_text('{"id": "a", "output": ""}\nnot json\n{"id": "b", "output": ""}\n')
    with pytest.raises(BadInput, match="line 2"):
        existing_predictions(out)


# --- openai backend against a real local HTTP server -------------------------------------------------


def test_openai_backend_requests_and_reasoning(dataset, tmp_path):
    def responder(request, index):
        return Reply(content="<answer>ACTION: MONITOR</answer>", reasoning="thinking", completion_tokens=7)

    with FakeOpenAI(responder) as server:
        out = predict(dataset, "stage2", "test", tmp_path / "o.jsonl", condition="D", model="nvidia/Cosmos-Reason2-8B",
                      backend="openai", base_url=server.base_url, batch_size=2, max_new_tokens=64,
                      progress=False)  # fmt: skip
    assert _validate(out, dataset, "stage2", "test").ok()
    assert len(server.requests) == 2
    request = server.requests[0]
    assert request["model"] == "nvidia/Cosmos-Reason2-8B"
    assert (
        request["temperature"] == 0.0 and request["repetition_penalty"] == 1.3 and request["max_tokens"] == 64
    )
    system, user = request["messages"]
    assert system == {"role": "system", "content": [{"type": "text", "text": "You are a helpful assistant."}]}
    parts = user["content"]
    assert [p["type"] for p in parts] == ["image_url", "image_url", "text"]
    bev_url, cam_url = (p["image_url"]["url"] for p in parts[:2])
    assert bev_url.startswith("data:image/png;base64,") and cam_url.startswith("data:image/jpeg;base64,")
    assert base64.b64decode(bev_url.split(",", 1)[1]) == _png(896)
    assert parts[2]["text"].endswith(conditions.REASONING_SUFFIX)
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert all(x["reasoning"] == "thinking" and x["meta"]["generated_tokens"] == 7 for x in lines)
    side = json.loads(sidecar_path(out).read_text())
    assert (
        side["backend"] == "openai"
        and side["base_url"] == server.base_url
        and side["english_output_rate"] == 1.0
    )


def test_openai_backend_unreachable_is_bad_input(dataset, tmp_path, capsys):
    code = main(["predict", "--condition", "B", "--model", "m", "--backend", "openai",
                 "--base-url", "http://127.0.0.1:9/v1", "--dataset", str(dataset), "--config", "stage1",
                 "--split", "test", "--out", str(tmp_path / "x.jsonl")])  # fmt: skip
    assert code == 2
    assert "cannot reach http://127.0.0.1:9/v1" in capsys.readouterr().err


# --- CLI ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_predict_condition(dataset, tiny, tmp_path, capsys):
    out = tmp_path / "cli.jsonl"
    code = main(["predict", "--condition", "C", "--model", str(tiny), "--dataset", str(dataset), "--config",
                 "stage1", "--split", "validation", "--out", str(out), "--max-new-tokens", "2"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert _validate(out, dataset, "stage1", "validation").ok()
    assert "condition C" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--condition", "B"], "needs --model"),
        (["--condition", "B", "--baseline", "oracle"], "exactly one of"),
        ([], "exactly one of"),
        (["--condition", "Z", "--model", "m"], "Invalid value for '--condition'"),
        (["--condition", "B", "--model", "m", "--split", "nope"], "no stage1/nope-*.parquet"),
    ],
)
def test_cli_predict_bad_input(dataset, tmp_path, capsys, args, message):
    code = main(["predict", *args, "--dataset", str(dataset), "--out", str(tmp_path / "x.jsonl")])
    assert code == 2
    captured = capsys.readouterr()
    assert message in captured.err + captured.out
    assert "Traceback" not in captured.err


# --- end to end on the real builder's folder -----------------------------------------------------------


@pytest.mark.slow
def test_end_to_end_on_the_built_dataset(synth_root, tiny, tmp_path, capsys):
    """synth -> build -> predict (oracle through the CLI; conditions A and B on the tiny model) -> score,
    and one Stage-1 training step, all on the folder `moral-bench build` writes."""
    from moral_bench.builders.build import build_dataset
    from moral_bench.scoring import score

    ds = tmp_path / "moral-bench"
    build_dataset(synth_root.dataroot, synth_root.version, ds, progress=False)
    oracle = tmp_path / "oracle.jsonl"
    code = main(["predict", "--baseline", "oracle", "--dataset", str(ds), "--config", "stage1",
                 "--split", "test", "--out", str(oracle)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert score(oracle, ds, "stage1", "test", bootstrap_samples=10)["metrics"]["zone_f1"] == 1.0
    for condition in ("A", "B"):
        out = predict(ds, "stage2", "test", tmp_path / f"{condition}.jsonl", condition=condition, model=str(tiny),
                      limit=2, max_new_tokens=2, progress=False)  # fmt: skip
        report = _validate(out, ds, "stage2", "test")
        assert report.valid == 2 and report.ok(allow_missing=True), report.format()
        results = score(out, ds, "stage2", "test", allow_missing=True, bootstrap_samples=10)
        assert results["predictions"]["records"] == 2 and results["run"]["condition"] == condition
    from moral_bench.baselines.train import TrainConfig, train

    config = TrainConfig("stage1", tiny, ds, tmp_path / "s1", max_steps=1, val_limit=1, val_max_new_tokens=2)
    result = train(config, progress=False)
    assert (
        result.steps == 1 and result.dropped_too_long == 0 and result.epochs[0]["validation_zone_f1"] >= 0.0
    )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"condition": "E"}, "--condition must be one of A, B, C, D, got 'E'"),
        ({"model": ""}, "--model must name a checkpoint folder, hub id or served model, got ''"),
        ({"backend": "vllm"}, "--backend must be one of transformers, openai, got 'vllm'"),
        ({"batch_size": 0}, "--batch-size must be >= 1, got 0"),
        ({"max_new_tokens": -1}, "--max-new-tokens must be >= 1, got -1"),
        ({"limit": 0}, "--limit must be >= 1, got 0"),
    ],
)
def test_predict_config_refuses_each_bad_option_naming_its_flag(options, message):
    with pytest.raises(BadInput, match=message):
        PredictConfig(**{"condition": "B", "model": "m", **options})


def test_predict_config_normalises_and_is_the_one_validation_path(tmp_path):
    settings = PredictConfig(
        condition="d", model="m", backend="openai", base_url=["http://a/v1", "http://b/v1"]
    )
    assert (settings.condition, settings.base_url) == ("D", ("http://a/v1", "http://b/v1"))
    # the keyword convenience builds the same record, before the dataset is opened
    with pytest.raises(BadInput, match="--batch-size must be >= 1, got 0"):
        predict(
            tmp_path / "none", "stage1", "test", tmp_path / "o.jsonl", condition="B", model="m", batch_size=0
        )
    with pytest.raises(TypeError, match=r"either settings or keyword options, not both \(limit\)"):
        predict(tmp_path / "none", "stage1", "test", tmp_path / "o.jsonl", settings, limit=2)
    assert not (tmp_path / "o.jsonl").exists()
