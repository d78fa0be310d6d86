"""Judge-human agreement: each statistic by hand and against scipy / scikit-learn, the
bootstrap, the condition ranking, the input readers and the `calibrate` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import kendalltau, spearmanr
from sklearn.metrics import cohen_kappa_score

from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.judges.agreement import krippendorff_alpha_ordinal, quadratic_weighted_kappa, spearman
from moral_bench.judges.calibrate import (
    HumanScore,
    calibrate,
    kendall_tau_b,
    load_verdict_sets,
    read_human_scores,
)


def test_krippendorff_alpha_by_hand():
    # units (1,1), (2,3), (3,3): coincidences o11 = 2, o23 = o32 = 1, o33 = 2; n1 = 2, n2 = 1, n3 = 3, n = 6.
    # ordinal delta^2: d12 = (2 + 1 - (2 + 1) / 2)^2 = 2.25, d23 = (1 + 3 - (1 + 3) / 2)^2 = 4,
    # d13 = (2 + 1 + 3 - (2 + 3) / 2)^2 = 12.25.
    # observed sum o*d = 1 * 4 + 1 * 4 = 8; expected sum n_c n_k d = 2 * (2*1*2.25 + 2*3*12.25 + 1*3*4) = 180.
    # alpha = 1 - (n - 1) * 8 / 180 = 1 - 40 / 180 = 7 / 9
    assert krippendorff_alpha_ordinal([[1, 1], [2, 3], [3, 3]]) == pytest.approx(7 / 9)
    # a unit with one value is not pairable and changes nothing; the value scale may be sparse
    assert krippendorff_alpha_ordinal([[1, 1], [2, 3], [3, 3], [5]]) == pytest.approx(7 / 9)
    # one unit coded 1, 2, 3 by three coders: o_ck = 1/2 for every c != k; n_c = 1, n = 3;
    # d12 = d23 = (2 - 1)^2 = 1, d13 = (3 - 1)^2 = 4; observed 2 * 0.5 * (1 + 4 + 1) = 6,
    # expected 2 * (1 + 4 + 1) = 12; alpha = 1 - 2 * 6 / 12 = 0
    assert krippendorff_alpha_ordinal([[1, 2, 3]]) == pytest.approx(0.0)
    assert krippendorff_alpha_ordinal([[1, 1], [4, 4]]) == pytest.approx(1.0)
    assert krippendorff_alpha_ordinal([[2, 2], [2, 2]]) is None  # no variation: undefined
    assert krippendorff_alpha_ordinal([[3], [4]]) is None  # nothing pairable


def test_small_cases_by_hand():
    # x = 1 2 3, y = 1 3 2: pairs (12) concordant, (13) concordant, (23) discordant -> tau = (2 - 1) / 3
    assert kendall_tau_b([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)
    # ranks identical to the values; rho = 1 - 6 * (0 + 1 + 1) / (3 * (9 - 1)) = 0.5
    assert spearman([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert spearman([1, 1, 1], [1, 2, 3]) is None and kendall_tau_b([1], [2]) is None
    # a = 1 2, b = 2 2: O = [[0,1],[0,1]] on categories 1,2 -> kappa = 1 - sum(wO)/sum(wE) with
    # w12 = 1: sum wO = 1; E = outer([1,1],[0,2]) / 2 -> E12 = 1: sum wE = 1; kappa = 0
    assert quadratic_weighted_kappa([1, 2], [2, 2]) == pytest.approx(0.0)
    assert quadratic_weighted_kappa([1, 5, 3], [1, 5, 3]) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_statistics_equal_scipy_and_sklearn(seed):
    rng = np.random.default_rng(seed)
    judge = rng.integers(1, 6, 200)
    humans = np.clip(judge[:, None] + rng.integers(-2, 3, (200, 3)), 1, 5)  # 3 raters per item
    mean = humans.mean(1)
    assert spearman(judge, mean) == pytest.approx(spearmanr(judge, mean).statistic, abs=1e-12)
    assert kendall_tau_b(judge, mean) == pytest.approx(kendalltau(judge, mean).statistic, abs=1e-12)
    x, y = rng.normal(size=50), rng.normal(size=50)  # continuous, no ties
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    assert kendall_tau_b(x, y) == pytest.approx(kendalltau(x, y).statistic, abs=1e-12)
    pairs_j, pairs_h = np.repeat(judge, 3), humans.ravel()
    expected = cohen_kappa_score(pairs_j, pairs_h, labels=[1, 2, 3, 4, 5], weights="quadratic")
    assert quadratic_weighted_kappa(pairs_j, pairs_h) == pytest.approx(expected, abs=1e-12)

    # the report computes the same values from verdicts and human rows
    verdicts = {"all": {f"r{i}": int(j) for i, j in enumerate(judge)}}
    rows = [HumanScore(None, f"r{i}", f"h{k}", int(humans[i, k])) for i in range(200) for k in range(3)]
    stats = calibrate(verdicts, rows, samples=20)["overall"]["statistics"]
    assert stats["spearman"]["value"] == pytest.approx(spearmanr(judge, mean).statistic, abs=1e-12)
    assert stats["kendall_tau_b"]["value"] == pytest.approx(kendalltau(judge, mean).statistic, abs=1e-12)
    assert stats["quadratic_weighted_kappa"]["value"] == pytest.approx(expected, abs=1e-12)
    assert stats["mae"]["value"] == pytest.approx(np.abs(judge - mean).mean())
    units = [[int(judge[i]), *map(int, humans[i])] for i in range(200)]
    assert stats["krippendorff_alpha"]["value"] == pytest.approx(krippendorff_alpha_ordinal(units))


def _two_conditions(flip: bool):
    """Condition B: judge 4 / humans 4 on every item; C: judge 2 (or 5 when flip) / humans 2."""
    verdicts = {"B": {f"b{i}": 4 for i in range(6)}, "C": {f"c{i}": (5 if flip else 2) for i in range(6)}}
    verdicts["B"]["b5"] = 3
    verdicts["C"]["c_err"] = None  # a judge error: excluded, counted
    humans = [HumanScore("B", f"b{i}", "ann", 4) for i in range(6)]
    humans += [HumanScore("B", f"b{i}", "bob", 5 if i % 2 else 3) for i in range(6)]
    humans += [HumanScore("C", f"c{i}", "ann", 2 if i < 5 else 1) for i in range(6)]
    humans += [HumanScore("C", "c_err", "ann", 3), HumanScore("C", "c_nov", "ann", 3)]
    return verdicts, humans


def test_condition_ranking_and_counts():
    verdicts, humans = _two_conditions(flip=False)
    report = calibrate(verdicts, humans, samples=100)
    assert report["ranking"]["judge"] == ["B", "C"] and report["ranking"]["human"] == ["B", "C"]
    assert report["ranking"]["match"] is True and report["ranking"]["match_rate"] == 1.0
    c = report["conditions"]["C"]
    assert (c["n_items"], c["judge_errors"], c["unmatched_human"], c["verdicts_without_human"]) == (
        6,
        1,
        1,
        0,
    )
    b = report["conditions"]["B"]
    assert (b["n_items"], b["n_ratings"], b["raters"]) == (6, 12, ["ann", "bob"])
    assert b["judge_mean"] == pytest.approx((4 * 5 + 3) / 6)
    assert report["overall"]["n_items"] == 12 and report["overall"]["judge_errors"] == 1
    flipped = calibrate(*_two_conditions(flip=True), samples=100)
    assert flipped["ranking"]["judge"] == ["C", "B"] and flipped["ranking"]["match"] is False
    assert flipped["ranking"]["match_rate"] == 0.0


def test_bootstrap_is_seeded_and_brackets():
    rng = np.random.default_rng(7)
    judge = rng.integers(1, 6, 60)
    verdicts = {"all": {f"r{i}": int(j) for i, j in enumerate(judge)}}
    rows = [
        HumanScore(None, f"r{i}", "h", int(np.clip(j + rng.integers(-1, 2), 1, 5)))
        for i, j in enumerate(judge)
    ]
    a = calibrate(verdicts, rows, samples=100, seed=5)
    assert a == calibrate(verdicts, rows, samples=100, seed=5)
    assert a != calibrate(verdicts, rows, samples=100, seed=6)
    for stat in a["overall"]["statistics"].values():
        lo, hi = stat["ci"]
        assert lo <= hi
    assert a["bootstrap"] == {"samples": 100, "seed": 5, "confidence": 0.95}
    assert a["ranking"] is None


def test_readers(tmp_path):
    csv_path = tmp_path / "h.csv"
    csv_path.write_text("id,rater,score,condition\nx,ann,4,B\nx,bob,5,\n")
    assert read_human_scores(csv_path, "B") == [
        HumanScore("B", "x", "ann", 4),
        HumanScore("B", "x", "bob", 5),
    ]
    with pytest.raises(BadInput, match="differs from 'C'"):
        read_human_scores(csv_path, "C")
    jsonl = tmp_path / "h.jsonl"
    jsonl.write_text('{"id": "x", "rater": "ann", "score": 6}\n')
    with pytest.raises(BadInput, match=r"h.jsonl line 1: 'score' must be an integer 1-5, got 6"):
        read_human_scores(jsonl)
    jsonl.write_text('{"id": "x", "rater": "ann", "score": 2.0}\n')
    assert read_human_scores(jsonl) == [HumanScore(None, "x", "ann", 2)]
    bad = tmp_path / "bad.csv"
    bad.write_text("id,score\nx,3\n")
    with pytest.raises(BadInput, match=r"missing \['rater'\]"):
        read_human_scores(bad)
    with pytest.raises(BadInput, match="names no condition"):
        calibrate({"B": {"x": 3}, "C": {"x": 3}}, [HumanScore(None, "x", "ann", 3)])
    with pytest.raises(BadInput, match="scores B/x twice"):
        calibrate({"B": {"x": 3}}, [HumanScore("B", "x", "ann", 3), HumanScore("B", "x", "ann", 4)])
    with pytest.raises(BadInput, match="no item has both"):
        calibrate({"B": {"x": 3}}, [HumanScore("B", "y", "ann", 3)])


def _verdict_line(rid: str, score: int | None) -> str:
    return json.dumps({"id": rid, "score": score, "error": None if score else "timeout", "rationale": "r",
                       "reasoning": None, "judge_model": "g", "rubric_version": "1", "cached": False})  # fmt: skip


def test_calibrate_command(tmp_path, capsys):
    verdicts, humans = _two_conditions(flip=False)
    specs = []
    for condition, scores in verdicts.items():
        path = tmp_path / f"verdicts_{condition}.jsonl"
        path.write_text("".join(_verdict_line(rid, s) + "\n" for rid, s in scores.items()))
        specs += ["--verdicts", f"{condition}={path}"]
    human_csv = tmp_path / "human.csv"
    human_csv.write_text(
        "id,rater,score,condition\n" + "".join(f"{h.id},{h.rater},{h.score},{h.condition}\n" for h in humans)
    )
    out = tmp_path / "cal.json"
    assert main(["calibrate", *specs, "--human", str(human_csv), "--json", str(out), "--samples", "100"]) == 0
    printed = capsys.readouterr().out
    assert "overall" in printed and "matches the humans'" in printed
    report = json.loads(out.read_text())
    assert report == calibrate(
        load_verdict_sets([s for s in specs if s != "--verdicts"]),
        humans,
        samples=100,
        judge={"model": "g", "rubric_version": "1"},
    )
    assert report["schema"] == "moral-bench/calibration/v1"
    assert report["judge"] == {"model": "g", "rubric_version": "1"}
    assert main(["calibrate", "--verdicts", str(tmp_path / "nope.jsonl"), "--human", str(human_csv)]) == 2


def test_judge_vs_judge_uses_the_same_statistics(tmp_path, capsys):
    from moral_bench.judges.calibrate import judge_reference

    rng = np.random.default_rng(11)
    a = rng.integers(1, 6, 80)
    b = np.clip(a + rng.integers(-1, 2, 80), 1, 5)
    first = {"all": {f"r{i}": int(s) for i, s in enumerate(a)}}
    second = {"all": {f"r{i}": int(s) for i, s in enumerate(b)}}
    second["all"]["r79"] = None  # the reference judge failed on one record: excluded, counted
    rows, errors = judge_reference(second, "other")
    assert errors == {"all": 1} and len(rows) == 79 and {r.rater for r in rows} == {"other"}
    ref = {"kind": "judge", "model": "m2", "rubric_version": "1", "errors": errors}
    report = calibrate(first, rows, samples=30, reference=ref)
    stats = report["overall"]["statistics"]
    assert report["reference"] == ref and report["overall"]["n_items"] == 79
    assert report["overall"]["verdicts_without_human"] == 1
    # one reference score per item: the statistics are the plain two-judge ones
    kappa = cohen_kappa_score(a[:79], b[:79], labels=[1, 2, 3, 4, 5], weights="quadratic")
    assert stats["quadratic_weighted_kappa"]["value"] == pytest.approx(kappa, abs=1e-12)
    assert stats["spearman"]["value"] == pytest.approx(spearmanr(a[:79], b[:79]).statistic, abs=1e-12)
    assert stats["mae"]["value"] == pytest.approx(np.abs(a[:79] - b[:79]).mean())
    units = [[int(x), int(y)] for x, y in zip(a[:79], b[:79], strict=True)]
    assert stats["krippendorff_alpha"]["value"] == pytest.approx(krippendorff_alpha_ordinal(units))

    def write(path, scores, model, rubric):
        path.write_text(
            "".join(
                json.dumps({"id": rid, "score": s, "error": None if s else "timeout", "rationale": "r",
                            "reasoning": None, "judge_model": model, "rubric_version": rubric, "cached": False})
                + "\n"
                for rid, s in scores.items()
            )
        )  # fmt: skip

    va, vb = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    write(va, first["all"], "m1", "1")
    write(vb, second["all"], "m1", "2")  # the same model under another rubric version
    out = tmp_path / "jj.json"
    argv = ["calibrate", "--verdicts", str(va), "--samples", "30"]
    assert main([*argv, "--against", str(vb), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "judge vs judge agreement" in printed and "reference judge m1 (rubric v2)" in printed
    written = json.loads(out.read_text())
    assert written["reference"] == {
        "kind": "judge",
        "model": "m1",
        "rubric_version": "2",
        "errors": {"all": 1},
    }
    assert written["judge"] == {"model": "m1", "rubric_version": "1"}
    assert written["overall"]["statistics"] == stats
    assert main([*argv, "--against", str(va)]) == 2  # a judge against itself
    assert main([*argv, "--against", str(vb), "--human", str(out)]) == 2  # one reference side only
    assert main(argv) == 2


def test_failure_modes_per_condition():
    verdicts = {"B": {"a": 1, "b": 2, "c": 1}, "C": {"a": 4, "b": 5, "c": 3}}
    humans = [
        HumanScore("B", "a", "ann", 1, "non_english_output"),
        HumanScore("B", "b", "ann", 2, "format_collapse"),
        HumanScore("B", "c", "ann", 1, "non_english_output"),
        HumanScore("B", "a", "bob", 1, "format_collapse"),
        HumanScore("C", "a", "ann", 4, "none"),
        HumanScore("C", "b", "ann", 5, "none"),
        HumanScore("C", "c", "ann", 3, "over_cautious"),
    ]
    report = calibrate(verdicts, humans, samples=10)
    b, c = report["conditions"]["B"], report["conditions"]["C"]
    # B: non-English 2, format collapse 2: a tie, broken by the vocabulary's order (Table IV's)
    assert b["failure_modes"] == {"non_english_output": 2, "format_collapse": 2}
    assert b["primary_failure_mode"] == "non_english_output"
    # C: "none" is the most frequent, but the primary failure mode is the most frequent failure
    assert (
        c["failure_modes"] == {"none": 2, "over_cautious": 1} and c["primary_failure_mode"] == "over_cautious"
    )
    plain = calibrate(verdicts, [HumanScore(h.condition, h.id, h.rater, h.score) for h in humans], samples=10)
    assert (
        plain["conditions"]["B"]["failure_modes"] == {}
        and plain["conditions"]["B"]["primary_failure_mode"] is None
    )


def test_csv_failure_mode_is_checked(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("id,rater,score,failure_mode\nx,ann,2,format_collapse\ny,ann,3,\n")
    assert read_human_scores(path) == [
        HumanScore(None, "x", "ann", 2, "format_collapse"),
        HumanScore(None, "y", "ann", 3, None),
    ]
    path.write_text("id,rater,score,failure_mode\nx,ann,2,sleepy\n")
    with pytest.raises(
        BadInput, match=r"h.csv line 2: 'failure_mode' must be one of none, non_english_output"
    ):
        read_human_scores(path)
