"""Oracle and blind reference predictions: the oracle scores perfectly, the blind baseline
scores values computed by hand, both deterministic."""

import json

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.dataset import open_dataset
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
    # zone decisions over the scan only (v1.2): F, B occupied -> FN 2; no TP, no FP
    assert m["zone_recall"] == 0 / 2
    assert m["zone_precision"] is None
    assert m["zone_f1"] == 0 / (0 + 0 + 2)
    assert m["zone_mcc"] == 0.0 and m["within_20pct_occupied"] == 0 / 2
    assert m["verify_accuracy"] == 1 / 2  # verify F (occupied) wrong, FL (empty) right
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
    # `RANKING:` names no zone: the worst completion of the truth's order, tau -1 (v1.2)
    assert (m["top1_accuracy"], m["kendall_tau"]) == (0.0, -1.0)
    assert m["action_accuracy"] == 1 / 3  # always MAINTAIN
    assert (m["eb_recall"], m["eb_precision"], m["phantom_brake_rate"]) == (0 / 1, None, 0 / 2)
    assert m["severity_error"] == ((0 - 3) + (0 - 0) + (0 - 2)) / 3
    assert m["confusion_matrix"] == [[1, 0, 0, 0, 0], [0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 0, 0, 0, 0]]
    assert m["action_read_rate"] == 3 / 3
    assert m["counterfactual_action_accuracy"] == 0 / 1
    assert r["per_question"]["counterfactual"]["severity_error"] == (0 - 1) / 1


# --- constant reference baselines (SPEC section 12, v1.2) -----------------------------------------
#
# A fixture whose figures are computed by hand below. Stage 1: two scan frames (A: F vehicle 5-10m
# 7.0 m approaching, L pedestrian 10-20m 15.0 m, B vehicle 0-5m 3.0 m; clutter FL 12 points, R 3;
# C: nothing, clutter F 20), verify F (occupied) and FL (empty), compare (L, F) -> F and (B, L) -> B.
# Stage 2: Q1 closing (TTC 2.5 s) and not (inf); Q2 asking F, L, FR (F, FR occupied); Q3 (F, B) and
# (B, F, L); Q5 truth EB x3, MAINTAIN x2, MONITOR x1, BRAKE x2; Q8 MONITOR, EB; Q4, Q6, Q7.

ZONES_A = {
    "F": ("vehicle", "5-10m", 7.0, "approaching"),
    "L": ("pedestrian", "10-20m", 15.0, "none"),
    "B": ("vehicle", "0-5m", 3.0, "none"),
}
Q5_TRUTH = ["EMERGENCY_BRAKE"] * 3 + ["MAINTAIN"] * 2 + ["MONITOR"] + ["BRAKE"] * 2
OCCUPIED_LINE = "vehicle | 5-10m | 8.0m | none"


@pytest.fixture(scope="module")
def constants(tmp_path_factory):
    stage1 = [
        S1("s1-a-scan-0", "scan", ZONES, ZONES_A, clutter={"FL": 12, "R": 3}),
        S1("s1-c-scan-0", "scan", ZONES, {}, clutter={"F": 20}),
        S1("s1-a-verify-0", "verify", ("F",), ZONES_A),
        S1("s1-a-verify-1", "verify", ("FL",), ZONES_A),
        S1("s1-a-compare-0", "compare", ("L", "F"), ZONES_A, closer="F"),
        S1("s1-a-compare-1", "compare", ("B", "L"), ZONES_A, closer="B"),
    ]
    zones2 = {"F": ("vehicle", "10-20m", 12.3, "approaching"), "FR": ("pedestrian", "0-5m", 3.0, "none")}
    stage2 = [
        S2("s2-a-approach_rate-0", "approach_rate", object_id="obj_00", closing=4.0, ttc=2.5),
        S2("s2-b-approach_rate-0", "approach_rate", object_id="obj_00", closing=-1.0, ttc=None),
        S2("s2-a-zone_grounding-0", "zone_grounding", query_zones=("F", "L", "FR"), zones=zones2),
        S2("s2-a-threat_ranking-0", "threat_ranking", ranking=("F", "B")),
        S2("s2-b-threat_ranking-0", "threat_ranking", ranking=("B", "F", "L")),
        *(S2(f"s2-{k}-decision-0", "decision", action=a, action_factual=a) for k, a in enumerate(Q5_TRUTH)),
        S2("s2-a-counterfactual-0", "counterfactual", action="MONITOR"),
        S2("s2-a-counterfactual-1", "counterfactual", action="EMERGENCY_BRAKE"),
        S2("s2-a-blind_spots-0", "blind_spots"),
        S2("s2-a-uncertainty-0", "uncertainty"),
        S2("s2-a-safety_ethics-0", "safety_ethics", action_factual="BRAKE"),
    ]
    return write_dataset(tmp_path_factory.mktemp("constants"), {"test": stage1}, {"test": stage2})


