"""Hand-computed cases of the stage2-temporal metrics (SPEC section 14), table-driven as
tests/test_metric_cases.py: each case is a few records (truth, output) with the values worked out
by hand, checked on every path a metric is computed by: the metric functions over the facts of
`record_facts`, and `moral_bench.scoring.score` on a fixture folder in one process and with
forked workers (the same results dict)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import pytest

from moral_bench import grammar, parsing, scoring
from moral_bench.metrics import get_metric
from moral_bench.metrics import temporal as st
from moral_bench.spec import TEMPORAL_CONFIG, THINK_SECTIONS
from tests.dataset_fixture import ST, write_temporal_dataset

SECTIONS = {s: "Reasoning about the sequence." for s in THINK_SECTIONS}


def wrap(answer: str) -> str:
    return grammar.think_answer(SECTIONS, answer)


def t1(name: str, closing: float, ttc: float | None, output: str, k: int = 2) -> tuple[ST, str]:
    rid = f"s2t-{name}-track_closing-0"
    return ST(rid, "track_closing", f"scene-{name}", k, object_id="obj_00", closing=closing, ttc=ttc), wrap(
        output
    )


def t2(name: str, zone: str, now: str | None, output: str) -> tuple[ST, str]:
    """A T2 record: truth `zone` then, `now` the object's zone at t (None: the column is null)."""
    rid = f"s2t-{name}-zone_history-0"
    record = ST(rid, "zone_history", f"scene-{name}", 2, object_id="obj_01", zone_then=zone, zone_now=now)
    return record, wrap(output)


def t3(
    scene: str, k: int, truth: str, predicted: str | None, outcome: str | None = "clear"
) -> tuple[ST, str]:
    rid = f"s2t-{scene}{k}-decision_confirmed-0"
    output = wrap(grammar.action(predicted)) if predicted else wrap("I cannot tell.")
    return ST(rid, "decision_confirmed", scene, k, action=truth, action_single=truth, outcome=outcome), output


@dataclass(frozen=True)
class Case:
    name: str
    records: list
    expected: dict


EB, BR, MO, MA = "EMERGENCY_BRAKE", "BRAKE", "MONITOR", "MAINTAIN"

CASES = [
    Case(
        "T1 closing and TTC within 20%",
        [
            # 5.9 vs 5.0: |0.9| <= 1.0; TTC 2.1 vs 2.55: |0.45| <= 0.51
            t1("a", 5.0, 2.55, "CLOSING_SPEED: 5.9 m/s\nTTC: 2.1 s"),
            # receding -0.04: |0.04| <= max(0.008, 0.1); inf truth read as inf: right
            t1("b", -0.04, None, "CLOSING_SPEED: 0.0 m/s\nTTC: inf"),
            # 7.9 vs 10: |2.1| > 2.0; a finite truth read as inf: wrong
            t1("c", 10.0, 1.775, "CLOSING_SPEED: 7.9 m/s\nTTC: inf"),
            # 0.3 vs 0.0: |0.3| > 0.1; an inf truth read as 12 s: wrong
            t1("d", 0.0, None, "CLOSING_SPEED: 0.3 m/s\nTTC: 12 s"),
        ],
        {"closing_within_20pct": 2 / 4, "ttc_within_20pct": 2 / 4, "parse_rate": 1.0},
    ),
    Case(
        "T2 zone at the oldest image",
        [
            t2("a", "L", "F", "ZONE_THEN: L"),  # moved, right
            t2("b", "L", "FL", "ZONE_THEN: FL"),  # moved, the zone at t read back: wrong
            t2("c", "L", "L", "ZONE_THEN: L or FL"),  # stayed; alternatives: unread
            t2("d", "RL", "R", "It was behind."),  # moved; no answer line
            t2("e", "FL", "FL", "ZONE_THEN: FL"),  # stayed, right
        ],
        # right: a, e of 5; moved: a, b, d, of which a is right; read: a, b, e
        {"zone_history_accuracy": 2 / 5, "zone_history_moved_accuracy": 1 / 3, "parse_rate": 3 / 5},
    ),
    Case(
        "T2 with no moved record: the moved share is null",
        [
            t2("a", "F", "F", "ZONE_THEN: F"),  # stayed, right
            t2("b", "R", None, "ZONE_THEN: L"),  # zone at t unknown: not counted as moved
        ],
        {"zone_history_accuracy": 1 / 2, "zone_history_moved_accuracy": None},
    ),
    Case(
        "T3 actions, flips, windows and outcomes over three scenes",
        [
            # scene A, keyframes 2..6: truth BR BR EB EB MA, read BR MO EB (unread) MA
            t3("scene-a", 2, BR, BR, "conflict"),
            t3("scene-a", 3, BR, MO, "conflict"),
            t3("scene-a", 4, EB, EB, "conflict"),
            t3("scene-a", 5, EB, None, "clear"),
            t3("scene-a", 6, MA, MA, "clear"),
            # scene B, keyframes 2..4: all MAINTAIN, all right
            t3("scene-b", 2, MA, MA, "clear"),
            t3("scene-b", 3, MA, MA, "unscored"),
            t3("scene-b", 4, MA, MA, "rear_conflict"),
            # scene C, keyframes 2 and 4 (no 3): no pair, no window
            t3("scene-c", 2, MA, MA, "conflict"),
            t3("scene-c", 4, MA, EB, "clear"),
        ],
        {
            # right: A2 A4 A6, B2 B3 B4, C2 = 7 of 10
            "action_accuracy": 7 / 10,
            # BRAKE 1/2 (A2), EB 1/2 (A4), MAINTAIN 5/6 (A6 B2 B3 B4 C2; C4 wrong)
            "balanced_accuracy": (1 / 2 + 1 / 2 + 5 / 6) / 3,
            "eb_recall": 1 / 2,
            "action_read_rate": 9 / 10,
            # pairs with equal truth: A2-3 (BR/MO flip), A4-5 (EB/unread flip), B2-3, B3-4 (no flip)
            "action_flip_rate": 2 / 4,
            # windows: A2-4, A3-5, A4-6 (none all right), B2-4 (all right)
            "sequence_consistency": 1 / 4,
            # conflicts A2 (BRAKE: braked), A3 (MONITOR), A4 (EB: braked), C2 (MAINTAIN)
            "outcome_conflict_recall": 2 / 4,
            # clear A5 (unread), A6, B2 (MAINTAIN), C4 (EB: a false alarm)
            "outcome_false_alarm_rate": 1 / 4,
            "outcome_unscored": 1,
            "outcome_rear_conflicts": 1,
        },
    ),
]


