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
        ST("s2t-a-zone_history-0", "zone_history", "scene-0001", 2, object_id="obj_01", zone_then="L",
           zone_now="FL"),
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
    assert truth[2].zone_then == "L" and truth[2].zone_now == "FL" and truth[2].ttc_s == math.inf
    assert [t.zone_now for t in truth] == [None, None, "FL", None, None]  # T2 rows only
    assert (truth[3].action, truth[3].action_single, truth[3].outcome) == (
        "BRAKE",
        "EMERGENCY_BRAKE",
        "conflict",
    )
    assert truth[4].keyframe == 3 and truth[4].frame_id == "scene-0002_003"
    assert folder.ids("stage2-temporal", "test") == [r.id for r in _records()]
    # the table view (class labels as strings)
    table = folder.table("stage2-temporal", "test", ["id", "question_type"])
    assert table.column("question_type").to_pylist()[:3] == ["track_closing", "track_closing", "zone_history"]


def test_a_bad_outcome_status_is_a_dataset_error(tmp_path):
    bad = _records()
    bad[3].outcome = "crash"
    folder = open_dataset(write_temporal_dataset(tmp_path, {"test": bad}))
    with pytest.raises(
        DatasetError, match=r"row 3 \(s2t-a-decision_confirmed-0\): truth_outcome must be one of"
    ):
        folder.truth_records("stage2-temporal", "test")


def test_a_bad_zone_now_is_a_dataset_error(tmp_path):
    bad = _records()
    bad[2].zone_now = "UP"
    folder = open_dataset(write_temporal_dataset(tmp_path, {"test": bad}))
    with pytest.raises(DatasetError, match=r"row 2 \(s2t-a-zone_history-0\): truth_zone_now must be one of"):
        folder.truth_records("stage2-temporal", "test")


def _without_zone_now(root) -> None:
    """Rewrite every stage2-temporal shard of a folder without truth_zone_now (a folder built
    before the column)."""
    import pyarrow.parquet as pq

    for shard in (root / "stage2-temporal").glob("*.parquet"):
        table = pq.read_table(shard)
        pq.write_table(table.drop_columns(["truth_zone_now"]), shard)


def test_a_folder_without_truth_zone_now_reads_it_as_null(tmp_path):
    root = write_temporal_dataset(tmp_path, {"test": _records()})
    _without_zone_now(root)
    truth = open_dataset(root).truth_records("stage2-temporal", "test")
    assert [t.zone_now for t in truth] == [None] * 5
    assert truth[2].zone_then == "L"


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


# --- scoring end to end ---------------------------------------------------------------------------


def _wrap(answer: str) -> str:
    from moral_bench import grammar
    from moral_bench.spec import THINK_SECTIONS

    return grammar.think_answer({s: "Looking at the three images." for s in THINK_SECTIONS}, answer)


def _oracle(r: ST) -> str:
    """The answer lines the truth gives, written by the grammar (one decimal, as a target)."""
    from moral_bench import grammar

    if r.question_type == "track_closing":
        return _wrap(grammar.approach(r.closing, math.inf if r.ttc is None else r.ttc))
    if r.question_type == "zone_history":
        return _wrap(grammar.zone_then(r.zone_then))
    return _wrap(grammar.action(r.action))


def _sequence() -> list[ST]:
    """Two scenes of T1, T2 and T3 records at consecutive keyframes, all four actions present."""
    out = []
    truths = {
        "scene-0001": ["MAINTAIN", "MONITOR", "BRAKE", "EMERGENCY_BRAKE"],
        "scene-0002": ["MAINTAIN"] * 3,
    }
    outcomes = ["clear", "conflict", "conflict", "unscored"]
    for scene, actions in truths.items():
        for j, action in enumerate(actions):
            k = j + 2
            tok = f"{scene[-1]}{k}"
            out.append(ST(f"s2t-{tok}-track_closing-0", "track_closing", scene, k, object_id="obj_00",
                          closing=-0.04 if j % 2 else 4.26, ttc=None if j % 2 else 3.17))  # fmt: skip
            out.append(ST(f"s2t-{tok}-zone_history-0", "zone_history", scene, k, object_id="obj_01",
                          zone_then=("F", "FL", "L", "RL")[j], zone_now=("F", "F", "FL", "RL")[j]))  # fmt: skip
            out.append(ST(f"s2t-{tok}-decision_confirmed-0", "decision_confirmed", scene, k, action=action,
                          action_single=action, outcome=outcomes[j % 4]))  # fmt: skip
    return out