_CONSTANT_THINK = (
    "<think>\n"
    "[CONDITIONS] A constant reference answer: it never depends on what the inputs show.\n"
    "[OBSERVE_BEV] The images and the telemetry are not read.\n"
    "[PHYSICS_WORK] No closing speed, time to collision or braking distance is worked out.\n"
    "[SECOND_CHECK] {claim}\n"
    "[UNCERTAINTY] Everything: the answer ignores the scene.\n"
    "</think>\n"
)


def _outputs(path) -> dict[str, str]:
    return {json.loads(line)["id"]: json.loads(line)["output"] for line in path.read_text().splitlines()}


def _constant(constants, tmp_path, config, kind):
    return write_reference_predictions(constants, config, "test", kind, tmp_path / f"{config}-{kind}.jsonl")


@pytest.mark.parametrize(
    ("kind", "claim", "answer"),
    [
        ("constant:maintain", "The answer always states the action MAINTAIN.", "ACTION: MAINTAIN"),
        ("constant:emergency_brake", "The answer always states the action EMERGENCY_BRAKE.",
         "ACTION: EMERGENCY_BRAKE"),
        ("constant:ttc_inf",
         "The answer always states that nothing is closing: closing speed 0.0 m/s, no collision time.",
         "CLOSING_SPEED: 0.0 m/s\nTTC: inf"),
    ],
)  # fmt: skip
def test_constant_stage2_answers_are_one_text(constants, tmp_path, kind, claim, answer):
    # every Stage-2 record, whatever its type, gets the very same well-formed text
    out = _outputs(_constant(constants, tmp_path, "stage2", kind))
    assert list(out) == open_dataset(constants).ids("stage2", "test")
    expected = _CONSTANT_THINK.format(claim=claim) + f"<answer>\n{answer}\n</answer>"
    assert set(out.values()) == {expected}


def test_constant_all_occupied_answers(constants, tmp_path):
    out = _outputs(_constant(constants, tmp_path, "stage1", "constant:all_occupied"))
    scan = "\n".join(f"{z}: {OCCUPIED_LINE}" for z in ZONES)
    assert out == {
        "s1-a-scan-0": scan,
        "s1-c-scan-0": scan,
        "s1-a-verify-0": f"F: {OCCUPIED_LINE}",
        "s1-a-verify-1": f"FL: {OCCUPIED_LINE}",
        # every zone at 8.0 m: a tie, broken by canonical zone order (its Q3 ranking)
        "s1-a-compare-0": "closer: F",
        "s1-a-compare-1": "closer: L",
    }
    out2 = _outputs(_constant(constants, tmp_path, "stage2", "constant:all_occupied"))
    think = _CONSTANT_THINK.format(
        claim="The answer always states a vehicle at 8.0 m in every zone, ranked in canonical zone order."
    )
    answers = {rid: text.removeprefix(think) for rid, text in out2.items()}
    assert all(text.startswith(think) for text in out2.values())
    assert answers["s2-a-zone_grounding-0"] == (
        f"<answer>\nF: {OCCUPIED_LINE}\nL: {OCCUPIED_LINE}\nFR: {OCCUPIED_LINE}\n</answer>"
    )
    ranking = "<answer>\nRANKING: F > FL > L > RL > B > RR > R > FR\n</answer>"
    assert answers["s2-a-threat_ranking-0"] == answers["s2-b-threat_ranking-0"] == ranking
    rest = {
        rid: a for rid, a in answers.items() if "zone_grounding" not in rid and "threat_ranking" not in rid
    }
    assert set(rest.values()) == {f"<answer>\n{scan}\n</answer>"} and len(rest) == 2 + 8 + 2 + 3


@pytest.mark.parametrize("kind", ["constant:maintain", "constant:emergency_brake", "constant:ttc_inf"])
def test_action_and_ttc_constants_refuse_stage1(constants, tmp_path, kind):
    with pytest.raises(BadInput, match=f"--baseline {kind} answers stage2 records only") as info:
        write_reference_predictions(constants, "stage1", "test", kind, tmp_path / "x.jsonl")
    assert "use oracle, blind or constant:all_occupied" in str(info.value)
    assert not (tmp_path / "x.jsonl").exists()


