"""Stage-2 metrics: hand-computed cases written as arithmetic, empty input, sklearn and scipy."""

import math
import random

import pytest
from scipy.stats import kendalltau
from sklearn.metrics import confusion_matrix as sk_confusion_matrix

from moral_bench import grammar
from moral_bench.dataset import Stage2Truth, TruthZone
from moral_bench.metrics import get_metric, metrics_for
from moral_bench.metrics.ranking import completed_order, kendall_tau_b, ranking_tau, top1_correct
from moral_bench.metrics.stage2 import Stage2Facts, record_facts, ttc_correct
from moral_bench.spec import ACTIONS, THINK_SECTIONS, ZONES

SECTIONS = {s: "Reasoning about the scene." for s in THINK_SECTIONS}


def wrap(answer: str) -> str:
    return grammar.think_answer(SECTIONS, answer)


def truth(qt, rid=None, **kw) -> Stage2Truth:
    zones = {z: None for z in ZONES}
    zones.update({z: TruthZone(*v) for z, v in kw.pop("zones", {}).items()})
    fields = dict(query_zones=(), action=None, action_factual="MAINTAIN", ranking=(), object_id=None,
                  closing_speed_mps=None, ttc_s=math.inf)  # fmt: skip
    fields.update(kw)
    return Stage2Truth(rid or f"s2-t-{qt}-0", qt, zones=zones, **fields)


def facts(pairs) -> Stage2Facts:
    return Stage2Facts.from_rows([record_facts(t, out) for t, out in pairs])


def value(name, f, qt=None):
    m = get_metric("stage2", name)
    ratio = m(f)
    scope = (qt,) if qt else m.top_scope
    return ratio.masked(f.is_question(*scope)).value() if scope else ratio.value()


def decision(truth_action, predicted, k=0):
    out = wrap(grammar.action(predicted)) if predicted else "no answer"
    return truth("decision", rid=f"s2-t{k}-decision-0", action=truth_action), out


def test_eb_recall_77_of_161_and_precision_and_phantom():
    pairs = [decision("EMERGENCY_BRAKE", "EMERGENCY_BRAKE", k) for k in range(77)]
    pairs += [decision("EMERGENCY_BRAKE", "BRAKE", k) for k in range(77, 161)]
    pairs += [decision("MAINTAIN", "EMERGENCY_BRAKE", k) for k in range(161, 171)]
    pairs += [decision("MAINTAIN", "MAINTAIN", k) for k in range(171, 261)]
    f = facts(pairs)
    assert value("eb_recall", f) == 77 / 161
    assert round(77 / 161, 3) == 0.478
    assert value("eb_precision", f) == 77 / (77 + 10)
    assert value("phantom_brake_rate", f) == 10 / 100
    assert value("action_accuracy", f) == (77 + 90) / 261
    # severity: 84 x (2 - 3) + 10 x (3 - 0), over 261
    assert value("severity_error", f) == (84 * (2 - 3) + 10 * (3 - 0)) / 261


def test_severity_error_over_all_records_and_over_read_records():
    f = facts(
        [decision("MONITOR", "EMERGENCY_BRAKE"), decision("BRAKE", "MAINTAIN", 1), decision("BRAKE", None, 2)]
    )
    # v1.2: the unread third record counts as MAINTAIN (0 - 2) over all records; _read leaves it out
    assert value("severity_error", f) == ((3 - 1) + (0 - 2) + (0 - 2)) / 3
    assert value("severity_error_read", f) == ((3 - 1) + (0 - 2)) / 2
    assert value("under_reaction_rate", f) == 2 / 3
    assert value("over_reaction_rate", f) == 1 / 3
    assert value("under_reaction_rate_read", f) == 1 / 2
    assert value("action_accuracy", f) == 0 / 3
    assert value("action_accuracy_read", f) == 0 / 2
    assert value("action_read_rate", f) == 2 / 3
    f = facts([decision("MAINTAIN", None)])
    assert value("action_accuracy", f) == 0.0  # an unread action is wrong even when the truth is MAINTAIN
    assert value("severity_error", f) == 0.0  # unread = MAINTAIN = the truth
    assert value("severity_error_read", f) is None  # no action read: n/a, never 0
    assert value("action_accuracy_read", f) is None
    assert get_metric("stage2", "confusion_matrix").fn(f) == [[0, 0, 0, 0, 1], [0] * 5, [0] * 5, [0] * 5]


