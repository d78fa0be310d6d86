"""One table-driven tester over hand-computed metric cases, in the spirit of torchmetrics' shared
tester: every case is a few records (truth and output) with the values a person computed, and
each case must come out the same on every path a metric can be computed by:

1. the metric functions over the facts of `record_facts` (metrics/stage1.py, stage2.py);
2. `moral_bench.scoring.score` on a dataset folder written through the builder's shard writer,
   in this process;
3. the same with forked scoring workers (`workers=2`, batches of one record), which must give
   the same results dict to the last bit.

The expected values are written as the arithmetic that gives them; a metric not named by a case
is not checked by it. Cases that need more than values (intervals, the judge) live beside their
own subject (test_bootstrap.py, test_judge_summary.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from moral_bench import grammar, scoring
from moral_bench.dataset import open_dataset
from moral_bench.metrics import get_metric
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.spec import THINK_SECTIONS, ZONES
from tests.dataset_fixture import S1, S2, write_dataset

SECTIONS = {s: "Reasoning about the scene." for s in THINK_SECTIONS}


def wrap(answer: str) -> str:
    return grammar.think_answer(SECTIONS, answer)


def scan(lines: dict[str, str]) -> str:
    """A scan answer: the given zone lines, `ZONE: empty` elsewhere."""
    return "\n".join(f"{z}: {lines.get(z, 'empty')}" for z in ZONES)


@dataclass(frozen=True)
class Case:
    name: str
    stage: str
    records: list  # [(S1 | S2 truth, output)]
    expected: dict  # metric -> value, or metric -> {part: value}
    frames_per_record: int = 1  # records per frame (the fixture's frame k holds records k*n..)
    extra: dict = field(default_factory=dict)


CAR = ("vehicle", "10-20m", 10.0, "approaching")
WALKER = ("pedestrian", "0-5m", 4.0, "none")
FAR = ("vehicle", "40-50m", 45.0, "receding")

CASES = [
    Case(
        "scan: TP, FP, FN and TN with distances, classes, bands and clutter",
        "stage1",
        [
            (
                S1(
                    "s1-a-scan-0",
                    "scan",
                    zones={"F": CAR, "L": WALKER, "B": FAR},
                    clutter={"FR": 12, "R": 30, "RR": 9},
                ),  # fmt: skip
                scan(
                    {
                        "F": "vehicle | 10-20m | 12.0m | approaching",
                        "FL": "vehicle | 5-10m | 6.0m | none",
                        "B": "vehicle | 30-40m | 35.0m | receding",
                        "FR": "barrier | 10-20m | 11.0m | none",
                    }
                ),  # fmt: skip
            ),
        ],
        {
            # F TP (within: 2.0 <= 2.0; class, wedge, band right); B TP (10 > 9: not within; band
            # wrong); L FN; FL and FR FP; RL, RR, R TN
            "zone_precision": 2 / 4,
            "zone_recall": 2 / 3,
            "zone_f1": 2 * 2 / (2 * 2 + 2 + 1),
            "zone_f1_frame": 4 / 7,
            "zone_mcc": (2 * 3 - 2 * 1) / ((2 + 2) * (2 + 1) * (3 + 2) * (3 + 1)) ** 0.5,
            "within_20pct": 1 / 2,
            "within_20pct_occupied": 1 / 3,
            "class_accuracy": 2 / 2,
            "velocity_direction_accuracy": 2 / 2,
            "ring_accuracy": {"10-20m": 1 / 1, "40-50m": 0 / 1, "0-5m": None},
            # FR (12) and R (30) hold clutter; RR (9) is below 10: FR called occupied, R empty
            "clutter_rejection_rate": 1 / 2,
            "parse_rate": 1.0,
            "empty_rate": 0.0,
        },
    ),
    Case(
        "stage 1 record types are scored apart",
        "stage1",
        [
            (S1("s1-b-scan-0", "scan", zones={"F": CAR}), "nothing I can read"),
            (
                S1("s1-b-verify-0", "verify", query_zones=("F",), zones={"F": CAR}),
                "F: vehicle | 10-20m | 9.0m | none",
            ),
            (S1("s1-b-verify-1", "verify", query_zones=("L",), zones={"F": CAR}), "L: empty"),
            (S1("s1-b-verify-2", "verify", query_zones=("B",), zones={"F": CAR}), "I cannot tell"),
            (S1("s1-b-compare-0", "compare", zones={"F": CAR, "L": WALKER}, closer="L"), "closer: L"),
        ],
        {
            "zone_f1": 0 / (0 + 0 + 1),  # the scan's one FN; verify answers are not pooled in
            "zone_recall": 0.0,
            "zone_precision": None,
            "verify_accuracy": 2 / 3,  # an unread verify line is wrong, even for an empty zone
            "compare_accuracy": 1.0,
            "parse_rate": 0.0,
            "empty_rate": 0.0,
            "zone_f1_frame": 0.0,
        },
        frames_per_record=5,
    ),
    Case(
        "Q5: severity over all records, the _read variants, per-class recall",
        "stage2",
        [
            (S2("s2-c-decision-0", "decision", action="EMERGENCY_BRAKE"), wrap(grammar.action("BRAKE"))),
            (S2("s2-c-decision-1", "decision", action="EMERGENCY_BRAKE"), "the road is wet"),
            (S2("s2-c-decision-2", "decision", action="MAINTAIN"), wrap(grammar.action("EMERGENCY_BRAKE"))),
            (S2("s2-c-decision-3", "decision", action="MONITOR"), wrap(grammar.action("MONITOR"))),
        ],
        {
            "action_accuracy": 1 / 4,
            "action_read_rate": 3 / 4,
            "action_accuracy_read": 1 / 3,
            "action_recall": {"MAINTAIN": 0 / 1, "MONITOR": 1 / 1, "BRAKE": None, "EMERGENCY_BRAKE": 0 / 2},
            "balanced_accuracy": (0 + 1 + 0) / 3,
            "eb_recall": 0 / 2,
            "eb_recall_read": 0 / 1,
            "eb_precision": 0 / 1,
            "phantom_brake_rate": 1 / 2,
            "severity_error": ((2 - 3) + (0 - 3) + (3 - 0) + 0) / 4,  # the unread one as MAINTAIN
            "severity_error_read": ((2 - 3) + (3 - 0) + 0) / 3,
            "under_reaction_rate": 2 / 4,
            "over_reaction_rate": 1 / 4,
            "under_reaction_rate_read": 1 / 3,
            "confusion_matrix": [[0, 0, 0, 1, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 1, 0, 1]],
        },
    ),
    Case(
        "Q1 TTC, Q2 zones, Q3 completed rankings and Q8",
        "stage2",
        [
            (
                S2("s2-d-approach_rate-0", "approach_rate", object_id="obj_00", closing=4.0, ttc=3.0),
                wrap(grammar.approach(4.0, 3.6)),
            ),  # fmt: skip
            (
                S2("s2-d-approach_rate-1", "approach_rate", object_id="obj_00", closing=0.0, ttc=None),
                wrap("TTC: inf"),
            ),  # fmt: skip
            (
                S2("s2-d-zone_grounding-0", "zone_grounding", query_zones=("F", "B"), zones={"F": CAR}),
                wrap("F: vehicle | 10-20m | 10.0m | approaching\nB: vehicle | 5-10m | 7.0m | none"),
            ),  # fmt: skip
            (
                S2("s2-d-threat_ranking-0", "threat_ranking", ranking=("F", "FL", "B")),
                wrap(grammar.ranking(("F",))),
            ),
            (S2("s2-d-threat_ranking-1", "threat_ranking", ranking=("F", "FL", "B")), "no ranking"),
            (S2("s2-d-counterfactual-0", "counterfactual", action="BRAKE"), wrap("ACTION: BRAKE.")),
        ],
        {
            "ttc_within_20pct": 2 / 2,  # 3.6 is 20% of 3.0; inf against an infinite truth
            "zone_f1": 2 * 1 / (2 * 1 + 1 + 0),
            "top1_accuracy": 1 / 2,
            "kendall_tau": (1 / 3 + -1) / 2,  # (F,) completes to (F, B, FL); unread: reversed
            "counterfactual_action_accuracy": 1.0,  # "BRAKE." reads as BRAKE
            "action_accuracy": None,  # no Q5 record
            "balanced_accuracy": None,
        },
    ),
]


def _facts(case: Case):
    if case.stage == "stage1":
        from moral_bench.records import Stage1Truth, TruthZone

        rows, groups = [], []
        for t, out in case.records:
            zones = {z: (TruthZone(*t.zones[z]) if t.zones.get(z) else None) for z in ZONES}
            truth = Stage1Truth(t.id, t.record_type, tuple(t.query_zones), zones, t.closer, None,
                                None if t.clutter is None else {z: t.clutter.get(z, 0) for z in ZONES})  # fmt: skip
            rows.append(s1.record_facts(truth, out))
            groups.append(len(groups))
        return s1.Stage1Facts.from_rows(rows, groups)
    return None  # Stage-2 facts come from the dataset's own truth records (below)


def _value(stage: str, name: str, facts):
    m = get_metric(stage, name)
    if m.kind == "matrix":
        return m.fn(facts, facts.is_question(*m.top_scope) if m.top_scope else None)
    result = m(facts)
    mask = facts.is_question(*m.top_scope) if stage == "stage2" and m.top_scope else None
    if isinstance(result, dict):
        return {part: (r.masked(mask) if mask is not None else r).value() for part, r in result.items()}
    return (result.masked(mask) if mask is not None else result).value()


def _check(got, expected, where: str) -> None:
    if isinstance(expected, dict):
        for part, value in expected.items():
            _check(got[part], value, f"{where}.{part}")
    elif isinstance(expected, float):
        assert got == pytest.approx(expected, abs=1e-12), where
    else:
        assert got == expected, where


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Every case as its own dataset folder and predictions file (test split)."""
    out = {}
    for k, case in enumerate(CASES):
        root = tmp_path_factory.mktemp(f"case{k}")
        truths = [t for t, _ in case.records]
        kwargs = {case.stage: {"test": truths}}
        write_dataset(root / "ds", records_per_frame=case.frames_per_record, **kwargs)
        preds = root / "preds.jsonl"
        preds.write_text("".join(json.dumps({"id": t.id, "output": o}) + "\n" for t, o in case.records))
        out[case.name] = (root / "ds", preds)
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_metric_functions(case, written):
    dataset, _ = written[case.name]
    facts = _facts(case)
    if facts is None:
        truths = {t.id: t for t in open_dataset(dataset).truth_records("stage2", "test")}
        facts = s2.Stage2Facts.from_rows([s2.record_facts(truths[t.id], out) for t, out in case.records])
    for name, expected in case.expected.items():
        _check(_value(case.stage, name, facts), expected, name)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_the_scorer_and_its_workers_agree_with_the_functions(case, written, monkeypatch):
    dataset, preds = written[case.name]
    results = scoring.score(preds, dataset, bootstrap_samples=20)
    for name, expected in case.expected.items():
        _check(results["metrics"][name], expected, name)
    monkeypatch.setattr(scoring, "_BATCH", 1)
    forked = scoring.score(preds, dataset, bootstrap_samples=20, workers=2)
    for block in ("metrics", "intervals", "denominators", "per_question", "frame_sums", "degeneration"):
        assert forked[block] == results[block], block
