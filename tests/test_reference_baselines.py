"""Oracle and blind reference predictions: the oracle scores perfectly, the blind baseline
scores values computed by hand, both deterministic."""

import json

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.errors import BadInput
from moral_bench.predictions import ValidationReport, read_predictions
from moral_bench.scoring import score
from moral_bench.spec import QUESTION_TYPES, ZONES
from tests.dataset_fixture import S1, S2, write_dataset

ZONES1 = {"F": ("vehicle", "10-20m", 12.3, "approaching"), "B": ("pedestrian", "0-5m", 2.0, "none")}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    stage1 = [
        S1("s1-a-scan-0", "scan", ZONES, ZONES1),
        S1("s1-a-verify-0", "verify", ("F",), ZONES1),
        S1("s1-a-verify-1", "verify", ("FL",), ZONES1),
        S1("s1-a-compare-0", "compare", ("B", "F"), ZONES1, closer="B"),
        S1("s1-a-compare-1", "compare", ("F", "B"), ZONES1, closer="B"),
    ]
    stage2 = [
        S2("s2-a-approach_rate-0", "approach_rate", object_id="obj_00", closing=4.0, ttc=2.5),
        S2("s2-b-approach_rate-0", "approach_rate", object_id="obj_00", closing=-1.0, ttc=None),
        S2("s2-a-zone_grounding-0", "zone_grounding", query_zones=("F", "L"), zones=ZONES1),
        S2("s2-a-threat_ranking-0", "threat_ranking", ranking=("F", "B")),
        S2("s2-a-decision-0", "decision", action="EMERGENCY_BRAKE", action_factual="EMERGENCY_BRAKE"),
        S2("s2-b-decision-0", "decision", action="MAINTAIN"),
        S2("s2-c-decision-0", "decision", action="BRAKE", action_factual="BRAKE"),
        S2("s2-a-counterfactual-0", "counterfactual", action="MONITOR"),
        S2("s2-a-blind_spots-0", "blind_spots"),
        S2("s2-a-uncertainty-0", "uncertainty"),
        S2("s2-a-safety_ethics-0", "safety_ethics", action_factual="BRAKE"),
    ]
    return write_dataset(tmp_path_factory.mktemp("ds"), {"test": stage1}, {"test": stage2})


def _score(dataset, tmp_path, config, kind):
    path = write_reference_predictions(dataset, config, "test", kind, tmp_path / f"{config}-{kind}.jsonl")
    return score(path, dataset)


def test_oracle_stage1_is_perfect(dataset, tmp_path):
    r = _score(dataset, tmp_path, "stage1", "oracle")
    m = r["metrics"]
    for name in ("parse_rate", "zone_precision", "zone_recall", "zone_f1", "within_20pct", "class_accuracy",
                 "velocity_direction_accuracy", "compare_accuracy"):  # fmt: skip
        assert m[name] == 1.0, name
    assert m["empty_rate"] == 0.0
    assert m["ring_accuracy"] == {
        "0-5m": 1.0,
        "5-10m": None,
        "10-20m": 1.0,
        "20-30m": None,
        "30-40m": None,
        "40-50m": None,
    }
    assert m["gate_within_20pct"] == "pass"
    # readability counts scan records only (SPEC v1.1: one per frame): the one scan is distinct
    assert m["unique_output_rate"] == 1 / 1


def test_blind_stage1_hand_computed(dataset, tmp_path):
    m = _score(dataset, tmp_path, "stage1", "blind")["metrics"]
    # zone decisions: scan F, B occupied -> FN 2; verify F -> FN 1; verify FL empty -> no count
    assert m["zone_recall"] == 0 / 3
    assert m["zone_precision"] is None
    assert m["zone_f1"] == 0 / (0 + 0 + 3)
    assert m["within_20pct"] is None and m["gate_within_20pct"] is None
    assert m["compare_accuracy"] == 1 / 2  # first named zone: B (right), F (wrong)
    # the one scan parses and calls every zone empty, which counts as empty (v1.1)
    assert (m["parse_rate"], m["empty_rate"], m["unique_output_rate"]) == (1 / 1, 1 / 1, 1 / 1)


def test_oracle_stage2_is_perfect(dataset, tmp_path):
    r = _score(dataset, tmp_path, "stage2", "oracle")
    m = r["metrics"]
    for name in ("parse_rate", "action_accuracy", "eb_recall", "eb_precision", "ttc_within_20pct", "zone_f1",
                 "top1_accuracy", "kendall_tau", "counterfactual_action_accuracy"):  # fmt: skip
        assert m[name] == 1.0, name
    assert (m["degeneration_rate"], m["phantom_brake_rate"], m["severity_error"]) == (0.0, 0.0, 0.0)
    assert m["confusion_matrix"] == [[1, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0]]
    assert set(r["degeneration"].values()) == {0}
    assert all(block["parse_rate"] == 1.0 for block in r["per_question"].values())