def test_abstaining_model_earns_nothing_from_severity():
    """The audit's case: MAINTAIN where the truth is MAINTAIN, unreadable everywhere else."""
    truths = ["MAINTAIN", "MAINTAIN", "MONITOR", "BRAKE", "EMERGENCY_BRAKE", "EMERGENCY_BRAKE"]
    preds = ["MAINTAIN", "MAINTAIN", None, None, None, None]
    f = facts([decision(t, p, k) for k, (t, p) in enumerate(zip(truths, preds, strict=True))])
    assert value("severity_error_read", f) == 0.0  # the v1.1 figure: a perfect 0.000
    assert value("severity_error", f) == (0 + 0 - 1 - 2 - 3 - 3) / 6  # v1.2: -1.5
    assert value("under_reaction_rate", f) == 4 / 6
    assert value("under_reaction_rate_read", f) == 0 / 2
    assert value("action_accuracy_read", f) == 2 / 2
    assert value("eb_recall_read", f) is None  # no truth-EB record was read
    assert value("eb_recall", f) == 0 / 2
    # per-class recall 1, 0, 0, 0 over the four actions present
    assert get_metric("stage2", "action_recall")(f)["MAINTAIN"].value() == 2 / 2
    assert value("balanced_accuracy", f) == (1 + 0 + 0 + 0) / 4


def test_balanced_accuracy_ignores_the_mix_and_lists_the_actions_present():
    # the paper's mix: a constant EMERGENCY_BRAKE is right on 161 of 288 records
    truths = ["EMERGENCY_BRAKE"] * 161 + ["MAINTAIN"] * 43 + ["MONITOR"] * 42 + ["BRAKE"] * 42
    f = facts([decision(t, "EMERGENCY_BRAKE", k) for k, t in enumerate(truths)])
    assert value("action_accuracy", f) == 161 / 288
    assert round(161 / 288, 3) == 0.559
    assert value("eb_recall", f) == 1.0
    assert value("balanced_accuracy", f) == 1 / 4
    # two actions present: the mean of their recalls (1 and 1/2)
    f = facts(
        [decision("BRAKE", "BRAKE", 0), decision("MAINTAIN", "MAINTAIN", 1), decision("MAINTAIN", "BRAKE", 2)]
    )
    pooled = get_metric("stage2", "balanced_accuracy")(f)
    assert pooled.present() == ["MAINTAIN", "BRAKE"]
    assert pooled.value() == (1 / 2 + 1) / 2
    recall = get_metric("stage2", "action_recall")(f)
    assert [recall[a].value() for a in ACTIONS] == [1 / 2, None, 1.0, None]  # null without truth records


def test_unread_action_is_never_an_emergency_brake():
    pairs = [decision("EMERGENCY_BRAKE", None, 0), decision("EMERGENCY_BRAKE", "EMERGENCY_BRAKE", 1)]
    pairs += [
        decision("BRAKE", None, 2),
        decision("MAINTAIN", "EMERGENCY_BRAKE", 3),
        decision("MONITOR", None, 4),
    ]
    f = facts(pairs)
    assert value("eb_recall", f) == 1 / 2  # the unread truth-EB record is a miss
    assert value("phantom_brake_rate", f) == 1 / 3  # unread truth-non-EB records are not phantom brakes
    assert value("eb_precision", f) == 1 / 2
    assert value("action_read_rate", f) == 2 / 5
    assert get_metric("stage2", "confusion_matrix").fn(f) == [
        [0, 0, 0, 1, 0],
        [0, 0, 0, 0, 1],
        [0, 0, 0, 0, 1],
        [0, 0, 0, 1, 1],
    ]


def test_actions_are_read_from_degenerate_outputs():
    t = truth("decision", action="EMERGENCY_BRAKE")
    unclosed = "<think>[CONDITIONS] a pedestrian darts out. ACTION: EMERGENCY_BRAKE"
    closed = "<think>The pedestrian is close.</think>\nACTION: EMERGENCY_BRAKE"
    rows = [record_facts(t, unclosed), record_facts(t, closed)]
    assert [r.action_pred >= 0 for r in rows] == [False, True]  # inside an unclosed think: not read
    assert rows[0].rules == {"missing_answer", "unclosed_think", "tags_missing"}
    assert rows[1].rules == {"missing_answer", "tags_missing"}
    assert all(r.rules and not r.parsed for r in rows)
    f = Stage2Facts.from_rows(rows)
    assert value("action_accuracy", f) == 1 / 2
    assert value("eb_recall", f) == 1 / 2
    assert value("severity_error", f) == ((0 - 3) + (3 - 3)) / 2  # the unread one as MAINTAIN
    assert value("severity_error_read", f) == (3 - 3) / 1  # over the one read record
    assert value("degeneration_rate", f) == 2 / 2
    assert value("parse_rate", f) == 0 / 2


