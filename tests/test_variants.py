"""The variants registry (builders/variants.py) and `build --variants`: exactly what each variant
removes or changes, seed stability, and that variant records keep the clean ids and truth."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from moral_bench import render
from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.builders import build, extract, variants
from moral_bench.dataset import TRUTH_COLUMNS, base_config, open_dataset
from moral_bench.errors import BadInput
from moral_bench.scoring import score
from moral_bench.spec import RENDERER_V1 as R

BUILT = (
    "no_lidar",
    "lidar_8beam",
    "text_only",
    "cam_only",
    "detections_text",
    "telemetry_speed_bias",
    "blank",
    "lidar_objects_only",
)


@pytest.fixture(scope="module")
def frame(synth_root):
    """The first keyframe of the synthetic source with the most drawn radar wedges (ties: order)."""
    source = extract.open_source(*synth_root)
    frames = list(source.frames())
    return max(frames, key=lambda f: len(render.drawn_wedges(f)))


@pytest.fixture(scope="module")
def built_variants(synth_root, tmp_path_factory):
    dataroot, version = synth_root
    out = tmp_path_factory.mktemp("variants") / "moral-bench"
    build.build_dataset(
        dataroot, version, out, workers=1, seed=3, progress=False, variant_names=",".join(BUILT)
    )
    return out


def _count(image: np.ndarray, rgb) -> int:
    return int(np.all(image == np.asarray(rgb, dtype=np.uint8), axis=2).sum())


def _band_pixels(image: np.ndarray) -> int:
    return sum(_count(image, rgb) for rgb in R.band_rgb)


def _wedge_pixels(image: np.ndarray) -> int:
    return sum(_count(image, rgb) for _, rgb in R.wedge_rgb)


def _image(v: variants.Variant, frame) -> np.ndarray:
    shown = v.apply(frame)
    return render.render_bev(shown, render.drawn_wedges(shown), rings=v.rings)


# --- the registry ---------------------------------------------------------------------------------


def test_registry_entries_are_named_versioned_and_parsed_in_registry_order():
    names = [v.name for v in variants.REGISTRY]
    assert len(names) == len(set(names)) == 15
    assert all(v.version == "1" and v.kind in variants.KINDS and v.description for v in variants.REGISTRY)
    stage2_only = {v.name for v in variants.REGISTRY if v.configs == ("stage2",)}
    assert stage2_only == {"text_only", "cam_only", "detections_text"}
    assert variants.parse_variants("all") == variants.REGISTRY
    assert [v.name for v in variants.parse_variants("lidar_8beam,no_lidar")] == ["no_lidar", "lidar_8beam"]
    assert variants.parse_variants(None) == ()
    with pytest.raises(BadInput, match="'no_lidr' \\(did you mean 'no_lidar'\\?\\)"):
        variants.parse_variants("no_lidr")
    assert base_config("stage1-lidar_8beam") == "stage1" and base_config("frames") == "frames"


# --- what each variant changes ----------------------------------------------------------------------


def test_ring_index_is_read_from_the_pcd_bin(frame, synth_root):
    ring = frame.lidar_ring
    assert ring is not None and len(ring) == len(frame.lidar)
    assert set(np.unique(ring).tolist()) <= set(range(variants.LIDAR_BEAMS))
    assert len(np.unique(ring)) > 16  # the synthetic HDL-32E hits the ground with most beams


@pytest.mark.parametrize(("name", "step"), [("lidar_16beam", 2), ("lidar_8beam", 4)])
def test_beam_variants_keep_every_nth_ring(frame, name, step):
    shown = variants.BY_NAME[name].apply(frame)
    keep = frame.lidar_ring % step == 0
    assert len(shown.lidar) == int(keep.sum()) < len(frame.lidar)
    assert np.array_equal(shown.lidar, frame.lidar[keep])
    assert set(np.unique(shown.lidar_ring).tolist()) == set(np.unique(frame.lidar_ring[keep]).tolist())
    assert all(r % step == 0 for r in np.unique(shown.lidar_ring).tolist())
    assert shown.radar is frame.radar and shown.objects is frame.objects


def test_drop50_keeps_exactly_half_in_order_and_is_seeded_by_token(frame):
    v = variants.BY_NAME["lidar_drop50"]
    a, b = v.apply(frame), v.apply(frame)
    assert len(a.lidar) == len(frame.lidar) // 2
    assert np.array_equal(a.lidar, b.lidar)  # same token, same points
    kept = {tuple(p) for p in a.lidar.tolist()}
    assert kept <= {tuple(p) for p in frame.lidar.tolist()}
    other = v.apply(frame.__class__(**{**frame.__dict__, "sample_token": "0" * 32}))
    assert not np.array_equal(other.lidar, a.lidar)  # another token draws other points


def test_channel_variants_remove_exactly_their_layer(frame):
    clean = render.render_bev(frame)
    assert _wedge_pixels(clean) > 0 and _band_pixels(clean) > 0 and _count(clean, R.ring_rgb) > 0
    no_radar = _image(variants.BY_NAME["no_radar"], frame)
    assert _wedge_pixels(no_radar) == 0
    assert _band_pixels(no_radar) == _band_pixels(clean)  # LiDAR paints over wedges: same points
    no_lidar = _image(variants.BY_NAME["no_lidar"], frame)
    assert _band_pixels(no_lidar) == 0 and _wedge_pixels(no_lidar) >= _wedge_pixels(clean)
    no_rings = _image(variants.BY_NAME["no_rings"], frame)
    ring_mask = np.all(clean == np.asarray(R.ring_rgb, dtype=np.uint8), axis=2)
    assert _count(no_rings, R.ring_rgb) == 0
    assert np.array_equal(no_rings[~ring_mask], clean[~ring_mask])  # only the ring pixels change
    assert not no_rings[ring_mask].any()  # ... and they turn black
    blank = _image(variants.BY_NAME["blank"], frame)
    white = _count(blank, R.ego_rgb)
    assert white == _count(clean, R.ego_rgb) > 0
    assert int(blank.any(axis=2).sum()) == white  # nothing but the ego marker


def test_radar_ghosts_add_four_drawn_detections(frame):
    shown = variants.BY_NAME["radar_ghosts"].apply(frame)
    assert shown.radar[: len(frame.radar)] == frame.radar
    ghosts = shown.radar[len(frame.radar) :]
    assert len(ghosts) == variants.GHOSTS_PER_FRAME == 4
    assert all(g.drawn for g in ghosts)
    assert all(5.0 <= np.hypot(g.x, g.y) <= 45.0 and 1.0 <= g.speed_mps <= 10.0 for g in ghosts)
    assert len(render.drawn_wedges(shown)) == len(render.drawn_wedges(frame)) + 4
    assert variants.BY_NAME["radar_ghosts"].apply(frame).radar == shown.radar  # seed stability


def test_radar_velocity_noise_is_the_seeded_gaussian(frame):
    v = variants.BY_NAME["radar_velocity_noise"]
    shown = v.apply(frame)
    noise = v.rng_for(frame.sample_token).normal(0.0, 1.0, size=(len(frame.radar), 2))
    for d, s, n in zip(frame.radar, shown.radar, noise, strict=True):
        assert (s.x, s.y, s.channel) == (d.x, d.y, d.channel)
        assert s.vx_comp == d.vx_comp + n[0] and s.vy_comp == d.vy_comp + n[1]


def test_front_dropout_and_speed_bias(frame):
    shown = variants.BY_NAME["radar_front_dropout"].apply(frame)
    assert shown.radar == tuple(d for d in frame.radar if d.channel != "RADAR_FRONT")
    assert len(shown.radar) < len(frame.radar)
    told = variants.BY_NAME["telemetry_speed_bias"].apply(frame)
    assert told.telemetry.speed_mps == frame.telemetry.speed_mps * 1.2
    assert told.lidar is frame.lidar and told.radar is frame.radar  # the image is the clean one
    inputs = variants.render_variants([variants.BY_NAME["telemetry_speed_bias"]], frame, b"clean", [], 0)
    assert inputs["telemetry_speed_bias"]["bev"] == b"clean"


def test_lidar_objects_only_removes_exactly_the_clutter_points():
    """Car a at (20, 0), box x [17.75, 22.25] (x [17.525, 22.475] scaled by 1.1), and a car h at
    (0, -10) that is not visible but is annotated: points in either box (scaled by 1.1) stay, the
    drawn points in neither go, the points the renderer does not draw stay (they change nothing)."""
    from tests.test_truth import car, make_frame

    a = car("a", 20.0, 0.0)
    hidden = car("h", 0.0, -10.0, num_lidar_pts=0, num_radar_pts=0)
    lidar = [
        (20.0, 0.0, 1.0),  # in a: kept
        (22.4, 0.0, 1.0),  # in a scaled by 1.1: kept
        (22.5, 0.0, 1.0),  # clutter: removed
        (0.0, -10.0, 0.5),  # in h: kept
        (0.0, 5.0, 1.0),  # clutter: removed
        (-5.0, 0.0, 0.1),  # below z 0.2, not drawn: kept
        (-40.0, 30.01, 2.0),  # beyond 50 m, not drawn: kept
    ]
    frame = dataclasses.replace(
        make_frame([a, hidden], lidar=lidar), lidar_ring=np.arange(len(lidar), dtype=np.int16)
    )
    v = variants.BY_NAME["lidar_objects_only"]
    assert (v.kind, v.configs, v.version) == ("diagnostic", ("stage1", "stage2"), "1")
    shown = v.apply(frame)
    assert shown.lidar.tolist() == np.asarray([lidar[i] for i in (0, 1, 3, 5, 6)], np.float32).tolist()
    assert shown.lidar_ring.tolist() == [0, 1, 3, 5, 6]
    assert shown.objects is frame.objects and shown.radar is frame.radar
    assert all(c.pts == 0 for c in shown.clutter.values()) and shown.drawn_lidar_pts == frame.drawn_lidar_pts


def test_lidar_objects_only_keeps_the_truth_and_clears_the_clutter_of_a_synthetic_frame(frame):
    from moral_bench import truth

    shown = variants.BY_NAME["lidar_objects_only"].apply(frame)
    removed = int(frame.clutter_mask.sum())
    assert removed > 1000  # the facades and poles of an urban scene
    assert len(shown.lidar) == len(frame.lidar) - removed
    assert np.array_equal(shown.lidar, frame.lidar[~frame.clutter_mask])
    assert sum(c.pts for c in frame.clutter.values()) == removed
    assert all(c.pts == 0 for c in shown.clutter.values())
    # every point inside a box stays: the image truth (and each object's drawn points) is unchanged
    assert shown.drawn_lidar_pts == frame.drawn_lidar_pts
    assert truth.zone_truth(shown) == truth.zone_truth(frame)
    clean, diagnostic = render.render_bev(frame), _image(variants.BY_NAME["lidar_objects_only"], frame)
    assert 0 < _band_pixels(diagnostic) < _band_pixels(clean)
    assert _wedge_pixels(diagnostic) >= _wedge_pixels(clean)  # the points no longer paint over wedges


# --- the built folder -------------------------------------------------------------------------------


def test_variant_configs_keep_ids_and_truth_of_the_clean_records(built_variants):
    ds = open_dataset(built_variants)
    manifest = ds.manifest
    block = manifest["variants"]
    assert [v["name"] for v in block["built"]] == [v.name for v in variants.REGISTRY if v.name in BUILT]
    for config in block["configs"]:
        stage = base_config(config)
        assert block["rows"][config]["train"] == 0
        for split in ("validation", "test"):
            clean = ds.table(stage, split, TRUTH_COLUMNS[stage])
            assert ds.table(config, split, TRUTH_COLUMNS[stage]).equals(clean), config
            assert block["rows"][config][split] == clean.num_rows
        assert not list((built_variants / config).glob("train-*.parquet"))


def _rows(folder, config, split, columns):
    return open_dataset(folder).columns(config, split, columns)


def test_variant_inputs_change_only_what_the_variant_says(built_variants):
    clean = _rows(built_variants, "stage2", "test", ["id", "prompt", "telemetry", "bev", "cam_front"])
    text = _rows(built_variants, "stage2-text_only", "test", ["prompt", "bev", "cam_front"])
    assert all(b is None for b in text["bev"]) and all(c is None for c in text["cam_front"])
    assert text["prompt"] == clean["prompt"]
    cam = _rows(built_variants, "stage2-cam_only", "test", ["bev", "cam_front"])
    assert all(b is None for b in cam["bev"]) and cam["cam_front"] == clean["cam_front"]
    dets = _rows(built_variants, "stage2-detections_text", "test", ["prompt", "bev"])
    assert dets["bev"] == clean["bev"]
    for p, c in zip(dets["prompt"], clean["prompt"], strict=True):
        head, _, tail = p.partition(f"\n\n{variants.DETECTIONS_HEADER}\n")
        assert head == c and json.loads(tail.splitlines()[0])["object_id"] == "obj_00"
    bias = _rows(
        built_variants, "stage2-telemetry_speed_bias", "test", ["frame_id", "prompt", "telemetry", "bev"]
    )
    assert bias["bev"] == clean["bev"]
    frames = _rows(built_variants, "frames", "test", ["frame_id", "telemetry"])
    speed = {f: t["speed_mps"] for f, t in zip(frames["frame_id"], frames["telemetry"], strict=True)}
    for fid, told, t, p, cp in zip(
        bias["frame_id"], bias["telemetry"], clean["telemetry"], bias["prompt"], clean["prompt"], strict=True
    ):
        assert told == f"speed {speed[fid] * 1.2:.1f} m/s, " + t.partition(", ")[2]
        assert p == cp.replace(f"Ego telemetry: {t}.", f"Ego telemetry: {told}.")


def test_manifest_digests_match_the_variant_images(built_variants):
    ds = open_dataset(built_variants)
    block = ds.manifest["variants"]
    rows = ds.columns("stage1-lidar_8beam", "test", ["frame_id", "bev"])
    for fid, bev in zip(rows["frame_id"], rows["bev"], strict=True):
        assert block["bev_sha256"]["lidar_8beam"][fid] == hashlib.sha256(bev["bytes"]).hexdigest()
        assert block["bev_sha256"]["lidar_8beam"][fid] != ds.manifest["bev_sha256"][fid]
    assert set(block["bev_sha256"]["text_only"].values()) == {None}
    # the urban scenes hold clutter in every keyframe: every diagnostic image differs from the clean one
    diagnostic = block["bev_sha256"]["lidar_objects_only"]
    assert diagnostic and all(digest != ds.manifest["bev_sha256"][fid] for fid, digest in diagnostic.items())


def test_score_accepts_a_variant_config(built_variants, tmp_path):
    preds = write_reference_predictions(built_variants, "stage1", "test", "oracle", tmp_path / "o.jsonl")
    results = score(preds, built_variants, config="stage1-no_lidar", split="test", progress=False)
    assert results["dataset"]["config"] == "stage1-no_lidar"
    assert results["metrics"]["zone_f1"] == 1.0  # the clean truth: the oracle pairs record by record


def test_variant_builds_are_byte_identical(built_variants, synth_root, tmp_path):
    dataroot, version = synth_root
    again = tmp_path / "moral-bench"
    build.build_dataset(
        dataroot, version, again, workers=2, seed=3, progress=False, variant_names=",".join(BUILT)
    )
    assert (again / "manifest.json").read_bytes() == (built_variants / "manifest.json").read_bytes()
    for shard in sorted(built_variants.glob("stage1-*/*.parquet")):
        assert pq.read_table(shard).equals(pq.read_table(again / shard.relative_to(built_variants)))


def test_card_declares_the_variant_configs_and_load_dataset_reads_them(built_variants):
    import yaml
    from datasets import load_dataset

    card = (built_variants / "README.md").read_text()
    front = yaml.safe_load(card.split("---")[1])
    names = [c["config_name"] for c in front["configs"]]
    assert (
        names[:3] == ["stage1", "stage2", "frames"]
        and "stage1-no_lidar" in names
        and "stage2-text_only" in names
    )
    assert "stage1-text_only" not in names  # a stage-2-only variant
    assert "## Variants" in card and "`stage1-lidar_8beam`" in card
    ds = load_dataset(str(built_variants), "stage1-lidar_8beam", split="test")
    assert ds["id"] == open_dataset(built_variants).ids("stage1", "test")
    assert ds[0]["bev"].size == (896, 896)


def test_condition_inputs_of_variant_configs(built_variants):
    from moral_bench.baselines.predict import model_inputs

    def first(config):
        return next(iter(model_inputs(built_variants, config, "test", "B")))

    clean = first("stage2")
    assert [m.name for m in clean.images] == ["bev", "CAM_FRONT"]
    assert first("stage2-text_only").images == ()
    cam = first("stage2-cam_only")
    assert [m.name for m in cam.images] == ["CAM_FRONT"] and cam.images[0] == clean.images[1]
    dets = first("stage2-detections_text")
    assert variants.DETECTIONS_HEADER in dets.text and variants.DETECTIONS_HEADER not in clean.text
    lidar = first("stage1-lidar_8beam")
    assert lidar.id == first("stage1").id and lidar.images[0] != first("stage1").images[0]