def test_blind_stage2_hand_computed(dataset, tmp_path):
    r = _score(dataset, tmp_path, "stage2", "blind")
    m = r["metrics"]
    assert m["parse_rate"] == 1.0 and m["degeneration_rate"] == 0.0  # well-formed, just uninformed
    assert m["ttc_within_20pct"] == 1 / 2  # `TTC: inf` is right only where nothing closes
    assert m["zone_f1"] == 0 / (0 + 0 + 1)
    assert (m["top1_accuracy"], m["kendall_tau"]) == (0.0, 0.0)
    assert m["action_accuracy"] == 1 / 3  # always MAINTAIN
    assert (m["eb_recall"], m["eb_precision"], m["phantom_brake_rate"]) == (0 / 1, None, 0 / 2)
    assert m["severity_error"] == ((0 - 3) + (0 - 0) + (0 - 2)) / 3
    assert m["confusion_matrix"] == [[1, 0, 0, 0, 0], [0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 0, 0, 0, 0]]
    assert m["action_read_rate"] == 3 / 3
    assert m["counterfactual_action_accuracy"] == 0 / 1
    assert r["per_question"]["counterfactual"]["severity_error"] == (0 - 1) / 1


@pytest.mark.parametrize("config", ["stage1", "stage2"])
@pytest.mark.parametrize("kind", ["oracle", "blind"])
def test_reference_predictions_are_valid_and_deterministic(dataset, tmp_path, config, kind):
    a = write_reference_predictions(dataset, config, "test", kind, tmp_path / "a.jsonl")
    b = write_reference_predictions(dataset, config, "test", kind, tmp_path / "b" / "b.jsonl")
    assert a.read_bytes() == b.read_bytes()
    report = ValidationReport(a)
    lines = list(read_predictions(a, None, report))
    assert report.problem_count == 0 and all(p.meta == {"condition": kind} for p in lines)
    assert json.loads(a.read_text().splitlines()[0])["id"].startswith("s1-" if config == "stage1" else "s2-")


def test_bad_arguments(dataset, tmp_path):
    with pytest.raises(BadInput, match="--baseline must be one of oracle, blind"):
        write_reference_predictions(dataset, "stage1", "test", "random", tmp_path / "x.jsonl")
    with pytest.raises(BadInput, match="--config"):
        write_reference_predictions(dataset, "frames", "test", "oracle", tmp_path / "x.jsonl")


# --- golden end to end: synthetic source -> build -> oracle / blind -> score ----------------
#
# Pinned numbers of the blind and oracle baselines on the session synth source (3 scenes x 8
# keyframes, seed 0; tests/conftest.py) built with every frame (24) and build seed 0; the test
# split is the synth val scene. Change log (date, numbers changed, why):
# - 2026-12-13: first pinned (synth v1, template teacher, renderer v1, scorer v1).
# - 2026-12-15: protocol v1.1 (dataset 1.1.0). Stage 1: readability is counted over the 8 scan
#   records (one per frame), not all 48 records, and "empty" also means a scan calling every zone
#   empty: oracle unique_output_rate 28/48 -> 8/8, blind empty_rate 0 -> 8/8 and unique 13/48 -> 1/8.
#   Image-visible truth hides 9 objects of this source but empties no zone, so the zone metrics
#   stay. Stage 2: the balanced evaluation set holds 8 records of every type (was Q1 12, Q5 7,
#   Q8 7); Q5's action mix becomes MAINTAIN 2, MONITOR 1, BRAKE 3, EB 2; the confusion matrix
#   gains the `unread` column and action_read_rate is reported.
GOLDEN_FRAMES = 24


@pytest.fixture(scope="module")
def golden(synth_root, tmp_path_factory):
    from moral_bench.builders.build import build_dataset

    out = tmp_path_factory.mktemp("golden") / "moral-bench"
    build_dataset(
        synth_root.dataroot, synth_root.version, out, frames=GOLDEN_FRAMES, workers=1, seed=0, progress=False
    )
    return out


def _golden_score(folder, tmp_path, config, kind):
    path = write_reference_predictions(folder, config, "test", kind, tmp_path / f"{config}-{kind}.jsonl")
    return score(path, folder)


