"""End to end: `build_dataset` over the synthetic source -> a folder `load_dataset` reads offline.

One small build (a few keyframes, selected from more) is shared by the tests; a second one with
two worker processes must be byte-identical to it. Loading runs in a subprocess with
HF_HUB_OFFLINE=1 and HF_HOME / HF_DATASETS_CACHE in a temporary folder, as a user would run it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import subprocess
import sys
from collections import Counter, defaultdict
from importlib import resources
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq
import pytest
from PIL import Image

from moral_bench import dataset, detections, render, spec, truth
from moral_bench.builders import build, card, extract, folder, select, stage2, stage2_select, worker
from moral_bench.builders.select import SPLITS
from moral_bench.builders.teachers import rejection
from moral_bench.builders.verify import verify_folder
from moral_bench.cli import main
from moral_bench.errors import BadInput
from tests.fake_openai import FakeOpenAI, Reply

ALL = 1000  # more than the synthetic source holds: every keyframe is kept, all three splits have rows
SOME = 5  # fewer: the scoring pass and top-K selection run


@pytest.fixture(scope="session")
def built(synth_root, tmp_path_factory):
    """(folder, BuildReport): every keyframe of the source built into a folder named `moral-bench`."""
    dataroot, version = synth_root
    out = tmp_path_factory.mktemp("build1") / "moral-bench"
    report = build.build_dataset(dataroot, version, out, frames=ALL, workers=1, seed=3, progress=False)
    return out, report


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def test_folder_layout_and_manifest(built, synth_root):
    root, report = built
    _, version = synth_root
    files = _files(root)
    assert not [n for n in files if n.endswith(".py")]
    assert not [p for p in root.parent.iterdir() if p.name.startswith(".")]  # no staging/spill left
    manifest = _manifest(root)
    assert set(files) == {*manifest["files"], "manifest.json"}
    for name, entry in manifest["files"].items():
        assert entry == {"sha256": hashlib.sha256(files[name]).hexdigest(), "bytes": len(files[name])}
    assert manifest["dataset_version"] == spec.DATASET_VERSION == "1.2.0" and manifest["package_version"]
    assert manifest["source_version"] == version
    assert manifest["source"] == ("synth" if version == "v1.0-synth" else "nuscenes")
    assert (manifest["renderer_version"], manifest["schema_version"]) == (
        spec.RENDERER_VERSION,
        spec.SCHEMA_VERSION,
    )
    assert (manifest["spec_version"], manifest["rubric_version"]) == (spec.SPEC_VERSION, spec.RUBRIC_VERSION)
    assert manifest["seed"] == 3 and manifest["teacher"] == {"name": "template", "options": {"seed": 3}}
    n_frames = sum(len(v) for v in manifest["splits"].values())
    assert (
        n_frames == manifest["candidates"] == sum(report.frames.values()) == len(extract_tokens(synth_root))
    )
    assert all(manifest["splits"][s] for s in SPLITS)  # 3 scenes, one of them val: three splits
    for config in folder.CONFIGS:
        for split in SPLITS:
            shards = sorted((root / config).glob(f"{split}-*.parquet"))
            n = sum(pq.ParquetFile(s).metadata.num_rows for s in shards)
            assert manifest["rows"][config][split] == n == report.rows[config][split]
            assert [s.name for s in shards] == [
                f"{split}-{i:05d}-of-{len(shards):05d}.parquet" for i in range(len(shards))
            ]
    rejection = json.loads((root / "rejection_report.json").read_text())
    assert manifest["rejections"]["rejected"] == rejection["rejected"] == report.rejected
    assert rejection["accepted"] == sum(manifest["rows"]["stage2"].values())


def test_frames_scenes_splits_and_bev_hashes(built):
    root, _ = built
    manifest = _manifest(root)
    ds = dataset.open_dataset(root)
    seen_scenes: dict[str, str] = {}
    for split in SPLITS:
        if not manifest["rows"]["frames"][split]:
            continue
        rows = list(ds.rows("frames", split, ["frame_id", "sample_token", "scene", "split", "bev"]))
        assert [r["sample_token"] for r in rows] == manifest["splits"][split]
        assert [r["frame_id"] for r in rows] == manifest["frame_ids"][split]
        for r in rows:
            assert r["split"] == split == manifest["scenes"][r["scene"]]
            assert seen_scenes.setdefault(r["scene"], split) == split  # no scene in two splits
            assert hashlib.sha256(r["bev"]["bytes"]).hexdigest() == manifest["bev_sha256"][r["frame_id"]]
            assert r["bev"]["path"] is None
        for config in ("stage1", "stage2"):
            if manifest["rows"][config][split]:
                scenes = {r["scene"] for r in ds.rows(config, split, ["scene"])}
                assert scenes <= {r["scene"] for r in rows}
    # source val scenes are test, source train scenes are train/validation
    assert set(manifest["scenes"].values()) <= set(SPLITS)


def _decoded_rows(root: Path, config: str):
    ds = dataset.open_dataset(root)
    for split in SPLITS:
        if _manifest(root)["rows"][config][split]:
            columns = [c for c in folder.FEATURES[config] if c not in folder.IMAGE_COLUMNS[config]]
            yield from ds.rows(config, split, columns)


@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_every_record_validates_against_its_schema_and_ids_are_unique(built, config):
    root, _ = built
    name = {"stage1": "stage1_record.schema.json", "stage2": "stage2_record.schema.json"}[config]
    schema = json.loads(resources.files("moral_bench.schemas").joinpath(name).read_text())
    validator = jsonschema.Draft202012Validator(schema)
    rows = list(_decoded_rows(root, config))
    assert rows
    for row in rows:
        errors = sorted(validator.iter_errors(row), key=lambda e: list(e.path))
        assert not errors, f"{row['id']}: {errors[0].message}"
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids))
    assert sorted(ids) == sorted(set(ids))


def test_stage2_rows_are_the_stratified_accepted_questions(built):
    root, _ = built
    rows = list(_decoded_rows(root, "stage2"))
    assert {r["teacher"] for r in rows} == {"template"}
    rejection = json.loads((root / "rejection_report.json").read_text())
    assert rejection["total"] == rejection["accepted"] + rejection["rejected"]
    assert len(rows) == rejection["accepted"]
    assert {r["question_type"] for r in rows} <= set(spec.QUESTION_TYPES)
    assert all(r["target"].startswith("<think>") for r in rows)
    assert stage2_select.STRATIFIED_TYPES == ("decision", "counterfactual")


_LOAD_SCRIPT = r"""
import json, sys
from datasets import load_dataset
folder = sys.argv[1]
out = {}
default = load_dataset(folder)
out["default_splits"] = sorted(default)
out["default_columns"] = default[sorted(default)[0]].column_names
test = load_dataset(folder, "stage2", split="test")
img, cam = test[0]["bev"], test[0]["cam_front"]
out["stage2_test"] = {"rows": len(test), "bev": [img.size[0], img.size[1], img.mode], "cam_mode": cam.mode,
                      "qt": test.features["question_type"].names, "first_qt": test[0]["question_type"]}
