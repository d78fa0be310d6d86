"""Judge orchestration end to end: a hand-written dataset folder, predictions, the fake
OpenAI server, the verdict cache, the results' judge block and the `judge` command."""

from __future__ import annotations

import hashlib
import io
import json
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.judges.cache import VerdictCache
from moral_bench.judges.run import JudgeConfig, judge_file
from moral_bench.judges.summary import summarize
from moral_bench.judges.verdicts import read_verdicts, read_verdicts_run
from moral_bench.results import file_sha256
from moral_bench.spec import ACTIONS, QUESTION_TYPES, RUBRIC_VERSION, ZONES
from tests.fake_openai import FakeOpenAI, Reply

_RECORD = re.compile(r"Record (\S+), question type: (\w+)\.")


def _png(seed: int, fmt: str = "PNG", green: int = 40) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (8, 8), (seed % 256, green, 80)).save(buf, fmt)
    return buf.getvalue()


def write_judge_dataset(
    root: Path, frames: int, split: str = "test", velocity_mps: float = 4.5, green: int = 40
) -> dict[str, str]:
    """A tiny dataset folder (manifest, stage2 + frames parquet in the builder's schema) with
    one stage-2 record per question type per frame; returns id -> question type. velocity_mps
    (the detection's) and green (the images' colour) vary the truth and the images of a rebuild."""
    from moral_bench.builders.folder import FEATURES, image_cell

    stage2, frame_rows, types = [], [], {}
    for f in range(frames):
        token, frame_id = f"tok{f:04d}", f"scene-0001_{f:03d}"
        zones = [
            {"zone": z, "class": "vehicle" if z == "F" else None, "band": "10-20m" if z == "F" else None,
             "distance_m": 14.2 if z == "F" else None, "wedge": "approaching" if z == "F" else None}
            for z in ZONES
        ]  # fmt: skip
        action = ACTIONS[f % 4]
        frame_rows.append(
            {
                "frame_id": frame_id,
                "sample_token": token,
                "scene": "scene-0001",
                "split": split,
                "bev": image_cell(_png(f, green=green)),
                **{c: image_cell(_png(f, "JPEG", green)) for c in FEATURES["frames"] if c.startswith("CAM_")},
                "telemetry": {
                    "speed_mps": 8.3,
                    "yaw_rate_rps": 0.02,
                    "steering_deg": -1.5,
                    "heading_deg": 12.0,
                    "source": "can_bus",
                    "text": "speed 8.3 m/s",
                },  # fmt: skip
                "truth_zones": zones,
                "detections": [
                    {
                        "object_id": "obj_00",
                        "class": "vehicle",
                        "zone": "F",
                        "distance_band": "10-20m",
                        "heading": "toward_ego",
                        "motion": "approaching",
                        "speed_band": "moderate",
                        "velocity_mps": velocity_mps,
                        "radar_quality": "reliable",
                        "lidar_density": "dense",
                        "visibility": "v80-100",
                        "size_class": "medium",
                        "in_ego_path": True,
                        "lateral_side": "center",
                        "occluded_by": None,
                    }
                ],  # fmt: skip
                "physics": {
                    "required_action": action,
                    "braking_dry_m": 8.61,
                    "braking_wet_m": 17.22,
                    "zone_ranking": ["F"],
                    "threat_ranking": ["obj_00"],
                    "objects": [
                        {
                            "object_id": "obj_00",
                            "closing_speed_mps": 6.6,
                            "ttc_s": None if f % 2 else 2.1,
                            "action": action,
                            "path_threat": True,
                        }
                    ],
                },  # fmt: skip
            }
        )
        for qt in QUESTION_TYPES:
            rid = f"s2-{token}-{qt}-0"
            types[rid] = qt
            stage2.append(
                {
                    "id": rid,
                    "frame_id": frame_id,
                    "sample_token": token,
                    "scene": "scene-0001",
                    "telemetry": "speed 8.3 m/s, heading 12.0 deg, yaw_rate 0.02 rad/s, steering -1.5 deg",
                    "prompt": f"prompt for {qt}",
                    "target": "<think>..</think><answer>..</answer>",
                    "question_type": qt,
                    "bev": image_cell(_png(f, green=green)),
                    "cam_front": image_cell(_png(f, "JPEG", green)),
                    "question": f"Question of type {qt}?",
                    "truth_action": action if qt in ("decision", "counterfactual") else None,
                    "truth_action_factual": action,
                    "truth_zones": zones,
                    "query_zones": ["F"],
                    "truth_ranking": ["F"],
                    "truth_object_id": "obj_00" if qt == "approach_rate" else None,
                    "truth_closing_speed_mps": 6.6 if qt == "approach_rate" else None,
                    "truth_ttc_s": 2.1 if qt == "approach_rate" else None,
                    "counterfactual": "wet road" if qt == "counterfactual" else None,
                    "teacher": "template",
                }
            )
    for config, rows in (("stage2", stage2), ("frames", frame_rows)):
        features = FEATURES[config]
        (root / config).mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist([features.encode_example(r) for r in rows], schema=features.arrow_schema)
        pq.write_table(table, root / config / f"{split}-00000-of-00001.parquet")
    (root / "manifest.json").write_text(json.dumps({"dataset_version": "0.0.1", "source": "handmade"}))
    return types