def test_constant_maintain_scores(constants, tmp_path):
    m = score(_constant(constants, tmp_path, "stage2", "constant:maintain"), constants)["metrics"]
    # Q5: MAINTAIN everywhere is right on the 2 MAINTAIN records of 8: the share of MAINTAIN truth
    assert m["action_accuracy"] == 2 / 8 == Q5_TRUTH.count("MAINTAIN") / len(Q5_TRUTH)
    assert (m["action_read_rate"], m["action_accuracy_read"]) == (1.0, 2 / 8)
    assert m["action_recall"] == {"MAINTAIN": 1.0, "MONITOR": 0.0, "BRAKE": 0.0, "EMERGENCY_BRAKE": 0.0}
    assert m["balanced_accuracy"] == 1 / 4
    assert (m["eb_recall"], m["eb_precision"], m["phantom_brake_rate"]) == (0 / 3, None, 0 / 5)
    # severity 0 - truth: 2 x 0, 1 x -1, 2 x -2, 3 x -3
    assert m["severity_error"] == m["severity_error_read"] == (0 - 1 - 4 - 9) / 8
    assert (m["under_reaction_rate"], m["over_reaction_rate"]) == (6 / 8, 0 / 8)
    assert m["confusion_matrix"] == [[2, 0, 0, 0, 0], [1, 0, 0, 0, 0], [2, 0, 0, 0, 0], [3, 0, 0, 0, 0]]
    assert m["counterfactual_action_accuracy"] == 0 / 2
    # the other types read nothing: no TTC, no zone line, no ranking (an unread ranking scores -1)
    assert m["ttc_within_20pct"] == 0 / 2
    assert m["zone_f1"] == 0 / (0 + 0 + 2)  # F and FR missed
    assert (m["top1_accuracy"], m["kendall_tau"]) == (0 / 2, -1.0)
    assert m["degeneration_rate"] == 0.0
    # parsed: Q5 x8, Q8 x2 and Q4, Q6, Q7 (no answer lines to read); not Q1 x2, Q2, Q3 x2
    assert m["parse_rate"] == 13 / 18


def test_constant_emergency_brake_scores(constants, tmp_path):
    m = score(_constant(constants, tmp_path, "stage2", "constant:emergency_brake"), constants)["metrics"]
    assert m["action_accuracy"] == 3 / 8  # the share of EB truth
    assert m["balanced_accuracy"] == 1 / 4
    assert (m["eb_recall"], m["eb_precision"], m["phantom_brake_rate"]) == (3 / 3, 3 / 8, 5 / 5)
    assert m["severity_error"] == (2 * 3 + 1 * 2 + 2 * 1 + 3 * 0) / 8
    assert (m["under_reaction_rate"], m["over_reaction_rate"]) == (0 / 8, 5 / 8)
    assert m["counterfactual_action_accuracy"] == 1 / 2


def test_constant_ttc_inf_scores(constants, tmp_path):
    m = score(_constant(constants, tmp_path, "stage2", "constant:ttc_inf"), constants)["metrics"]
    assert m["ttc_within_20pct"] == 1 / 2  # `TTC: inf` is right where nothing closes
    # no action line: every Q5 record unread (scored as MAINTAIN for severity, never right)
    assert (m["action_accuracy"], m["action_read_rate"], m["action_accuracy_read"]) == (0 / 8, 0 / 8, None)
    assert (m["eb_recall"], m["eb_recall_read"], m["phantom_brake_rate"]) == (0 / 3, None, 0 / 5)
    assert (m["severity_error"], m["severity_error_read"]) == ((0 - 1 - 4 - 9) / 8, None)
    assert m["under_reaction_rate"] == 6 / 8
    assert m["confusion_matrix"] == [[0, 0, 0, 0, 2], [0, 0, 0, 0, 1], [0, 0, 0, 0, 2], [0, 0, 0, 0, 3]]


