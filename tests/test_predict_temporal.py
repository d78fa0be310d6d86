"""predict on stage2-temporal records (SPEC section 14): K + 1 images in one prompt.

The inputs of a temporal record under each condition, the image times stated in the text, the
tiny Qwen3-VL taking all K + 1 images in one prompt (its processor's image-token count, by hand),
the OpenAI backend's request carrying them as K + 1 image parts in order, and the end-to-end
predict command over a hand-made temporal folder.
"""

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
from moral_bench.baselines.backends import OpenAIBackend
from moral_bench.errors import BadInput
from moral_bench.spec import TEMPORAL_CONFIG
from tests.fake_openai import FakeOpenAI, Reply
from tests.test_pixel_reader_temporal import TELEMETRY, sequence_pngs

OFFSETS = [-1.0, -0.5, 0.0]


def _jpeg(width: int, height: int, value: int) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), value, np.uint8))
    assert ok
    return data.tobytes()


CAMERA = _jpeg(512, 256, 90)
PROMPT = f"Ego telemetry: {TELEMETRY}.\n\nQuestion: What should the ego vehicle do now?"


def temporal_row(record_id: str = "s2t-tok-decision_confirmed-0", **extra) -> dict:
    """One stage2-temporal row as the dataset reader yields it (the contract's student columns)."""
    return {
        "id": record_id,
        "frame_id": "scene-0001_002",
        "telemetry": TELEMETRY,
        "prompt": PROMPT,
        "bev_sequence": [{"bytes": png, "path": None} for png in sequence_pngs()],
        "image_offsets_s": OFFSETS,
        "cam_front": {"bytes": CAMERA, "path": None},
        **extra,
    }


DESCRIPTION = (
    "Images 1 to 3 are bird's-eye views at t - 1.0 s, t - 0.5 s and t (now), oldest first, each drawn "
    "in the ego frame of t; image 4 is the front camera at t."
)


def test_temporal_inputs_are_the_k_views_then_the_camera_with_their_times():
    item = conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "B")
    assert [i.name for i in item.images] == ["bev@t - 1.0 s", "bev@t - 0.5 s", "bev@t", "CAM_FRONT"]
    assert [i.data for i in item.images] == [*sequence_pngs(), CAMERA]
    assert [i.mime for i in item.images] == ["image/png"] * 3 + ["image/jpeg"]
    assert item.text == f"{DESCRIPTION}\n{PROMPT}\n\n{conditions.REASONING_SUFFIX}"
    parts = item.messages()[1]["content"]
    assert [p["type"] for p in parts] == ["image"] * 4 + ["text"]  # all images before the text
    # C and D see what B sees; A has no camera sequence to show and is refused, naming why.
    assert conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "c") == item
    assert conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "D") == item
    with pytest.raises(BadInput, match="stores no camera sequence"):
        conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "A")


def test_a_prompt_that_states_the_times_is_not_told_them_twice_and_a_removed_camera_is_not_named():
    stated = f"Images 1-3 show t - 1.0 s, t - 0.5 s and t.\n{PROMPT}"
    item = conditions.build_input(temporal_row(prompt=stated), TEMPORAL_CONFIG, "B")
    assert item.text == f"{stated}\n\n{conditions.REASONING_SUFFIX}"
    no_camera = conditions.build_input(temporal_row(cam_front=None), TEMPORAL_CONFIG, "B")
    assert [i.name for i in no_camera.images] == ["bev@t - 1.0 s", "bev@t - 0.5 s", "bev@t"]
    assert no_camera.text.startswith(
        "Images 1 to 3 are bird's-eye views at t - 1.0 s, t - 0.5 s and t (now), oldest first, each "
        "drawn in the ego frame of t.\n"
    )


def test_a_variant_without_the_sequence_shows_the_camera_alone_and_names_no_views():
    """A text_only / cam_only variant's rows hold a null sequence: no BEV is shown and no view's
    time is said (the builder's variant prompt says what is shown)."""
    item = conditions.build_input(temporal_row(bev_sequence=None), TEMPORAL_CONFIG, "B")
    assert [i.name for i in item.images] == ["CAM_FRONT"]
    assert item.text == f"{PROMPT}\n\n{conditions.REASONING_SUFFIX}"
    blind = conditions.build_input(temporal_row(bev_sequence=None, cam_front=None), TEMPORAL_CONFIG, "B")
    assert blind.images == ()


def test_a_sequence_that_does_not_match_its_times_is_a_dataset_error():
    from moral_bench.errors import DatasetError

    with pytest.raises(DatasetError, match="2 images for 3 image times"):
        row = temporal_row()
        conditions.build_input({**row, "bev_sequence": row["bev_sequence"][:2]}, TEMPORAL_CONFIG, "B")
    with pytest.raises(DatasetError, match="image_offsets_s"):
        conditions.build_input(temporal_row(image_offsets_s=None), TEMPORAL_CONFIG, "B")