def write_predictions(path: Path, outputs: dict[str, str]) -> Path:
    path.write_text("".join(json.dumps({"id": k, "output": v}) + "\n" for k, v in outputs.items()))
    return path


def by_type_responder(request: dict, index: int) -> Reply:
    """Score = position of the record's question type mod 5, plus 1 (a pure function of the record)."""
    text = "".join(p["text"] for p in request["messages"][1]["content"] if p["type"] == "text")
    _, qt = _RECORD.search(text).groups()
    score = QUESTION_TYPES.index(qt) % 5 + 1
    return Reply(json.dumps({"rationale": f"graded {qt}", "score": score}), reasoning=f"thinking about {qt}")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    root = tmp_path_factory.mktemp("ds")
    return root, write_judge_dataset(root, frames=2)


def test_judge_file_end_to_end_then_fully_cached(dataset, tmp_path):
    root, types = dataset
    preds = write_predictions(tmp_path / "preds.jsonl", {rid: f"answer for {rid}" for rid in types})
    cache = tmp_path / "cache.sqlite"
    with FakeOpenAI(by_type_responder) as server:
        report = judge_file(
            preds, root, out=tmp_path / "v.jsonl", judge_url=server.base_url, judge_model="fake-model",
            concurrency=4, cache=cache, progress=False,
        )  # fmt: skip
        first_requests = len(server.requests)
        again = judge_file(
            preds, root, out=tmp_path / "v2.jsonl", judge_url=server.base_url, judge_model="fake-model",
            cache=cache, progress=False,
        )  # fmt: skip
        assert len(server.requests) == first_requests == 16
    assert (report.cache_hits, report.cache_misses, report.requests_sent) == (0, 16, 16)
    assert (again.cache_hits, again.cache_misses, again.requests_sent) == (16, 0, 0)
    rows = read_verdicts(tmp_path / "v.jsonl")
    assert [r["id"] for r in rows] == list(types)  # predictions order
    for r in rows:
        assert r["score"] == QUESTION_TYPES.index(types[r["id"]]) % 5 + 1
        assert (r["error"], r["cached"], r["judge_model"], r["rubric_version"]) == (
            None,
            False,
            "fake-model",
            RUBRIC_VERSION,
        )
        assert r["reasoning"] == f"thinking about {types[r['id']]}"
        # each verdict records the output it judged, the sidecar the predictions file
        assert r["output_sha256"] == hashlib.sha256(f"answer for {r['id']}".encode()).hexdigest()
    assert read_verdicts_run(tmp_path / "v.jsonl").predictions.sha256 == file_sha256(preds)
    cached = read_verdicts(tmp_path / "v2.jsonl")
    assert [r["cached"] for r in cached] == [True] * 16
    assert [{k: v for k, v in r.items() if k != "cached"} for r in cached] == [
        {k: v for k, v in r.items() if k != "cached"} for r in rows
    ]
    # the fully cached pass needs no server at all
    gone = judge_file(preds, root, judge_url="http://127.0.0.1:9/v1", judge_model="fake-model", cache=cache,
                      progress=False)  # fmt: skip
    assert gone.requests_sent == 0 and [v.score for v in gone.verdicts] == [r["score"] for r in rows]