def test_eb_precision_without_predicted_eb_is_none():
    f = facts([decision("EMERGENCY_BRAKE", "BRAKE")])
    assert value("eb_precision", f) is None
    assert value("eb_recall", f) == 0 / 1
    assert value("phantom_brake_rate", f) is None  # no truth non-EB record


def test_counterfactual_is_scored_apart_from_decision():
    cf = truth("counterfactual", action="BRAKE")
    f = facts([decision("BRAKE", "BRAKE"), (cf, wrap(grammar.action("MAINTAIN")))])
    assert value("action_accuracy", f) == 1 / 1
    assert value("counterfactual_action_accuracy", f) == 0 / 1
    assert value("action_accuracy", f, "counterfactual") == 0 / 1


@pytest.mark.parametrize("seed", [0, 1])
def test_confusion_matrix_matches_scikit_learn(seed):
    rng = random.Random(seed)
    truths = [rng.choice(ACTIONS) for _ in range(200)]
    preds = [rng.choice([*ACTIONS, None]) for _ in range(200)]
    f = facts([decision(t, p, k) for k, (t, p) in enumerate(zip(truths, preds, strict=True))])
    expected = sk_confusion_matrix(truths, [p or "unread" for p in preds], labels=[*ACTIONS, "unread"])
    assert get_metric("stage2", "confusion_matrix").fn(f) == expected[: len(ACTIONS)].tolist()


@pytest.mark.parametrize(
    ("predicted", "truth_ttc", "ok"),
    [
        (3.6, 3.0, True),  # |3.6 - 3.0| = 0.6 = 0.2 * 3.0
        (3.7, 3.0, False),
        (2.4, 3.0, True),
        (math.inf, 3.0, False),
        (math.inf, math.inf, True),  # nothing closing, said so
        (99.0, math.inf, False),
        (None, 3.0, False),
        (None, math.inf, False),
    ],
)
def test_ttc_within_20pct(predicted, truth_ttc, ok):
    assert ttc_correct(predicted, truth_ttc) is ok


def test_q1_records():
    t = truth("approach_rate", closing_speed_mps=4.0, ttc_s=3.0, object_id="obj_00")
    f = facts(
        [(t, wrap(grammar.approach(4.0, 3.5))), (t, wrap(grammar.approach(4.0, 4.0))), (t, "TTC: 3.0 s")]
    )
    # the third is not well-formed (so it does not parse) but its TTC line is read: 3.0 is right
    assert value("ttc_within_20pct", f) == 2 / 3
    assert value("parse_rate", f) == 2 / 3


def test_q2_zone_f1_over_query_zones():
    t = truth("zone_grounding", query_zones=("F", "B"), zones={"F": ("vehicle", "0-5m", 3.0, "none")})
    out = wrap(
        "F: vehicle | 0-5m | 3.0m | none\nB: pedestrian | 0-5m | 2.0m | none\nL: vehicle | 0-5m | 1.0m | none"
    )
    f = facts([(t, out)])
    tp, fp, fn = 1, 1, 0  # L is not a query zone
    assert value("zone_f1", f) == 2 * tp / (2 * tp + fp + fn)


def test_q3_top1_and_tau_hand_computed():
    t = truth("threat_ranking", ranking=("F", "FL", "B"))
    f = facts(
        [(t, wrap(grammar.ranking(("F", "B", "FL")))), (t, wrap(grammar.ranking(("F",)))), (t, "nothing")]
    )
    assert value("top1_accuracy", f) == 2 / 3
    # (F, B, FL) vs (F, FL, B): 2 concordant, 1 discordant pair -> 1/3
    # (F,) completes to (F, B, FL), the unlisted zones in reverse truth order: 1/3 again
    # "nothing" is unread: the reverse order (B, FL, F), -1
    assert value("kendall_tau", f) == pytest.approx((1 / 3 + 1 / 3 - 1) / 3, abs=1e-12)


def test_truncated_ranking_earns_the_worst_completion():
    """The audit's case: only the right top zone of a five-zone truth scored 0.632 under v1.1."""
    truth_rank = ("F", "FL", "L", "RL", "B")
    # (F, B, RL, L, FL): F's 4 pairs concordant, the other 6 discordant: (4 - 6) / 10
    assert ranking_tau(("F",), truth_rank) == pytest.approx(-0.2, abs=1e-12)
    assert ranking_tau(truth_rank, truth_rank) == pytest.approx(1.0)
    # listing more of the right order only helps: (F, FL, B, RL, L): 7 concordant, 3 discordant
    assert ranking_tau(("F", "FL"), truth_rank) == pytest.approx(0.4, abs=1e-12)


