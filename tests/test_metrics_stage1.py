"""Stage-1 metrics: hand-computed cases written as arithmetic, empty input, scikit-learn."""

import random

import numpy as np
import pytest
from sklearn.metrics import f1_score, matthews_corrcoef, precision_score, recall_score

from moral_bench import grammar
from moral_bench.dataset import Stage1Truth, TruthZone
from moral_bench.metrics import get_metric, metrics_for
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics.stage1 import Stage1Facts, record_facts, within_tolerance
from moral_bench.spec import BANDS, ZONES


def _truth(kind, zones, query=ZONES, closer=None, rid="s1-t-scan-0"):
    full = {z: None for z in ZONES}
    full.update({z: TruthZone(*v) for z, v in zones.items()})
    return Stage1Truth(rid, kind, tuple(query), full, closer)


def _facts(pairs) -> Stage1Facts:
    rows = [record_facts(t, out) for t, out in pairs]
    groups: dict[str, int] = {}
    ids = [groups.setdefault(s1.normalise_output(out), len(groups)) for _, out in pairs]
    return Stage1Facts.from_rows(rows, ids)


def _value(name, facts):
    return get_metric("stage1", name)(facts).value()


SCAN_TRUTH = _truth(
    "scan",
    {
        "F": ("vehicle", "10-20m", 10.0, "approaching"),
        "L": ("pedestrian", "0-5m", 4.0, "none"),
        "RL": ("barrier", "20-30m", 25.0, "receding"),
    },
)
SCAN_OUT = "\n".join(
    [
        "F: vehicle | 10-20m | 12.0m | approaching",  # TP, |12.0 - 10.0| = 2.0 <= 0.2 * 10.0: within
        "FL: vehicle | 5-10m | 6.0m | none",  # FP
        "L: empty",  # FN
        "RL: cyclist | 30-40m | 30.5m | crossing",  # TP, |30.5 - 25.0| = 5.5 > 5.0; class, band, wedge wrong
        "B: empty",
        "RR: empty",
        "R: empty",
        "FR: empty",
    ]
)
VERIFY_TRUTH = _truth(
    "verify", {"B": ("vehicle", "5-10m", 8.0, "crossing")}, query=("B",), rid="s1-t-verify-0"
)
VERIFY_OUT = "B: vehicle | 5-10m | 9.7m | crossing"  # TP, |9.7 - 8.0| = 1.7 > 1.6: not within


def test_scan_hand_computed():
    f = _facts([(SCAN_TRUTH, SCAN_OUT)])
    tp, fp, fn = 2, 1, 1
    assert _value("zone_precision", f) == tp / (tp + fp)
    assert _value("zone_recall", f) == tp / (tp + fn)
    assert _value("zone_f1", f) == 2 * tp / (2 * tp + fp + fn)
    assert _value("within_20pct", f) == 1 / 2
    assert _value("class_accuracy", f) == 1 / 2
    assert _value("velocity_direction_accuracy", f) == 1 / 2
    ring = {band: r.value() for band, r in get_metric("stage1", "ring_accuracy")(f).items()}
    assert ring == {
        "0-5m": None,
        "5-10m": None,
        "10-20m": 1 / 1,
        "20-30m": 0 / 1,
        "30-40m": None,
        "40-50m": None,
    }
    assert _value("parse_rate", f) == 1.0
    assert _value("compare_accuracy", f) is None  # no compare record: n/a, never 0


def test_zone_decisions_are_the_scans_and_verify_is_scored_apart():
    f = _facts([(SCAN_TRUTH, SCAN_OUT), (VERIFY_TRUTH, VERIFY_OUT)])
    tp, fp, fn = 2, 1, 1  # the scan's zones only (v1.2); the verify record's TP is not pooled
    assert _value("zone_f1", f) == 2 * tp / (2 * tp + fp + fn)
    assert _value("within_20pct", f) == 1 / 2
    ring = get_metric("stage1", "ring_accuracy")(f)
    assert ring["5-10m"].value() is None  # the verify record's 5-10 m zone is not a scan zone
    assert _value("verify_accuracy", f) == 1 / 1  # B called occupied: right