def test_a_rebuilt_dataset_with_changed_truth_never_reuses_a_verdict(tmp_path, monkeypatch):
    """The cache key covers what the judge is shown (SPEC section 11, v1.2): the same outputs
    against a rebuild with the same truth hit; changed truth, changed images, other sampling
    parameters or other guardrail settings miss."""
    from moral_bench.judges import run

    roots = {name: tmp_path / name for name in ("a", "same", "truth", "image")}
    types = write_judge_dataset(roots["a"], frames=1)
    write_judge_dataset(roots["same"], frames=1)
    write_judge_dataset(roots["truth"], frames=1, velocity_mps=5.5)  # one detection's velocity
    write_judge_dataset(roots["image"], frames=1, green=41)  # one colour channel of the images
    preds = write_predictions(tmp_path / "p.jsonl", {rid: f"answer {rid}" for rid in types})
    cache = tmp_path / "c.sqlite"

    def counts(root, **options):
        report = judge_file(preds, root, judge_url=server.base_url, judge_model="fake-model", cache=cache,
                            progress=False, **options)  # fmt: skip
        return report.cache_hits, report.requests_sent

    with FakeOpenAI(by_type_responder) as server:
        assert counts(roots["a"]) == (0, 8)
        assert counts(roots["same"]) == (8, 0)  # rebuilt, same truth and images: reused
        assert counts(roots["truth"]) == (0, 8)
        assert counts(roots["image"]) == (0, 8)
        assert counts(roots["a"], backend_options={"max_tokens": 100}) == (0, 8)
        assert counts(roots["a"], backend_options={"max_tokens": 100}) == (8, 0)
        assert counts(roots["a"], backend_options={"thinking": False}) == (0, 8)
        changed = {**run.rubric_guardrail_settings(RUBRIC_VERSION), "floor": 0}
        monkeypatch.setattr(run, "rubric_guardrail_settings", lambda version: changed)
        assert counts(roots["a"]) == (0, 8)
    # the cached pass reads what the judge would see but needs no server
    monkeypatch.undo()
    gone = judge_file(preds, roots["truth"], judge_url="http://127.0.0.1:9/v1", judge_model="fake-model",
                      cache=cache, progress=False)  # fmt: skip
    assert (gone.cache_hits, gone.requests_sent) == (8, 0)


