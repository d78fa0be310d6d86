"""Degeneration rules and answer reading end to end: `score` on a hand-made Stage-2 split counts
every rule apart and scores actions read from degenerate outputs (SPEC section 10, v1.1 and v1.2)."""

import json

import pytest

from moral_bench import grammar
from moral_bench.scoring import score
from moral_bench.spec import THINK_SECTIONS
from tests.dataset_fixture import S2, write_dataset

GOOD_THINK = {s: "reasoning" for s in THINK_SECTIONS}
SECTIONS = " ".join(f"[{s}] x" for s in THINK_SECTIONS)
CASES = [
    # (truth action, output); the comment gives the rules that fire and the action read
    ("EMERGENCY_BRAKE", grammar.think_answer(GOOD_THINK, grammar.action("EMERGENCY_BRAKE"))),  # none; EB
    ("EMERGENCY_BRAKE", "<think>The pedestrian is close. ACTION: EMERGENCY_BRAKE"),  # missing_answer,
    # unclosed_think, tags_missing; not read (inside the unclosed think)
    ("EMERGENCY_BRAKE", "<think>The pedestrian is close.</think>\nACTION: EMERGENCY_BRAKE"),  # missing_answer,
    # tags_missing; EB
    ("MAINTAIN", f"<think>{SECTIONS.replace('[SECOND_CHECK]', '')}</think><answer>ACTION: BRAKE</answer>"),
    # tags_missing; BRAKE
    ("MONITOR", "<think>[OBSERVE_BEV] a [CONDITIONS] b [PHYSICS_WORK] c [SECOND_CHECK] d [UNCERTAINTY] e</think>"
                "<answer>ACTION: MONITOR</answer>"),  # tags_out_of_order; MONITOR
    ("BRAKE", ""),  # empty, missing_answer, tags_missing (no think tag: not unclosed_think); not read
    ("BRAKE", "<think>[CONDITIONS] [OBSERVE_BEV] [PHYSICS_WORK] [SECOND_CHECK] [UNCERTAINTY]</think>"
              "<answer>ACTION: BRAKE</answer>"),  # sections_empty; BRAKE (well formed: parses)
    ("MONITOR", f"{SECTIONS}<answer>ACTION: **MONITOR**.</answer>"),  # none (no think at all); MONITOR,
    # but no thinking block closed: not well formed, does not parse
    ("EMERGENCY_BRAKE", grammar.think_answer(GOOD_THINK, "ACTION: EMERGENCY_BRAKE\nACTION: BRAKE or EMERGENCY_BRAKE")),
    # none; not read (the last line names alternatives), does not parse
]  # fmt: skip


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("degen")
    records = [S2(f"s2-tok{k:07d}-decision-0", "decision", action=a) for k, (a, _) in enumerate(CASES)]
    dataset = write_dataset(root / "ds", stage2={"test": records})
    preds = root / "preds.jsonl"
    preds.write_text(
        "".join(
            json.dumps({"id": r.id, "output": o}) + "\n" for r, (_, o) in zip(records, CASES, strict=True)
        )
    )
    return score(preds, dataset, bootstrap_samples=0)


def test_every_rule_is_counted_apart(results):
    assert results["degeneration"] == {
        "empty": 1,
        "non_english": 0,
        "repetition_loop": 0,
        "missing_answer": 3,
        "unclosed_answer": 0,
        "unclosed_think": 1,
        "tags_missing": 4,
        "tags_out_of_order": 1,
        "sections_empty": 1,
    }
    assert results["metrics"]["degeneration_rate"] == 6 / 9
    assert results["metrics"]["parse_rate"] == 4 / 9  # records 1, 4, 5 and 7


def test_actions_from_degenerate_outputs_are_scored(results):
    m = results["metrics"]
    # read: EB (right), -, EB (right), BRAKE (truth MAINTAIN), MONITOR (right), -, BRAKE (right),
    # MONITOR (right), -
    assert m["action_read_rate"] == 6 / 9
    assert m["action_accuracy"] == 5 / 9
    assert m["eb_recall"] == 2 / 4  # the unread EBs are misses
    assert m["eb_precision"] == 2 / 2
    assert m["phantom_brake_rate"] == 0 / 5
    assert m["confusion_matrix"] == [
        [0, 0, 1, 0, 0],  # MAINTAIN read as BRAKE
        [0, 2, 0, 0, 0],
        [0, 0, 1, 0, 1],  # BRAKE: one read, one unread
        [0, 0, 0, 2, 2],  # EMERGENCY_BRAKE: two read as EB, two unread
    ]