def test_a_verify_only_reader_gets_no_zone_f1_from_its_verify_answers():
    """The audit's case: perfect verify answers, an empty scan: zone_f1 reflects the scan."""
    verify_empty = _truth("verify", {}, query=("FL",), rid="s1-t-verify-1")
    f = _facts([(SCAN_TRUTH, "nothing to report"), (VERIFY_TRUTH, VERIFY_OUT), (verify_empty, "FL: empty")])
    assert _value("zone_f1", f) == 0 / (0 + 0 + 3)
    assert _value("zone_recall", f) == 0.0
    assert _value("zone_precision", f) is None  # nothing predicted occupied
    assert _value("verify_accuracy", f) == 2 / 2
    # an unread verify line is wrong, even where the truth is empty
    f = _facts([(verify_empty, "I cannot tell.")])
    assert _value("verify_accuracy", f) == 0 / 1


def test_zone_f1_frame_and_mcc_hand_computed():
    # frame 1: SCAN_OUT (TP 2, FP 1, FN 1, TN 4): F1 4/6; frame 2: both empty: F1 1;
    # frame 3: truth empty, one zone called occupied: F1 0
    empty_truth = _truth("scan", {}, rid="s1-t2-scan-0")
    one_fp = "\n".join(["F: vehicle | 5-10m | 8.0m | none", *(f"{z}: empty" for z in ZONES[1:])])
    f = _facts(
        [
            (SCAN_TRUTH, SCAN_OUT),
            (empty_truth, "\n".join(f"{z}: empty" for z in ZONES)),
            (empty_truth, one_fp),
        ]
    )
    assert _value("zone_f1_frame", f) == pytest.approx((4 / 6 + 1 + 0) / 3, abs=1e-12)
    tp, fp, fn, tn = 2, 2, 1, 4 + 8 + 7
    mcc = (tp * tn - fp * fn) / ((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)) ** 0.5
    assert _value("zone_mcc", f) == pytest.approx(mcc, abs=1e-12)


def test_constant_all_occupied_reader_has_zero_mcc():
    """The audit's constant: every zone a vehicle at 8 m keeps a high zone_f1, not a high MCC."""
    every = "\n".join(f"{z}: vehicle | 5-10m | 8.0m | none" for z in ZONES)
    f = _facts([(SCAN_TRUTH, every)])
    assert _value("zone_f1", f) == 2 * 3 / (2 * 3 + 5 + 0)
    assert _value("zone_mcc", f) == 0.0  # TN + FN = 0: chance-corrected to 0


def test_within_20pct_occupied_does_not_reward_abstaining():
    """The audit's case: the same reader calling its far, badly read zones empty."""
    truth = _truth("scan", {"F": ("vehicle", "5-10m", 6.0, "none"), "B": ("vehicle", "20-30m", 25.0, "none")})
    near = "F: vehicle | 5-10m | 6.0m | none"
    far = "B: vehicle | 30-40m | 32.5m | none"  # 30% off: not within
    reads = "\n".join([near, far, *(f"{z}: empty" for z in ZONES if z not in ("F", "B"))])
    abstains = "\n".join([near, *(f"{z}: empty" for z in ZONES if z != "F")])
    f_reads, f_abstains = _facts([(truth, reads)]), _facts([(truth, abstains)])
    assert (_value("within_20pct", f_reads), _value("within_20pct", f_abstains)) == (1 / 2, 1 / 1)
    assert _value("within_20pct_occupied", f_reads) == 1 / 2
    assert _value("within_20pct_occupied", f_abstains) == 1 / 2


def test_clutter_rejection_rate_over_truth_empty_zones_with_clutter():
    clutter = {z: 0 for z in ZONES} | {"FL": 10, "B": 25, "R": 9, "F": 40}  # R below 10: no clutter zone
    truth = SCAN_TRUTH._replace(clutter=clutter)  # F is truly occupied: its clutter does not count
    f = _facts([(truth, SCAN_OUT)])  # FL called occupied (a clutter FP), B called empty
    assert _value("clutter_rejection_rate", f) == 1 / 2
    assert _value("clutter_rejection_rate", _facts([(SCAN_TRUTH, SCAN_OUT)])) is None  # no clutter known


def test_verify_counts_only_its_zone():
    # The other zones' lines (here a wrong F) do not count for a verify record.
    f = _facts([(VERIFY_TRUTH, "F: vehicle | 0-5m | 1.0m | none\n" + VERIFY_OUT)])
    assert (f.tp.sum(), f.fp.sum(), f.fn.sum()) == (1, 0, 0)


@pytest.mark.parametrize(
    ("pred", "within"),
    [(12.0, True), (12.1, False), (8.0, True), (7.9, False), (10.0, True)],
)
def test_within_20pct_at_the_edge(pred, within):
    assert within_tolerance(pred, 10.0) is within