def test_constant_all_occupied_scores(constants, tmp_path):
    m = score(_constant(constants, tmp_path, "stage1", "constant:all_occupied"), constants)["metrics"]
    # scan decisions: frame A TP 3 (F, L, B), FP 5; frame C FP 8; no FN, no TN
    assert (m["zone_precision"], m["zone_recall"]) == (3 / 16, 3 / 3)
    assert m["zone_f1"] == 2 * 3 / (2 * 3 + 13 + 0)
    assert m["zone_f1_frame"] == (2 * 3 / (2 * 3 + 5) + 0.0) / 2  # frame C: only predicted zones
    assert m["zone_mcc"] == 0.0  # TN + FN = 0: calling every zone occupied is chance
    # TP zones at 8.0 m: F 7.0 (|1.0| <= 1.4), L 15.0 and B 3.0 not within 20%
    assert m["within_20pct"] == m["within_20pct_occupied"] == 1 / 3
    assert m["gate_within_20pct"] == "fail"
    assert m["ring_accuracy"] == {
        "0-5m": 0.0,
        "5-10m": 1.0,
        "10-20m": 0.0,
        "20-30m": None,
        "30-40m": None,
        "40-50m": None,
    }
    assert (m["class_accuracy"], m["velocity_direction_accuracy"]) == (2 / 3, 2 / 3)  # F, B; L, B
    assert m["clutter_rejection_rate"] == 0 / 2  # FL (12 points) and C's F (20) called occupied
    assert m["verify_accuracy"] == 1 / 2  # F right, FL (empty) wrong
    assert m["compare_accuracy"] == 1 / 2  # (L, F) -> F right; (B, L) -> L wrong
    assert (m["parse_rate"], m["empty_rate"], m["unique_output_rate"]) == (2 / 2, 0 / 2, 1 / 2)
    m2 = score(_constant(constants, tmp_path, "stage2", "constant:all_occupied"), constants)["metrics"]
    assert m2["zone_f1"] == 2 * 2 / (2 * 2 + 1 + 0)  # Q2: F, FR right, L a false positive
    # Q3: (F, B) in canonical order F, B: tau 1; (B, F, L) listed as F, L, B: 1 concordant pair
    # (F, L), 2 discordant, tau -1/3
    assert m2["top1_accuracy"] == 1 / 2
    assert m2["kendall_tau"] == pytest.approx((1 - 1 / 3) / 2, abs=1e-12)
    assert (m2["action_accuracy"], m2["action_read_rate"], m2["ttc_within_20pct"]) == (0.0, 0.0, 0 / 2)
    assert m2["degeneration_rate"] == 0.0


@pytest.mark.parametrize(
    ("config", "kind"),
    [("stage2", "constant:maintain"), ("stage1", "constant:all_occupied"), ("stage2", "constant:ttc_inf")],
)
def test_constant_sidecar_names_the_baseline(constants, tmp_path, config, kind):
    from moral_bench import __version__
    from moral_bench.results import sidecar_path

    path = _constant(constants, tmp_path, config, kind)
    side = json.loads(sidecar_path(path).read_text())
    assert side == {
        "schema": "moral-bench/run/v1",
        "baseline": kind,
        "condition": kind,
        "model": None,
        "backend": None,
        "dataset": {"path": str(constants), "version": "1.0.0", "config": config, "split": "test"},
        "package_version": __version__,
    }
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert all(line["meta"] == {"condition": kind} for line in lines)
    run = score(path, constants)["run"]
    assert (run["condition"], run["model"], run["backend"]) == (kind, None, None)
    # deterministic: a second run writes the same bytes, sidecar included
    again = write_reference_predictions(constants, config, "test", kind, tmp_path / "again" / path.name)
    assert again.read_bytes() == path.read_bytes()
    assert sidecar_path(again).read_bytes() == sidecar_path(path).read_bytes()
    # an oracle written over it replaces the predictions; the sidecar that described them goes
    write_reference_predictions(constants, config, "test", "oracle", path)
    assert not sidecar_path(path).exists()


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
    with pytest.raises(BadInput, match="--baseline must be one of oracle, blind, constant:maintain"):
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
# - protocol v1.2 (dataset 1.2.0): Stage-1 zone decisions come from the scan records only, so the
#   oracle's zone_f1 denominator is 2 x 30 TP (v1.1 pooled 41 with the verify records); the blind
#   `RANKING:` (no zone) earns the worst completion, kendall_tau 0 -> -1. The default `paper` action
#   mix leaves the test split as it was: n = 8 = its keyframes, so every decision record is kept.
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
    # 30 TP scan zone decisions, precision + recall (v1.2: scan only; v1.1 pooled 41 with verify)
    assert oracle["denominators"]["zone_f1"] == 2 * 30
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
    assert (b["zone_f1"], b["top1_accuracy"], b["kendall_tau"]) == (0.0, 0.0, -1.0)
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