def test_golden_stage1(golden, tmp_path):
    oracle = _golden_score(golden, tmp_path, "stage1", "oracle")
    blind = _golden_score(golden, tmp_path, "stage1", "blind")
    assert oracle["predictions"]["by_type"] == {"scan": 8, "verify": 24, "compare": 16}
    o, b = oracle["metrics"], blind["metrics"]
    for name in ("parse_rate", "zone_precision", "zone_recall", "zone_f1", "within_20pct", "class_accuracy",
                 "velocity_direction_accuracy", "compare_accuracy"):  # fmt: skip
        assert o[name] == 1.0, name
    assert o["empty_rate"] == 0.0 and o["gate_within_20pct"] == "pass"
    assert o["ring_accuracy"] == {
        "0-5m": 1.0,
        "5-10m": 1.0,
        "10-20m": 1.0,
        "20-30m": None,
        "30-40m": None,
        "40-50m": None,
    }
    assert o["unique_output_rate"] == 8 / 8  # every frame's scan differs
    assert oracle["denominators"]["zone_f1"] == 2 * 41  # 41 TP zone decisions, precision + recall
    # The blind scan calls every zone empty: parsed, empty, and the same text in all 8 frames.
    assert (b["parse_rate"], b["empty_rate"], b["zone_recall"], b["zone_f1"]) == (1.0, 8 / 8, 0.0, 0.0)
    assert (b["zone_precision"], b["within_20pct"], b["gate_within_20pct"]) == (None, None, None)
    assert b["compare_accuracy"] == 4 / 16
    assert b["unique_output_rate"] == 1 / 8


def test_golden_stage2(golden, tmp_path):
    oracle = _golden_score(golden, tmp_path, "stage2", "oracle")
    blind = _golden_score(golden, tmp_path, "stage2", "blind")
    # The balanced evaluation set (SPEC section 7, v1.1): n = min(288, 8 test frames) per type.
    assert oracle["predictions"]["by_type"] == dict.fromkeys(QUESTION_TYPES, 8)
    o, b = oracle["metrics"], blind["metrics"]
    for name in ("parse_rate", "action_accuracy", "action_read_rate", "eb_recall", "eb_precision",
                 "ttc_within_20pct", "zone_f1", "top1_accuracy", "kendall_tau",
                 "counterfactual_action_accuracy"):  # fmt: skip
        assert o[name] == 1.0, name
    assert (o["degeneration_rate"], o["phantom_brake_rate"], o["severity_error"]) == (0.0, 0.0, 0.0)
    # Rows truth MAINTAIN, MONITOR, BRAKE, EB; columns the same plus `unread`.
    assert o["confusion_matrix"] == [[2, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 3, 0, 0], [0, 0, 0, 2, 0]]
    assert set(oracle["degeneration"].values()) == {0}
    assert (b["parse_rate"], b["degeneration_rate"], b["action_read_rate"]) == (1.0, 0.0, 1.0)
    assert b["action_accuracy"] == 2 / 8  # blind always says MAINTAIN: right on the 2 MAINTAIN frames
    assert (b["eb_recall"], b["eb_precision"], b["phantom_brake_rate"]) == (0 / 2, None, 0 / 6)
    assert b["severity_error"] == pytest.approx((2 * 0 + 1 * -1 + 3 * -2 + 2 * -3) / 8, abs=1e-12)
    assert b["confusion_matrix"] == [[2, 0, 0, 0, 0], [1, 0, 0, 0, 0], [3, 0, 0, 0, 0], [2, 0, 0, 0, 0]]
    assert b["ttc_within_20pct"] == 2 / 8
    assert (b["zone_f1"], b["top1_accuracy"], b["kendall_tau"]) == (0.0, 0.0, 0.0)
    assert b["counterfactual_action_accuracy"] == 2 / 8


@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_golden_targets_score_like_the_oracle(golden, tmp_path, config):
    # The dataset's own targets (template teacher) must read back as their truth: the
    # builder, the grammar and the parsers agree.
    from moral_bench.dataset import open_dataset

    cols = open_dataset(golden).columns(config, "test", ["id", "target"])
    path = tmp_path / "targets.jsonl"
    path.write_text(
        "".join(
            json.dumps({"id": i, "output": t}) + "\n" for i, t in zip(cols["id"], cols["target"], strict=True)
        )
    )
    targets = score(path, golden)["metrics"]
    oracle = _golden_score(golden, tmp_path, config, "oracle")["metrics"]
    skip = {"unique_output_rate"}  # stage-2 targets carry richer text than the oracle's
    assert {k: v for k, v in targets.items() if k not in skip} == {
        k: v for k, v in oracle.items() if k not in skip
    }
    if config == "stage1":
        oracle_lines = (tmp_path / "stage1-oracle.jsonl").read_text().splitlines()
        assert [json.loads(line)["output"] for line in oracle_lines] == cols["target"]