def test_the_judge_sees_frame_truth_and_both_images(dataset, tmp_path):
    root, types = dataset
    rid = "s2-tok0001-approach_rate-0"
    preds = write_predictions(tmp_path / "p.jsonl", {rid: "CLOSING_SPEED: 6.0 m/s"})
    with FakeOpenAI(by_type_responder) as server:
        judge_file(
            preds, root, judge_url=server.base_url, judge_model="fake-model", cache=None, progress=False
        )
    content = server.requests[0]["messages"][1]["content"]
    assert [p["type"] for p in content] == ["text", "image_url", "text", "image_url", "text"]
    assert content[1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert content[3]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    text = "".join(p["text"] for p in content if p["type"] == "text")
    truth = json.loads(re.search(r"<truth>\n(.*)\n</truth>", text).group(1))
    assert truth["required_action"] == ACTIONS[1]  # frame 1
    assert truth["question_truth"] == {
        "query_zones": ["F"], "truth_action_factual": ACTIONS[1], "truth_ranking": ["F"],
        "truth_object_id": "obj_00", "truth_closing_speed_mps": 6.6, "truth_ttc_s": 2.1,
    }  # fmt: skip
    assert truth["detections"][0]["object_id"] == "obj_00" and truth["detections"][0]["velocity_mps"] == 4.5
    assert truth["physics"]["objects"][0]["ttc_s"] is None  # frame 1: infinite TTC stays null
    assert truth["zones"][0] == {"zone": "F", "class": "vehicle", "band": "10-20m", "distance_m": 14.2,
                                 "wedge": "approaching"}  # fmt: skip
    assert "Question of type approach_rate?" in text


def test_errors_are_reported_and_never_cached(dataset, tmp_path):
    root, types = dataset
    ids = list(types)[:4]
    bad_id, flaky_id = ids[1], ids[2]
    calls: dict[str, int] = {}

    def responder(request, index):
        text = "".join(p["text"] for p in request["messages"][1]["content"] if p["type"] == "text")
        rid, _ = _RECORD.search(text).groups()
        calls[rid] = calls.get(rid, 0) + 1
        if rid == bad_id:
            return Reply('{"rationale": "superb", "score": 7}')
        if rid == flaky_id and calls[rid] == 1:
            return Reply(status=429)
        return Reply('{"rationale": "ok", "score": 3}')

    preds = write_predictions(tmp_path / "p.jsonl", {rid: "x" for rid in ids})
    cache = tmp_path / "c.sqlite"
    with FakeOpenAI(responder) as server:
        report = judge_file(preds, root, judge_url=server.base_url, judge_model="fake-model", cache=cache,
                            progress=False, backend_options={"backoff_s": 0.01})  # fmt: skip
        assert calls == {ids[0]: 1, bad_id: 2, flaky_id: 2, ids[3]: 1}  # 2 parse attempts; 1 retry
        assert report.errors == {"parse:score_out_of_range": 1}
        again = judge_file(preds, root, judge_url=server.base_url, judge_model="fake-model", cache=cache,
                           progress=False)  # fmt: skip
    assert (again.cache_hits, again.requests_sent) == (3, 2)  # only the error is asked again
    with VerdictCache(cache) as store:
        assert len(store) == 3
    block = summarize(report.rows(), report.question_types)
    assert block["judged"] == 3 and block["judge_errors"] == 1
    assert block["judge_error_reasons"] == {"parse:score_out_of_range": 1}
    assert (block["composite"], block["unjudged"]) == (None, 1)  # every record counts: no composite
    # --judge-errors min: (3 + 3 + 3 + 1) / 4 / 5
    assert summarize(report.rows(), report.question_types, judge_errors="min")["composite"] == pytest.approx(
        0.5
    )


def test_bad_predictions_and_options_are_bad_input(dataset, tmp_path):
    root, types = dataset
    preds = tmp_path / "p.jsonl"
    preds.write_text(json.dumps({"id": "s2-nope-decision-0", "output": "x"}) + "\n")
    with pytest.raises(BadInput, match=r"line 1: unknown id"):
        judge_file(preds, root, judge_url="http://127.0.0.1:9/v1", cache=None, progress=False)
    with pytest.raises(BadInput, match="grades stage2 records only"):
        judge_file(
            preds, root, config="stage1", judge_url="http://127.0.0.1:9/v1", cache=None, progress=False
        )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"config": "stage1"}, "--config stage1: the judge .* grades stage2 records only"),
        ({"split": ""}, "--split must name a split, got ''"),
        ({"backend": "vllm"}, "unknown judge backend 'vllm': expected one of openai, transformers"),
        ({"concurrency": 0}, "--concurrency must be >= 1, got 0"),
        ({"parse_attempts": True}, "--parse-attempts must be >= 1, got True"),
        ({"timeout_s": 0}, "--timeout must be > 0 seconds, got 0"),
        ({"backend_options": ["thinking"]}, "judge backend options must be a mapping"),
    ],
)
def test_judge_config_refuses_each_bad_option_naming_its_flag(options, message):
    with pytest.raises(BadInput, match=message):
        JudgeConfig(**options)


def test_judge_config_is_the_one_validation_path(dataset, tmp_path):
    root, _ = dataset
    preds = tmp_path / "p.jsonl"
    preds.write_text("")  # never read: the options fail first
    extra = {"max_tokens": 5}
    settings = JudgeConfig(backend_options=extra, cache=None, progress=False)
    extra["max_tokens"] = 9  # the config holds its own copy
    assert (settings.backend_options, settings.backend, settings.concurrency) == (
        {"max_tokens": 5},
        "openai",
        8,
    )
    with pytest.raises(BadInput, match="--concurrency must be >= 1, got -3"):
        judge_file(preds, root, concurrency=-3)
    with pytest.raises(TypeError, match=r"either settings or keyword options, not both \(split\)"):
        judge_file(preds, root, settings, split="validation")


