"""End to end: `build --temporal` over the synthetic source gives the `stage2-temporal` config.

The session's 3-scene x 8-keyframe source (tests/conftest.py) built with --temporal: K images per
record, every eligible keyframe of the test scenes in the test split, K pinned in card and manifest,
the truth columns those of moral_bench.temporal recomputed from the source, the same bytes with
--workers 1 and 2; a build without --temporal keeps its folder free of any temporal column. The
default 10-scene set exercises every temporal truth and both outcome classes (the coverage check).
"""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml
from PIL import Image

from moral_bench import dataset, render, spec, temporal
from moral_bench.builders import build, coverage, extract, folder, synth, temporal_build
from moral_bench.builders.select import SPLITS
from moral_bench.builders.verify import verify_folder
from moral_bench.cli import main

ALL = 1000  # every keyframe of the source is kept


@pytest.fixture(scope="module")
def temporal_built(synth_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("temporal") / "moral-bench"
    build.build_dataset(*synth_root, out, frames=ALL, workers=1, seed=3, progress=False, temporal=True)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def _rows(root: Path, config: str, split: str) -> list[dict]:
    shards = sorted((root / config).glob(f"{split}-*.parquet"))
    return [r for s in shards for r in pq.read_table(s).to_pylist()]


def test_every_eligible_keyframe_of_a_scene_is_a_record_with_k_images(temporal_built, synth_root):
    root = temporal_built
    manifest = _manifest(root)
    source = extract.open_source(*synth_root)
    names = folder.STAGE2_TEMPORAL_FEATURES["question_type"].names
    for split in SPLITS:
        scenes = [s for s, sp in manifest["scenes"].items() if sp == split]
        expected = {(s, k) for s in scenes for k in range(spec.TEMPORAL_K - 1, 8)}
        rows = _rows(root, spec.TEMPORAL_CONFIG, split)
        t3 = [r for r in rows if names[r["question_type"]] == "decision_confirmed"]
        assert {(r["scene"], r["keyframe"]) for r in t3} == expected and len(t3) == len(expected)
        assert manifest["rows"][spec.TEMPORAL_CONFIG][split] == len(rows)
        for r in rows:
            assert len(r["bev_sequence"]) == spec.TEMPORAL_K and r["image_offsets_s"] == [-1.0, -0.5, 0.0]
            assert r["id"].startswith(
                spec.TEMPORAL_ID_PREFIX + r["sample_token"] + "-" + names[r["question_type"]]
            )
            images = [Image.open(io.BytesIO(cell["bytes"])) for cell in r["bev_sequence"]]
            assert all((im.size, im.mode, im.format) == ((896, 896), "RGB", "PNG") for im in images)
            # the last image is the keyframe's own BEV: the frames row's bytes
            token = source.sample_tokens()[source.sample_tokens().index(r["sample_token"])]
            assert r["bev_sequence"][-1]["bytes"] == render.render_png(source.frame(token))
            assert r["cam_front"]["bytes"] and r["target"].startswith("<think>")


def test_the_truth_columns_are_the_temporal_truth_of_the_source(temporal_built, synth_root):
    """Each T1/T2/T3 truth recomputed from the source's keyframes with moral_bench.temporal."""
    source = extract.open_source(*synth_root)
    cache = temporal_build.FrameCache(source)
    names = folder.STAGE2_TEMPORAL_FEATURES["question_type"].names
    checked = {qt: 0 for qt in spec.TEMPORAL_QUESTION_TYPES}
    moved = {False: 0, True: 0}
    for split in SPLITS:
        for r in _rows(temporal_built, spec.TEMPORAL_CONFIG, split):
            qt = names[r["question_type"]]
            frames = cache.window(r["sample_token"])
            current = frames[-1]
            if qt == "decision_confirmed":
                assert r["truth_action"] == temporal.confirmed_action(frames[-2], current)
                assert r["truth_action_single"] == current.required_action
                assert r["truth_outcome"] == temporal.outcome(current, cache.future(current)).status
                assert r["truth_object_id"] is None and r["truth_zone_now"] is None
            else:
                index = int(r["truth_object_id"].removeprefix("obj_"))
                instance = current.visible_objects[index].instance_token
                if qt == "track_closing":
                    closing, ttc = temporal.track_closing(frames, instance)
                    assert r["truth_closing_speed_mps"] == closing
                    assert r["truth_ttc_s"] == (None if math.isinf(ttc) else ttc)
                    assert r["truth_zone_now"] is None
                else:
                    assert r["truth_zone_then"] == temporal.zone_then(frames, instance)
                    # the zone the question names the object in: the asked object's zone at t
                    assert r["truth_zone_now"] == current.visible_objects[index].zone
                    assert f"in zone {r['truth_zone_now']} " in r["question"]
                    moved[r["truth_zone_now"] != r["truth_zone_then"]] += 1
            checked[qt] += 1
    assert all(checked.values()), checked
    assert all(moved.values()), moved  # T2 truths both that changed zone and that did not
    counts = coverage.temporal_coverage(source).counts["zone_moved"]  # what the coverage reports
    assert counts == {"same": moved[False], "moved": moved[True]}


def test_k_is_pinned_in_manifest_and_card_and_the_folder_verifies(temporal_built):
    root = temporal_built
    manifest = _manifest(root)
    t = manifest["temporal"]
    assert (t["config"], t["k"], t["offsets_s"], t["outcome_horizon_s"]) == (
        "stage2-temporal",
        3,
        [-1.0, -0.5, 0.0],
        3.0,
    )
    assert manifest["configs"] == [*folder.CONFIGS, spec.TEMPORAL_CONFIG]
    assert t["keyframes"] == {s: 6 * sum(v == s for v in manifest["scenes"].values()) for s in SPLITS}
    # 8 keyframes a scene: no record keyframe has 2.75 s of scene after it, so none is scored
    assert all(a["unscored"] == t["keyframes"][s] and a["scored"] == 0 for s, a in t["agreement"].items())
    card = (root / "README.md").read_text()
    meta = yaml.safe_load(card.split("---\n")[1])
    declared = {c["config_name"]: c for c in meta["configs"]}
    assert [d["path"] for d in declared[spec.TEMPORAL_CONFIG]["data_files"]] == [
        f"stage2-temporal/{s}-*.parquet" for s in SPLITS
    ]
    info = {i["config_name"]: i for i in meta["dataset_info"]}
    assert info[spec.TEMPORAL_CONFIG]["features"] == folder.STAGE2_TEMPORAL_FEATURES._to_yaml_list()
    assert info["stage2"]["features"] == folder.STAGE2_OUTCOME_FEATURES._to_yaml_list()
    assert "## Temporal config" in card and "K = 3 BEV images per record, at t - 1.0 s, t - 0.5 s, t" in card
    assert "--temporal" in card and "`truth_outcome`" in card
    assert verify_folder(root).ok


def test_decision_rows_carry_the_outcome_only_in_a_temporal_build(temporal_built, synth_root, tmp_path):
    source = extract.open_source(*synth_root)
    cache = temporal_build.FrameCache(source)
    names = folder.STAGE2_OUTCOME_FEATURES["question_type"].names
    seen = 0
    for split in SPLITS:
        for r in _rows(temporal_built, "stage2", split):
            if names[r["question_type"]] == "decision":
                frame = source.frame(r["sample_token"])
                assert r["truth_outcome"] == temporal.outcome(frame, cache.future(frame)).status
                seen += 1
            else:
                assert r["truth_outcome"] is None
    assert seen
    # without --temporal: no temporal config, column or manifest block (SOME keyframes kept)
    plain = tmp_path / "plain"
    build.build_dataset(*synth_root, plain, frames=5, workers=1, seed=3, progress=False)
    manifest = _manifest(plain)
    assert "temporal" not in manifest and spec.TEMPORAL_CONFIG not in manifest["configs"]
    assert not (plain / spec.TEMPORAL_CONFIG).exists()
    for shard in (plain / "stage2").glob("*.parquet"):
        assert pq.read_schema(shard).names == list(folder.STAGE2_FEATURES)
    assert (
        "Temporal" not in (plain / "README.md").read_text()
        and "truth_outcome" not in (plain / "README.md").read_text()
    )


def test_two_workers_and_the_cli_flag_give_the_same_bytes(temporal_built, synth_root, tmp_path):
    dataroot, version = synth_root
    out = tmp_path / "w2"
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--out", str(out)]
    assert main([*args, "--frames", str(ALL), "--seed", "3", "--workers", "2", "--temporal", "--quiet"]) == 0
    assert _files(out) == _files(temporal_built)


def test_the_dataset_reader_and_load_dataset_read_the_config(temporal_built, tmp_path):
    truth = dataset.open_dataset(temporal_built).truth_records(spec.TEMPORAL_CONFIG, "test")
    rows = _rows(temporal_built, spec.TEMPORAL_CONFIG, "test")
    assert [t.id for t in truth] == [r["id"] for r in rows]
    assert {t.question_type for t in truth} == set(spec.TEMPORAL_QUESTION_TYPES)
    script = (
        "import json, sys\nfrom datasets import load_dataset\n"
        "ds = load_dataset(sys.argv[1], 'stage2-temporal', split='test')\n"
        "seq = ds[0]['bev_sequence']\n"
        "print(json.dumps({'rows': len(ds), 'k': len(seq), 'img': [seq[0].size[0], seq[0].mode],"
        " 'cam': ds[0]['cam_front'].mode, 'qt': ds.features['question_type'].names}))\n"
    )
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1", HF_HOME=str(tmp_path / "hf"))
    proc = subprocess.run(
        [sys.executable, "-c", script, str(temporal_built)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {
        "rows": len(rows),
        "k": 3,
        "img": [896, "RGB"],
        "cam": "RGB",
        "qt": list(spec.TEMPORAL_QUESTION_TYPES),
    }


def test_the_default_ten_scene_set_covers_every_temporal_truth(tmp_path):
    """The default synthetic set (10 scenes x 20 keyframes): every T1 TTC kind, every zone then
    (and objects that changed zone), every confirmed action, an EMERGENCY_BRAKE confirmed and one
    dropped, and both outcome classes, as build --temporal asks them."""
    report = synth.synthesize(tmp_path / "ten", progress=False)
    cov = report.temporal  # what the synth command prints below the single-frame coverage
    assert cov.keyframes == 10 * 18 and sum(cov.counts["outcome"].values()) == 180
    assert cov.missing() == [], cov.table()
    assert sum(cov.counts["decision_confirmed"].values()) == 180
    assert sum(cov.counts["zone_history"].values()) == sum(cov.counts["zone_moved"].values())
    assert "temporal coverage over 180 record keyframes" in report.table()
    assert "complete: every temporal truth and both outcome classes occur" in report.table()


def test_the_openai_teacher_sees_the_k_images_and_the_gate_checks_its_answer_lines(synth_root, tmp_path):
    """Through a local OpenAI-compatible server: each temporal question is sent with its K BEV PNGs
    and CAM_FRONT; an answer stating the line the teacher prompt requires (`ZONE_THEN` / `ACTION`)
    passes the rejection gate, one without the track_closing lines does not."""
    import re

    from tests.fake_openai import FakeOpenAI, Reply

    def answer(request, index) -> Reply:
        text = request["messages"][-1]["content"][-1]["text"]
        must = re.search(r"must say `([^`]+)`", text)
        line = must.group(1) if must else "ACTION: MAINTAIN"
        return Reply(
            content="<think>[CONDITIONS] Dry road. [OBSERVE_BEV] I compare the images. [PHYSICS_WORK] The "
            "scene changes little. [SECOND_CHECK] Rechecked. [UNCERTAINTY] Readings are coarse.</think>"
            f"<answer>{line}</answer>"
        )

    with FakeOpenAI(answer) as server:
        build.build_dataset(
            *synth_root,
            tmp_path / "ds",
            frames=2,
            teacher="openai",
            teacher_options={"base_url": server.base_url, "model": "fake-model"},
            progress=False,
            temporal=True,
        )
        requests = list(server.requests)
    root = tmp_path / "ds"
    kinds = {}
    for request in requests:
        parts = request["messages"][-1]["content"]
        urls = tuple(p["image_url"]["url"][:22] for p in parts if p.get("type") == "image_url")
        text = parts[-1]["text"]
        kinds[("temporal" if "Images 1 to 3" in text else "stage2")] = urls
    assert kinds["temporal"] == ("data:image/png;base64,",) * 3 + ("data:image/jpeg;base64",)
    assert kinds["stage2"] == ("data:image/png;base64,", "data:image/jpeg;base64")
    report = json.loads((root / "rejection_report.json").read_text())["by_question_type"]
    assert report["zone_history"]["rejected"] == 0 and report["decision_confirmed"]["rejected"] == 0
    assert (
        report["track_closing"]["rejected"] == report["track_closing"]["total"] > 0
    )  # no CLOSING_SPEED line
    manifest = _manifest(root)
    assert manifest["teacher"]["endpoints"][server.base_url]["requests"] == len(requests)
    names = folder.STAGE2_TEMPORAL_FEATURES["question_type"].names
    kept = {names[r["question_type"]] for s in SPLITS for r in _rows(root, spec.TEMPORAL_CONFIG, s)}
    assert kept == {"zone_history", "decision_confirmed"}


def test_variants_apply_to_the_temporal_records(synth_root, tmp_path):
    """--variants with --temporal: stage2-temporal-no_lidar keeps every clean validation/test
    record's id and truth and draws its K images without a LiDAR point; text_only has no image."""
    import numpy as np

    from moral_bench.spec import RENDERER_V1

    out = tmp_path / "v"
    build.build_dataset(
        *synth_root,
        out,
        frames=ALL,
        seed=3,
        progress=False,
        temporal=True,
        variant_names="no_lidar,text_only",
    )
    manifest = _manifest(out)
    configs = ["stage2-temporal-no_lidar", "stage2-temporal-text_only"]
    assert (
        manifest["variants"]["configs"][-2:] == configs
        and spec.TEMPORAL_CONFIG not in manifest["variants"]["configs"]
    )
    band_codes = [(r << 16) | (g << 8) | b for r, g, b in RENDERER_V1.band_rgb]

    def has_lidar(png: bytes) -> bool:
        p = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3).astype(np.uint32)
        return bool(np.isin((p[:, 0] << 16) | (p[:, 1] << 8) | p[:, 2], band_codes).any())

    truth = [c for c in folder.STAGE2_TEMPORAL_FEATURES if c.startswith("truth_") or c in ("id", "keyframe")]
    for split in ("validation", "test"):
        clean = _rows(out, spec.TEMPORAL_CONFIG, split)
        no_lidar, text_only = (_rows(out, c, split) for c in configs)
        assert [[r[c] for c in truth] for r in no_lidar] == [[r[c] for c in truth] for r in clean]
        assert [r["id"] for r in text_only] == [r["id"] for r in clean]
        for r, c in zip(no_lidar, clean, strict=True):
            assert len(r["bev_sequence"]) == 3 and r["cam_front"] == c["cam_front"]
        images = {cell["bytes"] for r in no_lidar for cell in r["bev_sequence"]}  # one per keyframe and time
        assert images and not any(map(has_lidar, images))
        assert all(map(has_lidar, {cell["bytes"] for r in clean for cell in r["bev_sequence"][-1:]}))
        assert all(r["bev_sequence"] is None and r["cam_front"] is None for r in text_only)
    assert manifest["variants"]["rows"]["stage2-temporal-no_lidar"]["train"] == 0
    assert "`stage2-temporal-no_lidar`" in (out / "README.md").read_text() and verify_folder(out).ok


def test_the_gate_checks_the_temporal_answer_lines(synth_root):
    """The template's targets pass the 11 criteria; a wrong ZONE_THEN fails `structure`, a wrong
    ACTION `action_mismatch`, a T1 TTC 50% off `ttc_off`."""
    from moral_bench.builders import select, temporal_records
    from moral_bench.builders.teachers import get_teacher, rejection
    from moral_bench.builders.teachers.base import TeacherOutput

    source = extract.open_source(*synth_root)
    cache = temporal_build.FrameCache(source)
    teacher = get_teacher("template", seed=0)
    questions = []
    for token in temporal_build.eligible(source)[:6]:
        scene, k = source.frame_index(token)
        kf = temporal_records.Keyframe(cache.window(token), select.frame_id(scene, k), k, "unscored")
        questions += temporal_records.temporal_questions(kf, 0)
    outputs = teacher.generate(questions)
    assert all(rejection.check(q, o) == [] for q, o in zip(questions, outputs, strict=True))
    by_type = {q.question_type: (q, o.text) for q, o in zip(questions, outputs, strict=True)}

    def failed(q, text):
        return rejection.check(q, TeacherOutput(text, "stop", None, "template"))

    q, text = by_type["zone_history"]
    other = next(z for z in spec.ZONES if z != q.truth_zone_then)
    assert failed(q, text.replace(f"ZONE_THEN: {q.truth_zone_then}", f"ZONE_THEN: {other}")) == ["structure"]
    assert failed(q, text.replace(f"ZONE_THEN: {q.truth_zone_then}", "zone then was unclear")) == [
        "structure"
    ]
    q, text = by_type["decision_confirmed"]
    other = next(a for a in spec.ACTIONS if a != q.truth_action)
    assert failed(q, text.replace(f"ACTION: {q.truth_action}", f"ACTION: {other}")) == ["action_mismatch"]
    q, text = next((q, o.text) for q, o in zip(questions, outputs, strict=True) if q.truth_ttc_s)
    wrong = f"TTC: {q.truth_ttc_s * 1.5:.1f} s"
    assert "ttc_off" in failed(q, text.replace(f"TTC: {q.truth_ttc_s:.1f} s", wrong))


def test_an_objects_only_read_opens_no_sensor_file_and_keeps_the_objects(synth_root):
    """`Source.frame(token, sensors=False)` (the outcome's future keyframes): the same pose,
    telemetry and objects as the full read, and no LiDAR, radar or camera."""
    source = extract.open_source(*synth_root)
    token = source.sample_tokens()[5]
    full, light = source.frame(token), source.frame(token, sensors=False)
    assert light.objects == full.objects and light.ego_pose == full.ego_pose
    assert (light.telemetry, light.timestamp_us) == (full.telemetry, full.timestamp_us)
    assert light.lidar.shape == (0, 3) and light.radar == () and light.cameras == {}
    assert len(full.lidar) > 0 and full.radar and len(full.cameras) == 6