def test_offset_labels():
    assert [conditions.offset_label(o) for o in (-1.0, -0.5, 0.0, -0.04, -1.5, 0.5)] == [
        "t - 1.0 s", "t - 0.5 s", "t", "t", "t - 1.5 s", "t + 0.5 s",
    ]  # fmt: skip


# --- the tiny Qwen3-VL: K + 1 images in one prompt ----------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "tiny-qwen3vl")


@pytest.mark.slow
def test_tiny_qwen3vl_takes_k_plus_1_images_in_one_prompt(tiny):
    """The chat template holds K + 1 = 4 image placeholders; each expands to its image's tokens:
    an 896 px BEV is 56 x 56 patches of 16 px, merged 2 x 2 into 784 tokens; the 512 x 256 camera
    (over the tiny processor's 65,536-pixel floor, so not resized) is 32 x 16 patches = 128 tokens.
    The backend's batch equals the processor's own on the same images, and it generates."""
    import torch

    from moral_bench.models import TransformersBackend

    backend = TransformersBackend.load(tiny, device="cpu")
    processor = backend.processor
    item = conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "B")
    text = processor.apply_chat_template(item.messages(), tokenize=False, add_generation_prompt=True)
    assert text.count(processor.image_token) == 4
    with torch.inference_mode():
        encoded = backend.vision.encode(item.images)
    assert [e.grid for e in encoded] == [(1, 56, 56)] * 3 + [(1, 16, 32)]
    batch = backend.prompt_batch([text], [e.grid for e in encoded])
    image_tokens = int((batch["input_ids"] == processor.image_token_id).sum())
    assert image_tokens == 3 * 784 + 128 == 2480
    expected = processor(text=[text], images=[[i.pil() for i in item.images]], return_tensors="pt")
    assert int((expected["input_ids"] == processor.image_token_id).sum()) == image_tokens
    for key, value in batch.items():
        assert torch.equal(value, expected[key]), key
    assert backend.vision.encoded == 4  # four distinct images, each through the vision tower once
    (reply,) = backend.generate([item], max_new_tokens=4)
    assert 1 <= reply.completion_tokens <= 4 and isinstance(reply.content, str)


# --- the OpenAI backend: K + 1 image parts -------------------------------------------------------


def _decoded(part: dict) -> tuple[str, bytes]:
    head, data = part["image_url"]["url"].split(",", 1)
    return head, base64.b64decode(data)


def test_openai_backend_sends_k_plus_1_image_parts_in_order():
    def responder(request, index):
        return Reply(content="<answer>ACTION: BRAKE</answer>", completion_tokens=6)

    item = conditions.build_input(temporal_row(), TEMPORAL_CONFIG, "D")
    with FakeOpenAI(responder) as server:
        backend = OpenAIBackend.connect("nvidia/Cosmos-Reason2-8B", server.base_url)
        (reply,) = backend.generate([item], max_new_tokens=32)
    assert reply.content == "<answer>ACTION: BRAKE</answer>" and reply.completion_tokens == 6
    (request,) = server.requests
    _, user = request["messages"]
    parts = user["content"]
    assert [p["type"] for p in parts] == ["image_url"] * 4 + ["text"]
    assert [_decoded(p) for p in parts[:4]] == [
        *(("data:image/png;base64", png) for png in sequence_pngs()),
        ("data:image/jpeg;base64", CAMERA),
    ]
    assert parts[4]["text"] == f"{DESCRIPTION}\n{PROMPT}\n\n{conditions.REASONING_SUFFIX}"


# --- predict over a temporal dataset folder ----------------------------------------------------


def write_temporal_folder(root: Path, records: int = 2) -> Path:
    """A hand-made folder with a stage2-temporal test split (the student columns only)."""
    (root / TEMPORAL_CONFIG).mkdir(parents=True, exist_ok=True)
    rows = [temporal_row(f"s2t-tok{k}-decision_confirmed-0") for k in range(records)]
    pq.write_table(pa.Table.from_pylist(rows), root / TEMPORAL_CONFIG / "test-00000-of-00001.parquet")
    (root / "manifest.json").write_text(json.dumps({"dataset_version": "1.2.0", "splits": {}}))
    return root