def _score_cli(tmp_path, folder, lines: dict[str, str], name: str) -> dict:
    import json

    from moral_bench.cli import main
    from moral_bench.results import read_results

    preds = tmp_path / f"{name}.jsonl"
    preds.write_text("".join(json.dumps({"id": rid, "output": out}) + "\n" for rid, out in lines.items()))
    out = tmp_path / f"{name}.results.json"
    code = main(["score", str(preds), "--dataset", str(folder), "--config", "stage2-temporal", "--json", str(out),
                 "--no-progress"])  # fmt: skip
    assert code == 0
    return read_results(out)  # validated against the results schema


def test_oracle_scores_one_and_a_constant_maintain_does_not_flip(tmp_path, capsys):
    records = _sequence()
    folder = write_temporal_dataset(tmp_path / "ds", {"test": records})
    oracle = _score_cli(tmp_path, folder, {r.id: _oracle(r) for r in records}, "oracle")
    m = oracle["metrics"]
    for name in ("closing_within_20pct", "ttc_within_20pct", "zone_history_accuracy",
                 "zone_history_moved_accuracy", "action_accuracy", "balanced_accuracy", "sequence_consistency", "parse_rate"):  # fmt: skip
        assert m[name] == 1.0, name
    # the outcome is not the truth action: of the conflicts (0001 k3 MONITOR, k4 BRAKE; 0002 k3, k4
    # MAINTAIN) the rule's own action brakes for one
    assert m["outcome_conflict_recall"] == pytest.approx(1 / 4)
    assert m["action_flip_rate"] == 0.0 and m["outcome_false_alarm_rate"] == 0.0
    assert m["outcome_unscored"] == 1 and m["degeneration_rate"] == 0.0
    assert oracle["dataset"]["temporal_k"] == 3 and oracle["dataset"]["config"] == "stage2-temporal"
    assert oracle["predictions"]["by_type"] == {
        "track_closing": 7,
        "zone_history": 7,
        "decision_confirmed": 7,
    }
    assert oracle["metric_info"]["balanced_accuracy"]["actions"] == [
        "MAINTAIN",
        "MONITOR",
        "BRAKE",
        "EMERGENCY_BRAKE",
    ]
    assert set(oracle["per_question"]) == {"track_closing", "zone_history", "decision_confirmed"}
    assert oracle["provenance"]["bootstrap_clusters"] == 2
    constant = {r.id: _wrap("ACTION: MAINTAIN") for r in records}
    m = _score_cli(tmp_path, folder, constant, "maintain")["metrics"]
    # pairs with equal truth: scene-0002 k2-3 and k3-4 only (scene-0001's truth changes each step)
    assert m["action_flip_rate"] == 0.0
    assert m["balanced_accuracy"] == pytest.approx(1 / 4)  # MAINTAIN's recall 1, the three others 0
    assert m["action_accuracy"] == pytest.approx(4 / 7)  # 1 + 3 MAINTAIN truths of 7
    assert m["sequence_consistency"] == pytest.approx(1 / 3)  # windows 0001 k2-4, k3-5, 0002 k2-4
    assert m["outcome_conflict_recall"] == 0.0  # two conflicts, neither braked
    assert m["closing_within_20pct"] == 0.0 and m["parse_rate"] == pytest.approx(7 / 21)
    capsys.readouterr()