def test_ranking_edge_cases():
    assert ranking_tau(("F",), ("F",)) is None  # one truth zone: tau undefined (Q3 is not asked)
    assert ranking_tau(None, ("F", "B")) == pytest.approx(-1.0)  # unread: the worst order
    assert ranking_tau((), ("F", "B")) == pytest.approx(-1.0)
    assert ranking_tau(("B", "F"), ("F", "B")) == pytest.approx(-1.0)
    assert ranking_tau(("F", "L", "B"), ("F", "B")) == pytest.approx(1.0)  # L is not a truth zone
    assert ranking_tau(("B", "F", "B"), ("F", "B")) == pytest.approx(
        -1.0
    )  # a repeat counts at its first place
    assert completed_order(("FL", "F", "FL"), ("F", "FL", "B", "R")) == ["FL", "F", "R", "B"]
    assert top1_correct((), ()) and not top1_correct(None, ()) and not top1_correct((), ("F",))
    # a one-zone truth record is left out of kendall_tau's denominator, not scored 0 or 1
    f = facts([(truth("threat_ranking", ranking=("F",)), wrap(grammar.ranking(("F",))))])
    assert value("kendall_tau", f) is None
    assert value("top1_accuracy", f) == 1.0


@pytest.mark.parametrize("seed", range(5))
def test_kendall_tau_matches_scipy(seed):
    rng = random.Random(seed)
    for _ in range(50):
        truth_rank = rng.sample(ZONES, rng.randint(2, 8))
        pred_rank = rng.sample(ZONES, rng.randint(0, 8))
        order = completed_order(pred_rank, truth_rank)
        position = {z: i for i, z in enumerate(order)}
        theirs = kendalltau(range(len(truth_rank)), [position[z] for z in truth_rank], variant="b").statistic
        assert ranking_tau(pred_rank, truth_rank) == pytest.approx(theirs, abs=1e-12)
        assert kendall_tau_b([1, 2, 2, 3], [1, 3, 2, 2]) == pytest.approx(
            kendalltau([1, 2, 2, 3], [1, 3, 2, 2], variant="b").statistic, abs=1e-12
        )


def test_not_well_formed_outputs_are_scored_not_dropped():
    t = truth("decision", action="BRAKE")
    f = facts(
        [(t, "ACTION: BRAKE"), (t, "<think>x</think><answer>ACTION: BRAKE"), (t, "<think>ACTION: BRAKE")]
    )
    assert value("action_accuracy", f) == 2 / 3  # content is scored apart from form
    assert value("parse_rate", f) == 0.0
    assert value("degeneration_rate", f) == 3 / 3


def test_metrics_own_their_scope():
    # Records of other question types never enter a metric's denominator, unmasked.
    f = facts([decision("BRAKE", "BRAKE"), (truth("uncertainty"), wrap("It is unclear."))])
    assert get_metric("stage2", "ttc_within_20pct")(f).value() is None
    assert get_metric("stage2", "top1_accuracy")(f).value() is None
    assert get_metric("stage2", "kendall_tau")(f).value() is None
    assert get_metric("stage2", "counterfactual_action_accuracy")(f).value() is None
    assert get_metric("stage2", "action_accuracy")(f).value() == 1 / 1
    for m in metrics_for("stage2"):
        # a matrix or a count (records of a kind, e.g. outcome_unscored) is never undefined
        if m.kind not in ("matrix", "count") and m.scope is not None and "uncertainty" not in m.scope:
            result = m(facts([(truth("uncertainty"), wrap("It is unclear."))]))
            parts = result.values() if isinstance(result, dict) else [result]
            assert all(part.value() is None for part in parts), m.name


def test_empty_input_gives_no_values():
    f = Stage2Facts.from_rows([])
    for m in metrics_for("stage2"):
        if m.kind == "matrix":
            assert m.fn(f) == [[0] * 5 for _ in range(4)]
        elif m.kind == "count":
            assert m.fn(f) == 0, m.name
        else:
            result = m(f)
            parts = result.values() if isinstance(result, dict) else [result]
            assert all(part.value() is None for part in parts), m.name


def test_action_record_without_action_truth_is_a_dataset_error():
    from moral_bench.errors import DatasetError

    with pytest.raises(DatasetError, match="s2-t-decision-0: truth_action must be one of"):
        record_facts(truth("decision", action=None), wrap(grammar.action("BRAKE")))