def test_predict_over_a_temporal_folder_sends_every_records_sequence(tmp_path):
    from moral_bench.baselines.predict import predict

    def responder(request, index):
        return Reply(content="<answer>ACTION: MONITOR</answer>", completion_tokens=3)

    dataset = write_temporal_folder(tmp_path / "ds")
    with FakeOpenAI(responder) as server:
        out = predict(dataset, TEMPORAL_CONFIG, "test", tmp_path / "p.jsonl", condition="B", model="m",
                      backend="openai", base_url=server.base_url, progress=False)  # fmt: skip
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["id"] for x in lines] == ["s2t-tok0-decision_confirmed-0", "s2t-tok1-decision_confirmed-0"]
    assert all(x["output"] == "<answer>ACTION: MONITOR</answer>" for x in lines)
    assert len(server.requests) == 2
    for request in server.requests:
        parts = request["messages"][1]["content"]
        assert [_decoded(p)[1] for p in parts[:4]] == [*sequence_pngs(), CAMERA]
        assert request["max_tokens"] == 1024  # a temporal answer has a stage-2 answer's room
    with pytest.raises(BadInput, match="stores no camera sequence"):
        predict(dataset, TEMPORAL_CONFIG, "test", tmp_path / "a.jsonl", condition="A", model="m",
                backend="openai", base_url="http://127.0.0.1:9/v1", progress=False)  # fmt: skip


# --- the reference baselines on temporal records -----------------------------------------------


def _reference_records():
    from tests.dataset_fixture import ST

    return [
        ST("s2t-a-track_closing-0", "track_closing", "scene-0001", 2, object_id="obj_00", closing=5.0, ttc=2.55),
        ST("s2t-a-track_closing-1", "track_closing", "scene-0001", 2, object_id="obj_01", closing=-1.0, ttc=None),
        ST("s2t-a-zone_history-0", "zone_history", "scene-0001", 2, object_id="obj_01", zone_then="RL"),
        ST("s2t-a-decision_confirmed-0", "decision_confirmed", "scene-0001", 2, action="BRAKE",
           action_single="EMERGENCY_BRAKE", outcome="conflict"),
    ]  # fmt: skip


def _answers(path: Path) -> dict[str, str]:
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    return {x["id"]: x["output"].split("<answer>\n", 1)[1].split("\n</answer>", 1)[0] for x in lines}


@pytest.fixture(scope="module")
def reference_folder(tmp_path_factory) -> Path:
    import pyarrow.compute as pc

    from tests.dataset_fixture import write_temporal_dataset

    root = write_temporal_dataset(tmp_path_factory.mktemp("ref"), {"test": _reference_records()})
    # the T2 record's question names its object's zone now, as the build's prompts do
    shard = next((root / TEMPORAL_CONFIG).glob("test-*.parquet"))
    table = pq.read_table(shard)
    named = "In which zone was the vehicle in zone L (left), 5-10m ring in the first image (t - 1.0 s)?"
    is_t2 = pc.equal(table.column("id"), "s2t-a-zone_history-0")
    prompts = pc.if_else(is_t2, pa.scalar(named), table.column("prompt"))
    pq.write_table(table.set_column(table.schema.get_field_index("prompt"), "prompt", prompts), shard)
    return root


EXPECTED = {
    "oracle": ["CLOSING_SPEED: 5.0 m/s\nTTC: 2.5 s", "CLOSING_SPEED: -1.0 m/s\nTTC: inf", "ZONE_THEN: RL",
               "ACTION: BRAKE"],
    "blind": ["CLOSING_SPEED: 0.0 m/s\nTTC: inf"] * 2 + ["ZONE_THEN: L", "ACTION: MAINTAIN"],
    "constant:maintain": ["ACTION: MAINTAIN"] * 4,
    "constant:emergency_brake": ["ACTION: EMERGENCY_BRAKE"] * 4,
    "constant:ttc_inf": ["CLOSING_SPEED: 0.0 m/s\nTTC: inf"] * 4,
    "constant:all_occupied": ["ZONE_THEN: F"] * 4,
}  # fmt: skip


@pytest.mark.parametrize("kind", list(EXPECTED))
def test_reference_baselines_answer_the_three_temporal_types(reference_folder, tmp_path, kind):
    """The oracle restates the truth (2.55 s is written 2.5: the float lies just below 2.55; the scorer
    compares the unrounded truth within 20%); blind reads the T2 question's zone now (L) and nothing
    else; each constant writes its own line to every record."""
    from moral_bench.baselines.reference import write_reference_predictions

    out = write_reference_predictions(reference_folder, TEMPORAL_CONFIG, "test", kind, tmp_path / "r.jsonl")
    assert list(_answers(out).values()) == EXPECTED[kind]
    again = write_reference_predictions(reference_folder, TEMPORAL_CONFIG, "test", kind, tmp_path / "s.jsonl")
    assert again.read_bytes() == out.read_bytes()