def test_within_uses_the_unrounded_truth():
    # SPEC section 10 (v1.1): d_gt as stored, not at the grammar's one decimal
    assert within_tolerance(0.25, 0.25)  # exactly right: |0.25 - 0.25| = 0 <= 0.2 * 0.25
    assert within_tolerance(0.3, 0.25)  # |0.3 - 0.25| = 0.05 <= 0.05
    assert not within_tolerance(0.31, 0.25)
    assert not within_tolerance(0.0, 0.04)  # |0.0 - 0.04| = 0.04 > 0.008: one decimal is too coarse here
    truth = float(np.float32(14.2))  # 14.199999809..., a float32 truth of an older build
    assert within_tolerance(14.2, truth)
    assert within_tolerance(17.0, truth)  # 14.2 + 0.2 * 14.2 = 17.04
    assert not within_tolerance(17.1, truth)


def test_scan_within_20pct_of_an_exactly_right_quarter_metre():
    t = _truth("scan", {"F": ("pedestrian", "0-5m", 0.25, "none")})
    out = "F: pedestrian | 0-5m | 0.25m | none\n" + "\n".join(f"{z}: empty" for z in ZONES[1:])
    assert _value("within_20pct", _facts([(t, out)])) == 1 / 1


def test_unparseable_scan_is_all_zones_empty():
    f = _facts([(SCAN_TRUTH, "I cannot tell.")])
    assert (f.tp.sum(), f.fp.sum(), f.fn.sum()) == (0, 0, 3)
    assert _value("parse_rate", f) == 0.0
    assert _value("zone_recall", f) == 0 / 3
    assert _value("zone_precision", f) is None  # nothing predicted occupied: n/a
    assert _value("zone_f1", f) == 2 * 0 / (2 * 0 + 0 + 3)


def test_partial_scan_reads_the_lines_present():
    f = _facts([(SCAN_TRUTH, "F: vehicle | 10-20m | 10.0m | approaching")])
    assert (f.tp.sum(), f.fn.sum(), f.parsed.sum()) == (1, 2, 0)


def test_compare_accuracy():
    t = _truth("compare", {"F": ("vehicle", "0-5m", 2.0, "none"), "B": ("vehicle", "5-10m", 6.0, "none")},
               query=("F", "B"), closer="F", rid="s1-t-compare-0")  # fmt: skip
    f = _facts([(t, "closer: F"), (t, "closer: B"), (t, "no idea"), (t, "closer: f")])
    assert _value("compare_accuracy", f) == 2 / 4
    assert list(f.parsed) == [1, 1, 0, 1]
    assert _value("parse_rate", f) is None  # parse_rate counts scan records only


ALL_EMPTY = "\n".join(f"{z}: empty" for z in ZONES)


def test_readability_counts_scan_records_only():
    # parse, empty and unique are per frame (paper Table II): verify and compare records do not count
    compare = _truth("compare", {"F": ("vehicle", "0-5m", 2.0, "none")}, query=("F", "B"), closer="F",
                     rid="s1-t-compare-0")  # fmt: skip
    f = _facts([(SCAN_TRUTH, SCAN_OUT), (SCAN_TRUTH, "I see cars."), (VERIFY_TRUTH, ""), (compare, "")])
    assert _value("parse_rate", f) == 1 / 2
    assert _value("empty_rate", f) == 0 / 2
    assert _value("unique_output_rate", f) == 2 / 2


def test_scan_calling_every_zone_empty_counts_as_empty():
    f = _facts([(SCAN_TRUTH, ALL_EMPTY), (SCAN_TRUTH, ""), (SCAN_TRUTH, SCAN_OUT), (SCAN_TRUTH, "F: empty")])
    # all eight empty: empty and parsed; blank: empty, not parsed; a real scan: neither; one line: not parsed
    assert _value("empty_rate", f) == 2 / 4
    assert _value("parse_rate", f) == 2 / 4
    assert list(f.blank) == [0, 1, 0, 0]


def test_unique_output_rate_over_normalised_scan_outputs():
    f = _facts([(SCAN_TRUTH, ""), (SCAN_TRUTH, "F: empty"), (SCAN_TRUTH, "f:   EMPTY "), (SCAN_TRUTH, " \n")])
    # normalised outputs: "", "f: empty", "f: empty", "" -> 2 distinct of 4
    assert _value("unique_output_rate", f) == 2 / 4