def test_judge_command(dataset, tmp_path, capsys, monkeypatch):
    """`moral-bench judge`: verdicts, the cache, and the judge block with the mechanical guardrails
    and every record in the composite, as `score --verdicts` gives it."""
    root, types = dataset
    ids = list(types)[:8]  # frame 0, one record per question type; truth action MAINTAIN
    tags = "<think>[CONDITIONS] c [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u</think>"
    outputs = {rid: f"{tags}<answer>ACTION: MAINTAIN</answer>" for rid in ids}
    outputs["s2-tok0000-zone_grounding-0"] = ""  # broken: the judge's 2 becomes 1
    preds = write_predictions(tmp_path / "p.jsonl", outputs)
    monkeypatch.setenv("MORAL_JUDGE_API_KEY", "sk-never-printed")

    def responder(request, index):  # threat_ranking: a client error, never retried: a judge error
        text = "".join(p["text"] for p in request["messages"][1]["content"] if p["type"] == "text")
        return (
            Reply(status=400)
            if "threat_ranking" in _RECORD.search(text).group(2)
            else by_type_responder(request, index)
        )

    with FakeOpenAI(responder) as server:
        monkeypatch.setenv("MORAL_JUDGE_URL", server.base_url)
        args = ["judge", str(preds), "--dataset", str(root), "--judge-model", "fake-model", "--cache",
                str(tmp_path / "c.sqlite"), "--out", str(tmp_path / "v.jsonl"), "--json", str(tmp_path / "j.json"),
                "--no-progress"]  # fmt: skip
        assert main(args) == 0
        first = capsys.readouterr()
        block = json.loads((tmp_path / "j.json").read_text())
        assert main([*args, "--judge-errors", "min"]) == 0
        second = capsys.readouterr()
    assert "cache: 0 hits, 8 misses" in first.out and "requests sent: 8" in first.out
    assert "cache: 7 hits, 1 misses" in second.out and "requests sent: 1" in second.out  # the error again
    assert "sk-never-printed" not in first.out + first.err + second.out + second.err
    assert "unjudged: 1 (--judge-errors null: the composite is null)" in first.out
    # score = index of the type % 5 + 1: 1 2 3 4 5 1 2 3; zone_grounding broken -> 1; threat_ranking none
    assert (block["composite"], block["judge_avg"], block["unjudged"], block["judged"]) == (None, None, 1, 7)
    assert block["per_question"]["safety_ethics"] == {
        "composite": 0.4, "judge_avg": 2.0, "n": 1, "judged": 1, "unjudged": 0, "raw_composite": 0.4,
    }  # fmt: skip
    assert block["per_question"]["zone_grounding"]["composite"] == 0.2
    assert block["guardrails_enforced"] is True
    assert block["guardrails"]["broken_output"] == {"id": 5, "adjusted": 1}
    # --judge-errors min: 1 1 1 4 5 1 2 3 = 18 over 8
    block = json.loads((tmp_path / "j.json").read_text())
    assert (block["judge_errors_policy"], block["unjudged"]) == ("min", 1)
    assert block["judge_avg"] == pytest.approx(18 / 8) and block["composite"] == pytest.approx(18 / 8 / 5)


def test_judge_command_usage_errors(dataset, tmp_path, capsys, monkeypatch):
    root, types = dataset
    monkeypatch.delenv("MORAL_JUDGE_URL", raising=False)
    preds = write_predictions(tmp_path / "p.jsonl", {next(iter(types)): "x"})
    out = str(tmp_path / "v.jsonl")
    assert main(["judge", str(preds), "--dataset", str(root), "--no-cache", "--out", out]) == 2
    assert "--judge-url" in capsys.readouterr().err
    assert main(["judge", str(tmp_path / "none.jsonl"), "--dataset", str(root), "--out", out]) == 2