s1 = default[sorted(default)[0]]
out["stage1_bev"] = [s1[0]["bev"].size[0], s1[0]["bev"].size[1], s1[0]["bev"].mode]
out["record_types"] = s1.features["record_type"].names
frames = load_dataset(folder, "frames")
f = frames[sorted(frames)[0]][0]
out["frames"] = {"splits": {k: len(v) for k, v in frames.items()}, "cam": f["CAM_FRONT"].mode,
                 "physics": sorted(f["physics"]), "detections": len(f["detections"])}
by_name = load_dataset("moral-bench", "stage1")
out["by_name"] = {k: len(v) for k, v in by_name.items()}
print(json.dumps(out))
"""


def test_load_dataset_offline_and_by_folder_name(built, tmp_path):
    root, _ = built
    env = dict(
        os.environ,
        HF_HUB_OFFLINE="1",
        HF_DATASETS_OFFLINE="1",
        HF_HOME=str(tmp_path / "hf"),
        HF_DATASETS_CACHE=str(tmp_path / "hf" / "datasets"),
    )
    proc = subprocess.run(
        [sys.executable, "-c", _LOAD_SCRIPT, str(root)],
        cwd=root.parent,  # the folder is ./moral-bench here, so load_dataset("moral-bench") finds it
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    manifest = _manifest(root)
    rows = manifest["rows"]
    assert out["default_splits"] == sorted(s for s in SPLITS if rows["stage1"][s])
    assert out["default_columns"] == list(folder.STAGE1_FEATURES)
    assert out["stage2_test"]["rows"] == rows["stage2"]["test"]
    assert out["stage2_test"]["bev"] == [896, 896, "RGB"] and out["stage1_bev"] == [896, 896, "RGB"]
    assert out["stage2_test"]["cam_mode"] == "RGB"
    assert out["stage2_test"]["qt"] == list(spec.QUESTION_TYPES)
    assert out["record_types"] == ["scan", "verify", "compare"]
    assert out["frames"]["splits"] == {s: n for s, n in rows["frames"].items() if n}
    assert out["frames"]["cam"] == "RGB"
    assert out["frames"]["physics"] == sorted(folder.FRAMES_FEATURES["physics"])
    assert out["by_name"] == {s: n for s, n in rows["stage1"].items() if n}


def extract_tokens(synth_root) -> list[str]:
    return extract.open_source(*synth_root).sample_tokens()


def test_selection_and_two_workers_are_byte_identical(synth_root, tmp_path):
    """Top-K selection; --workers 1 and 2 (and so reruns) give the same bytes."""
    dataroot, version = synth_root
    one, two = tmp_path / "w1", tmp_path / "w2"
    build.build_dataset(dataroot, version, one, frames=SOME, workers=1, progress=False)
    build.build_dataset(dataroot, version, two, frames=SOME, workers=2, progress=False)
    assert _files(one) == _files(two)
    # the kept keyframes are the top SOME by the SPEC section 5 score, ties by sample token
    source = extract.open_source(dataroot, version)
    scores = {f.sample_token: select.quality_score(f, len(render.drawn_wedges(f))) for f in source.frames()}
    top = sorted(scores, key=lambda t: (-scores[t], t))[:SOME]
    manifest = _manifest(one)
    assert sorted(t for split in manifest["splits"].values() for t in split) == sorted(top)
    assert manifest["candidates"] == len(scores) > SOME


def test_existing_out_is_refused_then_overwritten_via_cli(synth_root, tmp_path, capsys):
    dataroot, version = synth_root
    out = tmp_path / "ds"
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--out", str(out), "--frames", "2"]
    assert main([*args, "--quiet"]) == 0
    capsys.readouterr()
    assert main([*args, "--quiet"]) == 2
    assert f"{out} already exists; choose another --out or pass --overwrite" in capsys.readouterr().err
    # --overwrite replaces a dataset folder whole, but never a file its manifest does not list
    (out / "old.txt").write_text("old")
    assert main([*args, "--quiet", "--overwrite"]) == 2
    assert "holds 1 file(s) its manifest.json does not list (old.txt)" in capsys.readouterr().err
    assert (out / "old.txt").read_text() == "old"
    (out / "old.txt").unlink()
    assert main([*args, "--quiet", "--overwrite", "--dataset-version", "2.0.0-rc.1"]) == 0
    assert f"built {out} (dataset 2.0.0-rc.1): 2 of " in capsys.readouterr().out
    assert verify_folder(out).ok and _manifest(out)["dataset_version"] == "2.0.0-rc.1"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_failed_build_leaves_nothing_behind(synth_root, tmp_path, monkeypatch):
    dataroot, version = synth_root

    def boom(*args, **kwargs):
        raise RuntimeError("stage-2 failure")

    monkeypatch.setattr(stage2, "stage2_questions", boom)
    with pytest.raises(RuntimeError, match="stage-2 failure"):
        build.build_dataset(dataroot, version, tmp_path / "out", frames=2, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--dataset-version", "1.0"], "--dataset-version must be a semantic version"),
        (["--teacher", "openai"], "--teacher openai needs --teacher-url and --teacher-model"),
        (["--teacher-model", "m"], "--teacher-url/--teacher-model apply only to --teacher openai"),
        (["--eval-per-type", "0"], "--eval-per-type must be a positive number of records per question type"),
        (
            ["--action-mix", "skewed"],
            "Invalid value for '--action-mix': 'skewed' is not one of 'paper', 'even'",
        ),
    ],
)
def test_build_cli_bad_options_exit_2(synth_root, tmp_path, capsys, extra, message):
    dataroot, version = synth_root
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--out", str(tmp_path / "o"), *extra]
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_verify_and_publish_dry_run_on_the_built_folder(built, tmp_path, capsys):
    root, _ = built
    assert main(["verify", str(root)]) == 0
    assert main(["publish", str(root), "--repo", "org/moral-bench", "--dry-run"]) == 0
    out = capsys.readouterr().out
    n_files = len(_manifest(root)["files"]) + 1
    assert f"dry run: {n_files + 2} operations for org/moral-bench (nothing sent)" in out
    assert out.count("upload       ") == n_files and "create_tag   v1.2.0" in out
    # a changed byte in a copy is caught
    copy = tmp_path / "copy"
    for name, data in _files(root).items():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_bytes(data)
    shard = next((copy / "stage1").glob("*.parquet"))
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert main(["verify", str(copy)]) == 2
    assert f"changed: stage1/{shard.name}" in capsys.readouterr().err


def test_bev_images_decode_as_896_rgb(built):
    root, _ = built
    ds = dataset.open_dataset(root)
    split = next(s for s in SPLITS if _manifest(root)["rows"]["frames"][s])
    row = next(ds.rows("frames", split, ["bev"]))
    image = Image.open(io.BytesIO(row["bev"]["bytes"]))
    assert (image.size, image.mode, image.format) == ((896, 896), "RGB", "PNG")


def test_bad_frames_is_bad_input(synth_root, tmp_path):
    dataroot, version = synth_root
    with pytest.raises(BadInput, match="--frames must be a positive number"):
        build.build_dataset(dataroot, version, tmp_path / "o", frames=0)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"frames": 0}, "--frames must be a positive number of keyframes, got 0"),
        ({"frames": True}, "--frames must be a positive number of keyframes, got True"),
        ({"workers": -1}, "--workers must be a positive number of processes, got -1"),
        ({"seed": "3"}, "--seed must be an integer, got '3'"),
        ({"dataset_version": "1.0"}, "--dataset-version must be a semantic version"),
        ({"eval_per_type": 0}, "--eval-per-type must be a positive number of records per question type"),
        ({"action_mix": "skewed"}, "--action-mix must be one of paper, even, got 'skewed'"),
        ({"action_mix": None}, "--action-mix must be one of paper, even, got None"),
        ({"engine": "spark"}, "--engine must be one of local, ray, got 'spark'"),
        ({"ray_address": "auto"}, "--ray-address applies only to --engine ray"),
        (
            {"variant_names": "no_lidr"},
            "--variants: unknown variant 'no_lidr' \\(did you mean 'no_lidar'\\?\\)",
        ),
        ({"teacher_options": ["model"]}, "teacher options must be a mapping"),
    ],
)
def test_build_config_refuses_each_bad_option_naming_its_flag(options, message):
    with pytest.raises(BadInput, match=message):
        build.BuildConfig(**options)


def test_build_config_is_frozen_and_normalised(synth_root, tmp_path):
    options = {"model": "m"}
    config = build.BuildConfig(teacher_options=options, variant_names="lidar_8beam,no_lidar")
    options["model"] = "changed"  # the config holds its own copy
    # registry order, whatever order the flag named them in
    assert (config.teacher_options, config.variant_names) == ({"model": "m"}, ("no_lidar", "lidar_8beam"))
    assert build.BuildConfig(variant_names=None).variant_names == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.frames = 3
    dataroot, version = synth_root
    # the keyword convenience builds the same config (one validation path); both at once is refused
    with pytest.raises(BadInput, match="--frames must be a positive number"):
        build.build_dataset(dataroot, version, tmp_path / "o", frames=-2)
    with pytest.raises(TypeError, match=r"either config or keyword options, not both \(frames\)"):
        build.build_dataset(dataroot, version, tmp_path / "o", config=build.BuildConfig(), frames=2)
    assert not (tmp_path / "o").exists()


def test_openai_teacher_build_drops_rejected_answers(synth_root, tmp_path):
    """The openai teacher through a real local HTTP server: every question is sent with its BEV
    (PNG) and CAM_FRONT (JPEG); answers failing the rejection criteria are dropped and counted."""
    dataroot, version = synth_root
    answer = (
        "<think>[CONDITIONS] Dry road. [OBSERVE_BEV] Nothing is close ahead. [PHYSICS_WORK] No object "
        "closes in. [SECOND_CHECK] Rechecked. [UNCERTAINTY] Radar is sparse.</think><answer>ACTION: MAINTAIN</answer>"
    )
    with FakeOpenAI(lambda request, index: Reply(content=answer)) as server:
        report = build.build_dataset(
            dataroot,
            version,
            tmp_path / "ds",
            frames=2,
            teacher="openai",
            teacher_options={"base_url": server.base_url, "model": "fake-model", "api_key": "sk-secret"},
            progress=False,
        )
        requests = list(server.requests)
    root = tmp_path / "ds"
    rejection = json.loads((root / "rejection_report.json").read_text())
    assert len(requests) == rejection["total"] > 0
    for request in requests:
        urls = [
            part["image_url"]["url"][:22]
            for message in request["messages"]
            if isinstance(message["content"], list)
            for part in message["content"]
            if part.get("type") == "image_url"
        ]
        assert urls == ["data:image/png;base64,", "data:image/jpeg;base64"]
    rows = list(_decoded_rows(root, "stage2")) if sum(report.rows["stage2"].values()) else []
    assert len(rows) == rejection["accepted"] == sum(report.rows["stage2"].values())
    assert rejection["rejected"] == report.rejected > 0  # e.g. every approach_rate answer lacks its lines
    assert all(r["target"] == answer for r in rows)
    manifest = _manifest(root)
    assert manifest["teacher"] == {
        "name": "openai",
        "options": {"base_url": server.base_url, "model": "fake-model"},  # no api_key, no progress flag
        # which endpoint served how many (the manifest says where the teacher ran): the one server, every request, no failure
        "endpoints": {server.base_url: {"requests": len(requests), "served": len(requests), "failures": 0}},
    }
    assert "sk-secret" not in (root / "manifest.json").read_text() + (root / "README.md").read_text()
    assert verify_folder(root).ok


def test_question_keys_stratify_like_full_questions(synth_root):
    """The main process stratifies QuestionKeys, not full Questions: same choice, by contract."""
    source = extract.open_source(*synth_root)
    questions = []
    for frame in source.frames():
        wedges = render.drawn_wedges(frame)
        zones = truth.zone_truth(frame, wedges)
        dets = detections.detections(frame)
        fid = select.frame_id(*source.frame_index(frame.sample_token))
        questions.extend(stage2.stage2_questions(frame, fid, zones, dets, 3))
    keys = [worker.question_key(q) for q in questions]
    for seed in (0, 3):
        full = [q.id for q in stage2_select.stratify(questions, seed)]
        assert [k.id for k in stage2_select.stratify(keys, seed)] == full
        assert len(full) < len(questions)  # the synthetic source does get stratified
        balanced = [q.id for q in stage2_select.balance(questions, 5, seed)]
        assert [k.id for k in stage2_select.balance(keys, 5, seed)] == balanced
        assert len(balanced) == 8 * 5  # 24 frames: every type reaches n = 5
    full_report, key_report = rejection.RejectionReport(), rejection.RejectionReport()
    for q, k in zip(questions[:30], keys[:30], strict=True):
        full_report.add(q, ["empty"] if q.question_type == "decision" else [])
        key_report.add(k, ["empty"] if k.question_type == "decision" else [])
    assert key_report.as_dict() == full_report.as_dict()


def _stage2_rows(root: Path, split: str) -> list[dict]:
    columns = ["id", "frame_id", "question_type", "truth_action"]
    return list(dataset.open_dataset(root).rows("stage2", split, columns))


def _summary(rows: list[dict]) -> tuple[dict, dict, dict]:
    """(records per type, distinct frames per type, Q5/Q8 truth-action counts) of stage2 rows."""
    records, frames, actions = Counter(), defaultdict(set), defaultdict(Counter)
    for r in rows:
        records[r["question_type"]] += 1
        frames[r["question_type"]].add(r["frame_id"])
        if r["question_type"] in stage2_select.STRATIFIED_TYPES:
            actions[r["question_type"]][r["truth_action"]] += 1
    return dict(records), {qt: len(f) for qt, f in frames.items()}, actions


def test_evaluation_splits_hold_n_records_per_type(built):
    """The default n = min(288, frames of the split): 8 keyframes per evaluation split here, so
    8 records of every type, each from a different keyframe; train keeps several per frame."""
    root, _ = built
    manifest = _manifest(root)
    assert manifest["eval_per_type"]["requested"] is None
    assert manifest["action_mix"] == "paper"  # the default (SPEC section 7, v1.2)
    card_text = (root / "README.md").read_text()
    assert "n = min(288, keyframes of the split)" in card_text
    assert "Decision records follow the `paper` action mix (`--action-mix paper`, the default)" in card_text
    assert "--seed 3 --action-mix paper\n```" in card_text
    for split in stage2_select.EVAL_SPLITS:
        frames = len(manifest["splits"][split])
        assert frames == 8  # a synth scene has 8 keyframes
        records, distinct, actions = _summary(_stage2_rows(root, split))
        assert records == {qt: 8 for qt in spec.QUESTION_TYPES}
        assert distinct == {qt: 8 for qt in spec.QUESTION_TYPES}
        entry = manifest["eval_per_type"][split]
        assert (entry["n"], entry["frames"], entry["frames_used"]) == (8, 8, 8)
        assert entry["records"] == records
        assert entry["action_mix"] == "paper"
        # n = 8 under the paper mix: EB floor(8 x 161 / 288 + 0.5) = floor(4.97) = 4, 4 left: 2, 1, 1;
        # counterfactual always even: 2 each
        assert entry["target_actions"] == {
            "decision": {"MAINTAIN": 2, "MONITOR": 1, "BRAKE": 1, "EMERGENCY_BRAKE": 4},
            "counterfactual": dict.fromkeys(spec.ACTIONS, 2),
        }
        for qt in stage2_select.STRATIFIED_TYPES:
            assert entry["actions"][qt] == {a: actions[qt][a] for a in spec.ACTIONS}
            target = entry["target_actions"][qt]
            # 8 of 8 records chosen (template answers are never rejected): what the target lacks
            assert entry["shortfall"][qt] == sum(max(0, target[a] - actions[qt][a]) for a in spec.ACTIONS)
            counts = " | ".join(
                str(actions[qt][a]) if actions[qt][a] == target[a] else f"{actions[qt][a]} ({target[a]})"
                for a in spec.ACTIONS
            )
            mix = "paper" if qt == "decision" else "even"
            assert f"| {split} | `{qt}` | {mix} | {counts} | {entry['shortfall'][qt]} |" in card_text
        assert f"| {split} | 8 | 8 | 8 | " + " | ".join(["8"] * 8) + " |" in card_text
    train_records, train_distinct, _ = _summary(_stage2_rows(root, "train"))
    assert train_records["counterfactual"] > train_distinct["counterfactual"]


def test_eval_per_type_beyond_the_split_keeps_what_exists_and_says_so(synth_root, tmp_path):
    """--eval-per-type 10 over 8-keyframe evaluation splits: one decision per keyframe caps Q5
    at 8, Q8 (up to 4 per keyframe) reaches 10 by reusing keyframes only after all 8 are used;
    the manifest and the card state what was built. Two workers give the same bytes."""
    dataroot, version = synth_root
    one, two = tmp_path / "e1", tmp_path / "e2"
    build.build_dataset(dataroot, version, one, frames=ALL, eval_per_type=10, seed=3, progress=False)
    build.build_dataset(
        dataroot, version, two, frames=ALL, eval_per_type=10, seed=3, workers=2, progress=False
    )
    assert _files(one) == _files(two)
    manifest = _manifest(one)
    assert manifest["eval_per_type"]["requested"] == 10
    card_text = (one / "README.md").read_text()
    assert (
        "n = 10 (`--eval-per-type 10`)" in card_text
        and "--eval-per-type 10 --action-mix paper\n```" in card_text
    )
    for split in stage2_select.EVAL_SPLITS:
        rows = _stage2_rows(one, split)
        records, distinct, _ = _summary(rows)
        assert records["decision"] == distinct["decision"] == 8
        assert records["counterfactual"] == 10 and distinct["counterfactual"] == 8
        per_frame = Counter(r["frame_id"] for r in rows if r["question_type"] == "counterfactual")
        assert sorted(per_frame.values()) == [1] * 6 + [2] * 2  # repeats spread over frames
        entry = manifest["eval_per_type"][split]
        assert entry["n"] == 10 and entry["records"] == records
        for qt in ("zone_grounding", "threat_ranking", "blind_spots", "uncertainty", "safety_ethics"):
            assert records[qt] == distinct[qt] == 8, qt  # one such question per keyframe: all of them
        assert (records["approach_rate"], distinct["approach_rate"]) == (10, 8)  # up to 2 per keyframe
        short = ", ".join(f"`{qt}` 8" for qt in spec.QUESTION_TYPES if records[qt] == 8)
        assert f"- {split} (n = 10): {short}\n" in card_text
        assert entry["chosen"] == records  # the template teacher's answers are never rejected


def test_action_mix_paper_and_even_builds(synth_root, tmp_path, capsys):
    """--eval-per-type 4 on the 8-keyframe evaluation splits (decision truth: validation MAINTAIN 2,
    MONITOR 2, BRAKE 4, EB 0; test 2, 1, 3, 2). paper, n = 4: EB floor(4 x 161 / 288 + 0.5) = 2 and
    MAINTAIN 1, MONITOR 1, BRAKE 0. even: 1 each. The manifest and card state mix, target and shortfall."""
    dataroot, version = synth_root
    paper, even = tmp_path / "paper", tmp_path / "even"
    build.build_dataset(dataroot, version, paper, frames=ALL, eval_per_type=4, seed=0, progress=False)
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--frames", str(ALL), "--quiet"]
    assert main([*args, "--out", str(even), "--eval-per-type", "4", "--action-mix", "even"]) == 0
    capsys.readouterr()
    p, e = _manifest(paper), _manifest(even)
    assert (p["action_mix"], e["action_mix"]) == ("paper", "even")
    dataset.open_dataset(paper), dataset.open_dataset(even)  # both manifests pass the schema
    paper_target = {"MAINTAIN": 1, "MONITOR": 1, "BRAKE": 0, "EMERGENCY_BRAKE": 2}
    even_target = dict.fromkeys(spec.ACTIONS, 1)
    # test: every target can be met
    assert p["eval_per_type"]["test"]["actions"]["decision"] == paper_target
    assert e["eval_per_type"]["test"]["actions"]["decision"] == even_target
    for m, target in ((p, paper_target), (e, even_target)):
        entry = m["eval_per_type"]["test"]
        assert entry["target_actions"]["decision"] == target and entry["shortfall"]["decision"] == 0
        assert entry["action_mix"] == m["action_mix"]
    # validation has no EB: paper's 2 are short. Picks (picks - target least; ties fewest open, then
    # the more severe): MONITOR, MAINTAIN (targets met), then MONITOR and MAINTAIN again (1 open
    # each, fewer than BRAKE's 4): MAINTAIN 2, MONITOR 2
    entry = p["eval_per_type"]["validation"]
    assert entry["actions"]["decision"] == {"MAINTAIN": 2, "MONITOR": 2, "BRAKE": 0, "EMERGENCY_BRAKE": 0}
    assert entry["shortfall"]["decision"] == 2
    # even: 1 each of MAINTAIN, MONITOR, BRAKE, and the EB one short goes to the action with the
    # fewest frames (MAINTAIN and MONITOR, 2 each: MONITOR, the more severe)
    entry = e["eval_per_type"]["validation"]
    assert entry["actions"]["decision"] == {"MAINTAIN": 1, "MONITOR": 2, "BRAKE": 1, "EMERGENCY_BRAKE": 0}
    assert entry["target_actions"]["decision"] == even_target and entry["shortfall"]["decision"] == 1
    p_card, e_card = (paper / "README.md").read_text(), (even / "README.md").read_text()
    assert "| validation | `decision` | paper | 2 (1) | 2 (1) | 0 | 0 (2) | 2 |" in p_card
    assert "| validation | `decision` | even | 1 | 2 (1) | 1 | 0 (1) | 1 |" in e_card
    assert "- validation `decision`: 2 records of the target could not be supplied" in p_card
    assert "- validation `decision`: 1 record of the target could not be supplied at its action" in e_card
    assert "--eval-per-type 4 --action-mix even\n```" in e_card


def test_bad_eval_per_type_is_bad_input(synth_root, tmp_path):
    dataroot, version = synth_root
    for value in (0, -2, 1.5, True):
        with pytest.raises(BadInput, match="--eval-per-type must be a positive number"):
            build.build_dataset(dataroot, version, tmp_path / "o", eval_per_type=value)
    assert not (tmp_path / "o").exists()


def test_card_states_eval_shortfalls_and_rejections():
    """The card's evaluation section from hand-made summaries: n, the counts, the action mix,
    and each type below n with the answers the teacher's checks rejected."""
    records = {qt: 4 for qt in spec.QUESTION_TYPES} | {"threat_ranking": 2, "decision": 3}
    chosen = dict(records, decision=4)  # one decision answer rejected; threat_ranking: only 2 exist
    mix = {
        qt: {"MAINTAIN": 1, "MONITOR": 1, "BRAKE": 1, "EMERGENCY_BRAKE": 1}
        for qt in stage2_select.STRATIFIED_TYPES
    }
    mix["decision"]["EMERGENCY_BRAKE"] = 0
    target = {qt: dict.fromkeys(spec.ACTIONS, 1) for qt in stage2_select.STRATIFIED_TYPES}
    target["decision"] = {"MAINTAIN": 1, "MONITOR": 0, "BRAKE": 0, "EMERGENCY_BRAKE": 3}
    summary = stage2_select.EvalSplitSummary(
        n=4, frames=4, frames_used=4, records=records, actions=mix, chosen=chosen, action_mix="paper",
        target_actions=target, shortfall={"decision": 3, "counterfactual": 0},
    )  # fmt: skip
    facts = card.CardFacts(
        **{
            f.name: None
            for f in dataclasses.fields(card.CardFacts)
            if f.name not in ("eval_per_type", "eval_set", "action_mix")
        },
        eval_per_type=None,
        eval_set={"test": summary},
    )
    text = card.eval_set_section(facts)
    assert "n = min(288, keyframes of the split)." in text
    assert "| test | 4 | 4 | 4 | 4 | 4 | 2 | 4 | 3 | 4 | 4 | 4 |" in text
    # achieved (target where it differs) and the shortfall the summary records
    assert (
        "| split | question type | mix | MAINTAIN | MONITOR | BRAKE | EMERGENCY_BRAKE | shortfall |" in text
    )
    assert (
        "| test | `decision` | paper | 1 | 1 (0) | 1 (0) | 0 (3) | 3 |" in text
        and "| test | `counterfactual` | even | 1 | 1 | 1 | 1 | 0 |" in text
    )
    assert (
        "- test `decision`: 3 records of the target could not be supplied at their action (too few "
        "keyframes of EMERGENCY_BRAKE); the other actions filled the shortfall where the split had more"
    ) in text
    assert "Decision records follow the `paper` action mix" in text
    even = card.eval_set_section(dataclasses.replace(facts, action_mix="even"))
    assert "Decision records follow the `even` action mix (`--action-mix even`, as in v1.1)" in even
    assert text.endswith("- test (n = 4): `threat_ranking` 2, `decision` 3 (1 rejected)")
    assert "validation" not in text.split("several records per keyframe.")[1]
    empty = card.eval_set_section(dataclasses.replace(facts, eval_set={}, eval_per_type=6))
    assert "n = 6 (`--eval-per-type 6`)" in empty and empty.endswith(
        "This build has no validation or test keyframes."
    )