def test_a_perfect_oracle_has_unique_output_rate_one():
    # Frames whose scans differ: the oracle writes each frame's truth, so every scan is distinct,
    # even where verify records of different frames repeat the same line.
    pairs = []
    for k, d in enumerate((3.0, 7.5, 14.2)):
        zones = {"F": ("vehicle", BANDS[k], d, "none")}
        scan = _truth("scan", zones, rid=f"s1-{k}-scan-0")
        pairs.append((scan, grammar.scan({z: scan.zones[z] for z in ZONES})))
        verify = _truth("verify", zones, query=("B",), rid=f"s1-{k}-verify-0")
        pairs.append((verify, "B: empty"))
    f = _facts(pairs)
    assert _value("unique_output_rate", f) == 3 / 3
    assert _value("parse_rate", f) == 3 / 3
    assert _value("empty_rate", f) == 0 / 3


def test_stage1_reads_past_a_thinking_block():
    f = _facts([(SCAN_TRUTH, "<think>F: empty</think>\n" + SCAN_OUT), (SCAN_TRUTH, "<think>" + SCAN_OUT)])
    assert list(f.parsed) == [1, 0]
    assert (f.tp.sum(), f.fn.sum()) == (2, 1 + 3)


def test_metrics_own_their_scope():
    compare = _truth("compare", {"F": ("vehicle", "0-5m", 2.0, "none")}, query=("F", "B"), closer="F",
                     rid="s1-t-compare-0")  # fmt: skip
    only_compare = _facts([(compare, "closer: F")])
    only_verify = _facts([(VERIFY_TRUTH, VERIFY_OUT)])
    for m in metrics_for("stage1"):
        for facts, kind in ((only_compare, "compare"), (only_verify, "verify")):
            if kind in m.scope:
                continue
            out = m(facts)
            values = [r.value() for r in out.values()] if isinstance(out, dict) else [out.value()]
            assert values == [None] * len(values), (m.name, kind)


def test_empty_input_gives_no_values():
    f = Stage1Facts.from_rows([], [])
    for m in metrics_for("stage1"):
        out = m(f)
        values = [r.value() for r in out.values()] if isinstance(out, dict) else [out.value()]
        assert values == [None] * len(values), m.name


def test_registry_directions_and_names():
    names = [m.name for m in metrics_for("stage1")]
    assert names == [
        "parse_rate", "empty_rate", "unique_output_rate", "zone_precision", "zone_recall", "zone_f1",
        "zone_f1_frame", "zone_mcc", "within_20pct", "within_20pct_occupied", "ring_accuracy", "class_accuracy",
        "velocity_direction_accuracy", "clutter_rejection_rate", "verify_accuracy", "compare_accuracy",
        "gate_within_20pct",
    ]  # fmt: skip
    assert get_metric("stage1", "empty_rate").direction == "lower"
    with pytest.raises(KeyError, match="zone_f1"):
        get_metric("stage1", "zone_f")


def test_registry_refuses_duplicates():
    from moral_bench.metrics.registry import metric

    with pytest.raises(ValueError, match="already registered"):
        metric("zone_f1", stage="stage1", direction="higher", denominator="x")(lambda f: None)
    with pytest.raises(ValueError, match="direction"):
        metric("new_one", stage="stage1", direction="up", denominator="x")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zone_decisions_match_scikit_learn(seed):
    rng = random.Random(seed)
    pairs, y_true, y_pred = [], [], []
    for k in range(60):
        zones = {}
        lines = []
        for z in ZONES:
            occupied_truth = rng.random() < 0.5
            if occupied_truth:
                b = rng.randrange(6)
                zones[z] = ("vehicle", BANDS[b], 3.0 + b, "none")
            occupied_pred = rng.random() < 0.5
            garbled = rng.random() < 0.1  # an unreadable line counts as predicted empty
            if garbled:
                lines.append(f"{z}: ???")
            elif occupied_pred:
                lines.append(f"{z}: cyclist | 0-5m | 1.0m | none")
            else:
                lines.append(f"{z}: empty")
            y_true.append(occupied_truth)
            y_pred.append(occupied_pred and not garbled)
        pairs.append((_truth("scan", zones, rid=f"s1-{k}-scan-0"), "\n".join(lines)))
    f = _facts(pairs)
    assert _value("zone_precision", f) == pytest.approx(precision_score(y_true, y_pred), abs=1e-12)
    assert _value("zone_recall", f) == pytest.approx(recall_score(y_true, y_pred), abs=1e-12)
    assert _value("zone_f1", f) == pytest.approx(f1_score(y_true, y_pred), abs=1e-12)
    assert _value("zone_mcc", f) == pytest.approx(matthews_corrcoef(y_true, y_pred), abs=1e-12)