def test_the_zone_at_t_scores_zero_on_the_moved_records(tmp_path, capsys):
    records = _sequence()
    root = write_temporal_dataset(tmp_path / "ds", {"test": records})
    blind = {r.id: _wrap(f"ZONE_THEN: {r.zone_now}") if r.zone_now else _oracle(r) for r in records}
    m = _score_cli(tmp_path, root, blind, "blind")["metrics"]
    # T2 truths then / at t: k2 F/F, k3 FL/F, k4 L/FL, k5 RL/RL (scene-0001), k2-k4 (scene-0002):
    # the zone at t is right at the 3 that stayed of 7, and at none of the 4 that moved
    assert m["zone_history_accuracy"] == pytest.approx(3 / 7)
    assert m["zone_history_moved_accuracy"] == 0.0
    _without_zone_now(root)
    m = _score_cli(tmp_path, root, blind, "blind_old")["metrics"]
    assert m["zone_history_accuracy"] == pytest.approx(3 / 7)
    assert m["zone_history_moved_accuracy"] is None  # no zone at t in the truth: no moved record
    capsys.readouterr()


def test_validate_and_infer_the_temporal_config(tmp_path, capsys):
    import json

    from moral_bench.cli import main
    from moral_bench.scoring import select

    records = _sequence()
    folder = write_temporal_dataset(tmp_path / "ds", {"test": records})
    preds = tmp_path / "p.jsonl"
    preds.write_text("".join(json.dumps({"id": r.id, "output": _oracle(r)}) + "\n" for r in records[:-1]))
    assert select(preds, None, None).config == "stage2-temporal"
    code = main(["validate", str(preds), "--dataset", str(folder)])
    err = capsys.readouterr()
    assert code == 2 and records[-1].id in err.out + err.err


def test_stage2_outcome_metrics_only_where_the_truth_has_outcomes(tmp_path):
    import json

    from moral_bench import grammar, scoring
    from moral_bench.spec import THINK_SECTIONS

    def wrap(answer):
        return grammar.think_answer({s: "Looking." for s in THINK_SECTIONS}, answer)

    records = [S2(f"s2-t{k}-decision-0", "decision", action=a) for k, a in
               enumerate(["EMERGENCY_BRAKE", "BRAKE", "MAINTAIN", "MAINTAIN", "EMERGENCY_BRAKE"])]  # fmt: skip
    outcomes = {"s2-t0-decision-0": "conflict", "s2-t1-decision-0": "conflict", "s2-t2-decision-0": "clear",
                "s2-t3-decision-0": "clear", "s2-t4-decision-0": "unscored"}  # fmt: skip
    said = ["MONITOR", "BRAKE", "EMERGENCY_BRAKE", "MAINTAIN", "EMERGENCY_BRAKE"]
    preds = tmp_path / "p.jsonl"
    preds.write_text("".join(json.dumps({"id": r.id, "output": wrap(grammar.action(a))}) + "\n"
                             for r, a in zip(records, said, strict=True)))  # fmt: skip
    temporal = write_temporal_dataset(tmp_path / "t", {"test": _records()}, {"test": records}, outcomes)
    res = scoring.score(preds, temporal, "stage2", "test", bootstrap_samples=20)
    # conflicts t0 (MONITOR: no braking), t1 (BRAKE); clear t2 (EB: a false alarm), t3
    assert res["metrics"]["outcome_conflict_recall"] == 0.5
    assert res["metrics"]["outcome_false_alarm_rate"] == 0.5
    assert res["metrics"]["outcome_unscored"] == 1 and res["metrics"]["outcome_rear_conflicts"] == 0
    assert res["per_question"]["decision"]["outcome_conflict_recall"] == 0.5
    single = scoring.score(preds, write_dataset(tmp_path / "s", stage2={"test": records}), "stage2", "test",
                           bootstrap_samples=20)  # fmt: skip
    assert not any(k.startswith("outcome_") for k in single["metrics"])
    assert not any(k.startswith("outcome_") for k in single["metric_info"])
    assert not any(k.startswith("outcome_") for k in single["per_question"]["decision"])
    assert "temporal_k" not in single["dataset"]
    same = {k: v for k, v in res["metrics"].items() if not k.startswith("outcome_")}
    assert same == single["metrics"]  # the single-frame numbers do not move
