"""Dataset folder pieces (SPEC section 8): features, frames rows, parquet shards, dataset card."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from moral_bench import detections, truth
from moral_bench.builders import card, card_columns, folder, stage1
from moral_bench.builders.select import SPLITS
from moral_bench.errors import BadInput
from moral_bench.spec import CAMERA_CHANNELS, ZONES
from tests import handmade_frames as hf


@pytest.mark.parametrize(
    "version", ["1.0.0", "0.1.0", "10.20.30", "1.0.0-rc.1", "2.0.0+build.7", "1.0.0-alpha.1+x"]
)
def test_semver_accepts(version):
    assert folder.validate_semver(version) == version


@pytest.mark.parametrize("version", ["1.0", "v1.0.0", "01.0.0", "1.0.0-", "1.0.0.0", "", "latest"])
def test_semver_rejects_with_message(version):
    with pytest.raises(BadInput, match=r"--dataset-version must be a semantic version MAJOR\.MINOR\.PATCH"):
        folder.validate_semver(version)


def _png(value: int) -> bytes:
    return cv2.imencode(".png", np.full((4, 4, 3), value, np.uint8))[1].tobytes()


def _stage1_rows(frame):
    zones = truth.zone_truth(frame)
    return stage1.stage1_records(frame, "scene-0001_000", zones, seed=0)


def test_frames_row_physics_and_ids_match_detections():
    frame = hf.basic_frame()
    zones = truth.zone_truth(frame)
    dets = detections.detections(frame)
    row = folder.frames_row(frame, "scene-0001_004", "test", zones, dets)
    images = set(folder.IMAGE_COLUMNS["frames"])
    assert images == {"bev", *CAMERA_CHANNELS}
    assert set(row) | images == set(folder.FRAMES_FEATURES)
    physics = row["physics"]
    visible = frame.visible_objects
    assert [o["object_id"] for o in physics["objects"]] == [d["object_id"] for d in dets]
    assert [o["object_id"] for o in physics["objects"]] == [f"obj_{i:02d}" for i in range(len(visible))]
    for entry, obj in zip(physics["objects"], visible, strict=True):
        assert entry["ttc_s"] == (None if math.isinf(obj.ttc_s) else obj.ttc_s)
        assert entry["action"] == obj.action and entry["path_threat"] == obj.path_threat
    assert physics["braking_dry_m"] == 10.0**2 / 8.0 and physics["braking_wet_m"] == 10.0**2 / 4.0
    assert physics["required_action"] == frame.required_action
    ids = {o.token: f"obj_{i:02d}" for i, o in enumerate(visible)}
    assert physics["threat_ranking"] == [ids[o.token] for o in frame.threat_ranking()]
    assert physics["zone_ranking"] == frame.zone_ranking()
    assert (
        row["telemetry"]["text"] == "speed 10.0 m/s, heading 12.0 deg, yaw_rate 0.01 rad/s, steering -1.5 deg"
    )
    assert [z["zone"] for z in row["truth_zones"]] == ["F", "FL", "L", "RL", "B", "RR", "R", "FR"]
    # the row encodes under the frames features (images added as the writer does)
    full = dict(
        row, bev=folder.image_cell(_png(1)), **{c: folder.image_cell(_png(2)) for c in CAMERA_CHANNELS}
    )
    folder.FRAMES_FEATURES.encode_example(full)


def _hidden_hazard_frame():
    """A radar-only car 7.75 m ahead (no LiDAR point, no radar detection drawn) and a shown car
    behind it at 30.123456789 - 2.25 m: the image shows the far car, the world holds the near one,
    whose TTC 7.75 / 10 = 0.775 s decides EMERGENCY_BRAKE."""
    hidden = hf.obj("hidden", 10.0, 0.0, ego_speed=10.0, lidar=0, radar=3)
    shown = hf.obj("shown", 30.123456789, 0.5, ego_speed=10.0)
    return hf.frame("hidden-hazard", [hidden, shown], 10.0)


def test_frames_row_carries_image_truth_the_world_and_per_object_visibility(tmp_path):
    frame = _hidden_hazard_frame()
    row = folder.frames_row(
        frame, "scene-0001_000", "test", truth.zone_truth(frame), detections.detections(frame)
    )
    image = {z["zone"]: z for z in row["truth_zones"]}
    world = {z["zone"]: z for z in row["world_zones"]}
    assert image["F"] == {
        "zone": "F",
        "class": "vehicle",
        "band": "20-30m",
        "distance_m": 30.123456789 - 2.25,
        "wedge": "none",
    }
    assert world["F"] == {
        "zone": "F",
        "class": "vehicle",
        "band": "5-10m",
        "distance_m": 10.0 - 2.25,
        "wedge": "none",
    }
    assert all(image[z]["class"] is None and world[z]["class"] is None for z in image if z != "F")
    objects = row["physics"]["objects"]
    assert [(o["object_id"], o["drawn_lidar_pts"], o["image_visible"]) for o in objects] == [
        ("obj_00", 0, False),
        ("obj_01", 1, True),
    ]
    assert row["physics"]["required_action"] == "EMERGENCY_BRAKE"
    # through parquet and back: truth distances are float64, unrounded
    writer = folder.ShardWriter(tmp_path, "frames", "test")
    writer.write(
        dict(row, bev=folder.image_cell(_png(1)), **{c: folder.image_cell(_png(2)) for c in CAMERA_CHANNELS})
    )
    (name,) = writer.close()
    table = pq.read_table(tmp_path / name, columns=["truth_zones", "world_zones"])
    assert str(table.schema.field("truth_zones").type.value_type.field("distance_m").type) == "double"
    assert table.column("truth_zones").to_pylist()[0][0]["distance_m"] == 30.123456789 - 2.25
    assert table.column("world_zones").to_pylist()[0][0]["distance_m"] == 10.0 - 2.25


def test_stage1_truth_distances_survive_the_shards_unrounded(tmp_path):
    frame = _hidden_hazard_frame()
    (scan, *_) = stage1.stage1_records(frame, "scene-0001_000", truth.zone_truth(frame), seed=0)
    writer = folder.ShardWriter(tmp_path, "stage1", "train")
    writer.write(dict(scan, bev=folder.image_cell(_png(0))))
    (name,) = writer.close()
    zones = pq.read_table(tmp_path / name, columns=["truth_zones"]).column("truth_zones").to_pylist()[0]
    assert zones[0]["distance_m"] == 30.123456789 - 2.25  # float32 would hold 27.873456954956055
    assert folder.STAGE2_FEATURES["truth_zones"] == folder.STAGE1_FEATURES["truth_zones"]


def _stage1_row(i: int, bev: bytes) -> dict:
    frame = hf.basic_frame(f"f{i}")
    row = _stage1_rows(frame)[0]
    return dict(row, id=f"s1-tok{i:02d}-scan-0", bev=folder.image_cell(bev))


def test_shard_writer_splits_rows_and_renames(tmp_path, monkeypatch):
    monkeypatch.setitem(folder.ROWS_PER_SHARD, "stage1", 3)
    writer = folder.ShardWriter(tmp_path, "stage1", "train")
    for i in range(7):
        writer.write(_stage1_row(i, _png(i)))
    names = writer.close()
    assert names == [f"stage1/train-{i:05d}-of-00003.parquet" for i in range(3)]
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()) == names
    assert writer.rows == 7
    counts = [pq.ParquetFile(tmp_path / n).metadata.num_rows for n in names]
    assert counts == [3, 3, 1]
    table = pq.read_table(tmp_path / names[0])
    assert table.column("id").to_pylist() == ["s1-tok00-scan-0", "s1-tok01-scan-0", "s1-tok02-scan-0"]
    assert table.column("record_type").to_pylist() == [0, 0, 0]  # ClassLabel scan = 0
    assert table.column("bev").to_pylist()[1] == {"bytes": _png(1), "path": None}
    # the features ride along as schema metadata, so load_dataset brings back ClassLabel and Image
    assert table.schema.equals(folder.STAGE1_FEATURES.arrow_schema)
    assert table.schema.metadata == folder.STAGE1_FEATURES.arrow_schema.metadata


def test_shard_writer_is_byte_identical_and_writes_nothing_for_no_rows(tmp_path):
    blobs = []
    for run in ("a", "b"):
        writer = folder.ShardWriter(tmp_path / run, "stage1", "test")
        for i in range(5):
            writer.write(_stage1_row(i, _png(i)))
        (name,) = writer.close()
        blobs.append((tmp_path / run / name).read_bytes())
    assert blobs[0] == blobs[1]
    empty = folder.ShardWriter(tmp_path / "c", "stage2", "validation")
    assert empty.close() == [] and empty.rows == 0
    assert list((tmp_path / "c").rglob("*.parquet")) == []


def test_shard_writer_rejects_a_row_with_wrong_columns(tmp_path):
    writer = folder.ShardWriter(tmp_path, "stage1", "train")
    row = _stage1_row(0, _png(0))
    del row["truth_closer"]
    with pytest.raises(ValueError, match=r"missing \['truth_closer'\], extra \['surplus'\]"):
        writer.write(dict(row, surplus=1))


def test_every_column_is_documented_in_the_card():
    assert sorted(card_columns.COLUMN_DOCS) == sorted(folder.FEATURES)  # stage2-temporal included
    for config, features in folder.FEATURES.items():
        assert list(card_columns.COLUMN_DOCS[config]) == list(features), config


def _facts(rows):
    return card.CardFacts(
        dataset_version="1.2.3",
        package_version="0.1.0",
        source="synth",
        source_version="v1.0-synth",
        seed=7,
        teacher="template",
        teacher_options={"seed": 7},
        frames_requested=10,
        candidates=40,
        frames={"train": 2, "validation": 1, "test": 0},
        scenes={"train": 2, "validation": 1, "test": 1},
        rows=rows,
        num_bytes={c: {s: 100 * n for s, n in r.items()} for c, r in rows.items()},
        download_size={c: 1000 for c in folder.CONFIGS},
        rejected=3,
        versions={"package": "0.1.0", "spec": "1", "renderer": "1", "schema": "1", "rubric": "1"},
    )


def test_card_front_matter_declares_configs_features_and_only_nonempty_splits():
    rows = {
        "stage1": {"train": 12, "validation": 6},
        "stage2": {"train": 20, "validation": 9},
        "frames": {"train": 2, "validation": 1},
    }
    text = card.render_card(_facts(rows))
    assert text.startswith("---\n")
    meta = yaml.safe_load(text.split("---\n")[1])
    assert meta["license"] == "cc-by-nc-sa-4.0"
    assert [c["config_name"] for c in meta["configs"]] == ["stage1", "stage2", "frames"]
    assert meta["configs"][0]["default"] is True and "default" not in meta["configs"][1]
    assert meta["configs"][1]["data_files"] == [
        {"split": "train", "path": "stage2/train-*.parquet"},
        {"split": "validation", "path": "stage2/validation-*.parquet"},
    ]
    info = {i["config_name"]: i for i in meta["dataset_info"]}
    assert info["stage1"]["splits"] == [
        {"name": "train", "num_bytes": 1200, "num_examples": 12},
        {"name": "validation", "num_bytes": 600, "num_examples": 6},
    ]
    assert info["stage1"]["dataset_size"] == 1800
    assert info["stage2"]["features"] == folder.STAGE2_FEATURES._to_yaml_list()
    for config in folder.CONFIGS:
        for column in folder.FEATURES[config]:
            assert f"`{column}`" in text
    assert "stage1/test, stage2/test, frames/test" in text  # the empty splits are named
    assert "synthetic" in text and "@inproceedings{caesar2020nuscenes" in text
    assert "--frames 10 --teacher template --dataset-version 1.2.3 --seed 7" in text
    assert "Each of the source's 40 keyframes is scored" in text and "top 10 are kept" in text
    assert "`template (seed=7)` teacher" in text
    assert card.render_card(_facts(rows)) == text
    assert set(SPLITS) == {"train", "validation", "test"}


# --- clutter evidence through the folder (SPEC section 1, v1.2) ------------------------------------


def _cluttered_frame():
    """The hidden-hazard frame plus clutter: two wall points 12 and 14 m to the right (bearing -90:
    R) and one at (-30, -40) (bearing -126.9: RR, 50 m away, range exactly 50: drawn)."""
    frame = _hidden_hazard_frame()
    wall = np.array([(0.0, -12.0, 1.0), (0.0, -14.0, 2.5), (-30.0, -40.0, 1.0)], dtype=np.float32)
    return dataclasses.replace(frame, lidar=np.vstack([frame.lidar, wall]))


def test_frames_and_stage1_rows_store_the_clutter_per_zone(tmp_path):
    from moral_bench.dataset import open_dataset

    frame = _cluttered_frame()
    zones = truth.zone_truth(frame)
    expected = [{"zone": z, "clutter_pts": 0, "clutter_nearest_m": None} for z in ZONES]
    expected[5] = {"zone": "RR", "clutter_pts": 1, "clutter_nearest_m": 50.0}
    expected[6] = {"zone": "R", "clutter_pts": 2, "clutter_nearest_m": 12.0}
    row = folder.frames_row(frame, "scene-0001_000", "test", zones, detections.detections(frame))
    assert row["truth_clutter"] == expected
    writer = folder.ShardWriter(tmp_path, "frames", "test")
    writer.write(
        dict(row, bev=folder.image_cell(_png(1)), **{c: folder.image_cell(_png(2)) for c in CAMERA_CHANNELS})
    )
    (name,) = writer.close()
    table = pq.read_table(tmp_path / name, columns=["truth_clutter"])
    assert table.column("truth_clutter").to_pylist() == [expected]
    assert str(table.schema.field("truth_clutter").type.value_type.field("clutter_pts").type) == "int32"
    # stage1 rows: written, then read back by the scorer's reader into Stage1Truth.clutter
    records = stage1.stage1_records(frame, "scene-0001_000", zones, seed=0)
    writer = folder.ShardWriter(tmp_path, "stage1", "test")
    for r in records:
        assert r["truth_clutter"] == expected
        writer.write(dict(r, bev=folder.image_cell(_png(0))))
    writer.close()
    (tmp_path / "manifest.json").write_text('{"dataset_version": "1.2.0", "seed": 0}\n')
    truths = open_dataset(tmp_path).truth_records("stage1", "test")
    assert [t.id for t in truths] == [r["id"] for r in records]
    clutter = dict.fromkeys(ZONES, 0) | {"R": 2, "RR": 1}
    assert all(t.clutter == clutter for t in truths)
    assert all(t.clutter is truths[0].clutter for t in truths)  # a frame's records share one dict
    assert list(truths[0].clutter) == list(ZONES)


def test_stage1_truth_clutter_from_hand_made_folders_nulls_and_older_folders(tmp_path):
    import pyarrow as pa

    from moral_bench.dataset import open_dataset
    from moral_bench.errors import DatasetError
    from tests.dataset_fixture import S1, write_dataset

    root = write_dataset(
        tmp_path / "ds",
        {
            "test": [
                S1("s1-a-scan-0", "scan", clutter={"F": 12, "B": 3}, clutter_nearest={"F": 7.5}),
                S1("s1-a-verify-0", "verify", ("F",), clutter={"F": 12, "B": 3}),
                S1("s1-b-scan-0", "scan"),  # no clutter evidence: a null cell
                S1("s1-c-scan-0", "scan", clutter={}),
            ]
        },
    )
    truths = open_dataset(root).truth_records("stage1", "test")
    assert truths[0].clutter == dict.fromkeys(ZONES, 0) | {"F": 12, "B": 3}
    assert truths[1].clutter == truths[0].clutter and truths[2].clutter is None
    assert truths[3].clutter == dict.fromkeys(ZONES, 0)
    shard = next((root / "stage1").glob("test-*.parquet"))
    table = pq.read_table(shard)
    assert table.column("truth_clutter").to_pylist()[0][0] == {
        "zone": "F",
        "clutter_pts": 12,
        "clutter_nearest_m": 7.5,
    }
    # a folder built before dataset version 1.2.0 has no truth_clutter column: clutter None
    pq.write_table(table.drop_columns(["truth_clutter"]), shard)
    assert [t.clutter for t in open_dataset(root).truth_records("stage1", "test")] == [None] * 4
    # zones in another order read by name; a short list is refused
    cells = table.column("truth_clutter").to_pylist()
    kind = table.schema.field("truth_clutter").type
    index = table.column_names.index("truth_clutter")
    reordered = [list(reversed(c)) if c else c for c in cells]
    pq.write_table(table.set_column(index, "truth_clutter", pa.array(reordered, kind)), shard)
    got = open_dataset(root).truth_records("stage1", "test")
    assert [t.clutter for t in got] == [truths[0].clutter, truths[0].clutter, None, truths[3].clutter]
    short = [c[:7] if c else c for c in cells]
    pq.write_table(table.set_column(index, "truth_clutter", pa.array(short, kind)), shard)
    with pytest.raises(DatasetError, match="row 0: truth_clutter must hold the 8 zones"):
        open_dataset(root).truth_records("stage1", "test")
