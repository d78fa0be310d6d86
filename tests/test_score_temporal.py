"""Reading and scoring the stage2-temporal config (SPEC section 14) on fixture folders written
through the builder's shard writer (tests/dataset_fixture.py), and Q5's outcome truth."""

from __future__ import annotations

import math

import pytest

from moral_bench.dataset import base_config, config_of_id, id_prefix, open_dataset
from moral_bench.errors import DatasetError
from moral_bench.records import Stage2Truth, TemporalTruth
from tests.dataset_fixture import S2, ST, write_dataset, write_temporal_dataset


def _records() -> list[ST]:
    return [
        ST("s2t-a-track_closing-0", "track_closing", "scene-0001", 2, object_id="obj_00", closing=5.0, ttc=2.55),
        ST("s2t-a-track_closing-1", "track_closing", "scene-0001", 2, object_id="obj_01", closing=0.0, ttc=None),
        ST("s2t-a-zone_history-0", "zone_history", "scene-0001", 2, object_id="obj_01", zone_then="L"),
        ST(
            "s2t-a-decision_confirmed-0",
            "decision_confirmed",
            "scene-0001",
            2,
            action="BRAKE",
            action_single="EMERGENCY_BRAKE",
            outcome="conflict",
        ),
        ST("s2t-b-decision_confirmed-0", "decision_confirmed", "scene-0002", 3, action="MAINTAIN",
           action_single="MAINTAIN", outcome="unscored"),
    ]  # fmt: skip


def test_config_names_and_ids():
    assert base_config("stage2-temporal") == "stage2-temporal"
    assert base_config("stage2-temporal-no_lidar") == "stage2-temporal"
    assert base_config("stage2-no_lidar") == "stage2" and base_config("stage2") == "stage2"
    assert base_config("stage2-temporal-bad name") == "stage2-temporal-bad name"
    assert config_of_id("s2t-abc-track_closing-0") == "stage2-temporal"
    assert config_of_id("s2-abc-decision-0") == "stage2" and config_of_id("s1-x") == "stage1"
    assert config_of_id("s3-x") is None
    assert id_prefix("stage2-temporal-no_lidar") == "s2t-" and id_prefix("stage1") == "s1-"


def test_temporal_truth_records(tmp_path):
    folder = open_dataset(write_temporal_dataset(tmp_path, {"test": _records()}))
    truth = folder.truth_records("stage2-temporal", "test")
    assert truth[0] == TemporalTruth(
        "s2t-a-track_closing-0", "track_closing", "scene-0001_002", "scene-0001", 2,
        "obj_00", 5.0, 2.55, None, None, None, None,
    )  # fmt: skip
    assert truth[1].ttc_s == math.inf  # null = not closing
    assert truth[2].zone_then == "L" and truth[2].ttc_s == math.inf
    assert (truth[3].action, truth[3].action_single, truth[3].outcome) == (
        "BRAKE",
        "EMERGENCY_BRAKE",
        "conflict",
    )
    assert truth[4].keyframe == 3 and truth[4].frame_id == "scene-0002_003"
    assert folder.ids("stage2-temporal", "test") == [r.id for r in _records()]
    # the table view (class labels as strings)
    table = folder.truth("stage2-temporal", "test")
    assert table.column("question_type").to_pylist()[:3] == ["track_closing", "track_closing", "zone_history"]


def test_a_bad_outcome_status_is_a_dataset_error(tmp_path):
    bad = _records()
    bad[3].outcome = "crash"
    folder = open_dataset(write_temporal_dataset(tmp_path, {"test": bad}))
    with pytest.raises(
        DatasetError, match=r"row 3 \(s2t-a-decision_confirmed-0\): truth_outcome must be one of"
    ):
        folder.truth_records("stage2-temporal", "test")


def test_stage2_outcome_column_present_and_absent(tmp_path):
    records = [S2("s2-t0-decision-0", "decision", action="EMERGENCY_BRAKE"), S2("s2-t1-approach_rate-0",
               "approach_rate", object_id="obj_00", closing=1.0, ttc=4.0)]  # fmt: skip
    with_outcome = write_temporal_dataset(
        tmp_path / "t", {"test": _records()}, stage2={"test": records}, outcomes={"s2-t0-decision-0": "clear"}
    )
    truth = open_dataset(with_outcome).truth_records("stage2", "test")
    assert [t.outcome for t in truth] == ["clear", None]
    single = open_dataset(write_dataset(tmp_path / "s", stage2={"test": records}))
    plain = single.truth_records("stage2", "test")
    assert [t.outcome for t in plain] == [None, None]
    assert plain[0] == Stage2Truth(
        "s2-t0-decision-0", "decision", (), plain[0].zones, "EMERGENCY_BRAKE", "MAINTAIN", (), None, None,
        math.inf, "scene-0001_000",
    )  # fmt: skip


def test_the_image_sequence_decodes_to_pil(tmp_path):
    import io

    import numpy as np
    from datasets import load_dataset
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((4, 4, 3), 200, dtype=np.uint8)).save(buf, format="PNG")
    root = write_temporal_dataset(tmp_path, {"test": _records()}, bev=buf.getvalue())
    files = sorted(str(p) for p in (root / "stage2-temporal").glob("test-*.parquet"))
    ds = load_dataset("parquet", data_files={"test": files}, split="test")
    row = ds.select_columns(["bev_sequence", "image_offsets_s"])[0]  # cam_front is a placeholder
    assert len(row["bev_sequence"]) == 3
    assert all(isinstance(im, Image.Image) and im.size == (4, 4) for im in row["bev_sequence"])
    assert row["bev_sequence"][0].getpixel((0, 0)) == (200, 200, 200)
    assert row["image_offsets_s"] == [-1.0, -0.5, 0.0]
    assert ds.features["question_type"].names == ["track_closing", "zone_history", "decision_confirmed"]