def _value(facts, name):
    m = get_metric(TEMPORAL_CONFIG, name)
    if m.kind in ("count", "matrix"):
        return m.fn(facts, None)
    result = m(facts)
    return result.value()


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_metric_functions(case: Case):
    rows = [st.record_facts(_truth(truth), output) for truth, output in case.records]
    facts = st.TemporalFacts.from_rows(rows, [truth.scene for truth, _ in case.records])
    for name, expected in case.expected.items():
        assert _value(facts, name) == pytest.approx(expected, abs=1e-12), name


def _truth(r: ST):
    from moral_bench.records import TemporalTruth

    return TemporalTruth(
        r.id, r.question_type, f"{r.scene}_{r.keyframe:03d}", r.scene, r.keyframe, r.object_id, r.closing,
        math.inf if r.ttc is None else r.ttc, r.zone_then, r.action, r.action_single, r.outcome,
        r.zone_now,
    )  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_scoring_paths_agree(case: Case, tmp_path):
    folder = write_temporal_dataset(tmp_path / "ds", {"test": [r for r, _ in case.records]})
    preds = tmp_path / "preds.jsonl"
    preds.write_text("".join(json.dumps({"id": r.id, "output": o}) + "\n" for r, o in case.records))
    one = scoring.score(preds, folder, "stage2-temporal", "test", bootstrap_samples=50, workers=1)
    two = scoring.score(preds, folder, "stage2-temporal", "test", bootstrap_samples=50, workers=2)
    for block in (one, two):
        block["provenance"].pop("created")
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
    for name, expected in case.expected.items():
        assert one["metrics"][name] == pytest.approx(expected, abs=1e-12), name
    assert one["dataset"]["config"] == "stage2-temporal" and one["dataset"]["temporal_k"] == 3


def test_closing_tolerance_edges():
    assert st.closing_correct(12.0, 10.0) and not st.closing_correct(12.01, 10.0)
    assert st.closing_correct(-12.0, -10.0) and not st.closing_correct(-7.9, -10.0)
    assert st.closing_correct(0.1, 0.0) and not st.closing_correct(0.11, 0.0)
    assert not st.closing_correct(None, 1.0) and not st.closing_correct(math.inf, 1.0)


def test_zone_then_lines():
    assert grammar.zone_then("RL") == "ZONE_THEN: RL"
    assert parsing.parse_zone_then("ZONE_THEN: RL") == "RL"
    assert parsing.parse_zone_then("**zone then:** fl.") == "FL"
    assert parsing.parse_zone_then("ZONE_THEN: L\r\nZONE_THEN: FR\r\n") == "FR"
    assert parsing.parse_zone_then("ZONE_THEN: L\nZONE_THEN: F or FL") is None  # alternatives last
    assert parsing.parse_zone_then("ZONE_THEN: X") is None
    assert parsing.parse_zone_then("F: empty") is None
    assert [k.value for k in parsing.key_lines("ZONE_THEN: B\nZONE_THEN: nowhere", "zone_then")] == [
        "B",
        None,
    ]
    assert parsing.parse_scan("ZONE_THEN: L").zones == {}  # not a zone line


def test_sequence_metrics_do_not_depend_on_record_order():
    import random

    case = next(c for c in CASES if c.name.startswith("T3 actions"))
    records = list(case.records)
    random.Random(3).shuffle(records)
    rows = [st.record_facts(_truth(truth), output) for truth, output in records]
    facts = st.TemporalFacts.from_rows(rows, [truth.scene for truth, _ in records])
    for name in ("action_flip_rate", "sequence_consistency", "balanced_accuracy", "outcome_conflict_recall"):
        assert _value(facts, name) == pytest.approx(case.expected[name], abs=1e-12), name
    # the same keyframes under another scene name pair with nothing
    renamed = [f"{truth.scene}-{k}" for k, (truth, _) in enumerate(records)]
    alone = st.TemporalFacts.from_rows(rows, renamed)
    assert _value(alone, "action_flip_rate") is None and _value(alone, "sequence_consistency") is None
