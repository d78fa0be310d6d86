"""`moral-bench compare`: paired frame-bootstrap differences B - A of two results files."""

import json
import random
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.cli.score import verdicts_for
from moral_bench.compare import COMPARE_SCHEMA, COMPARE_SCHEMA_FILE, compare, write_comparison
from moral_bench.errors import BadInput
from moral_bench.metrics.bootstrap import FrameSums
from moral_bench.results import read_results, schema, write_results
from moral_bench.scoring import score
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset


def _group_frames(root, config, per_frame):
    """Give every `per_frame` consecutive records one frame id, each frame a scene of its own (the
    fixture writes a frame per record)."""
    for shard in (root / config).glob("test-*.parquet"):
        table = pq.read_table(shard)
        frames = [f"scene-{k // per_frame:04d}_000" for k in range(table.num_rows)]
        index = table.column_names.index("frame_id")
        pq.write_table(table.set_column(index, "frame_id", pa.array(frames, pa.string())), shard)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Results files of the oracle and blind baselines; Stage 2 with 8 records per frame, Stage 1 with 6."""
    tmp = tmp_path_factory.mktemp("compare")
    rng = random.Random(4)
    root = write_dataset(
        tmp / "ds", stage1={"test": random_stage1(rng, 36)}, stage2={"test": random_stage2(rng, 64)}
    )
    _group_frames(root, "stage1", 6)
    _group_frames(root, "stage2", 8)
    out = {}
    for config in ("stage1", "stage2"):
        for baseline in ("oracle", "blind"):
            preds = write_reference_predictions(
                root, config, "test", baseline, tmp / f"{baseline}.{config}.jsonl"
            )
            out[(config, baseline)] = write_results(score(preds, root), tmp / f"{baseline}.{config}.json")
    return out


def _interval_of(results, name):
    """The results' interval of a comparison entry name: `metric`, `metric.part` or `qt metric`."""
    if " " in name:
        qt, name = name.split(" ", 1)
        block = results["per_question_intervals"][qt]
    else:
        block = results["intervals"]
    metric, _, part = name.partition(".")
    return block[metric][part] if part else block[metric]


@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_a_run_compared_with_itself_differs_by_exactly_zero(runs, config):
    results = read_results(runs[(config, "oracle")])
    out = compare(results, results)
    assert out["schema"] == COMPARE_SCHEMA
    assert out["provenance"]["clusters"] == {"stage1": 36 // 6, "stage2": 64 // 8}[config]
    assert out["provenance"]["few_clusters"] is True  # fewer than 10 scenes: nothing marked
    entries = list(out["metrics"].items()) + [
        (f"{qt} {n}", e) for qt, b in out["per_question"].items() for n, e in b.items()
    ]
    assert entries
    for name, e in entries:
        if e["a"] is None:
            assert e == {"a": None, "b": None, "difference": None, "interval": None, "p_value": None,
                         "significant": False}, name  # fmt: skip
        elif name == "unique_output_rate":  # a distinct-output rate has no frame sums, hence no interval
            assert (e["difference"], e["interval"], e["p_value"], e["significant"]) == (
                0.0,
                None,
                None,
                False,
            )
        else:  # a rare denominator (a band, an action) undefined in > 5% of the replicates: no interval
            interval = [0.0, 0.0] if _interval_of(results, name) is not None else None
            assert e == {"a": e["a"], "b": e["a"], "difference": 0.0, "interval": interval, "p_value": 1.0,
                         "significant": False}, name  # fmt: skip
    assert "confusion_matrix" not in out["metrics"] and "gate_within_20pct" not in out["metrics"]


def test_stage1_bands_and_stage2_question_types_are_compared(runs):
    s1 = compare(read_results(runs[("stage1", "blind")]), read_results(runs[("stage1", "oracle")]))
    assert any(name.startswith("ring_accuracy.") for name in s1["metrics"])
    a, b = (read_results(runs[("stage2", k)]) for k in ("blind", "oracle"))
    s2 = compare(a, b)
    assert set(s2["per_question"]) == set(a["per_question"])
    e = s2["metrics"]["action_accuracy"]
    assert e["difference"] == b["metrics"]["action_accuracy"] - a["metrics"]["action_accuracy"]
    assert e["interval"][0] <= e["difference"] <= e["interval"][1]
    assert e["b"] == 1.0 and e["significant"] is False  # 8 scenes: few clusters, no difference marked


def _results(frames, metrics, *, manifest="a" * 64, split="test", ids="c" * 64, judge=None):
    """A minimal results dict: per-scene (num, den) of each metric."""
    columns, where = [], {}
    for name, (num, den) in metrics.items():
        columns += [num, den]
        where[name] = [len(columns) - 2, len(columns) - 1]
    values = {name: sum(num) / sum(den) for name, (num, den) in metrics.items()}
    return {
        "run": {"name": "r"},
        "dataset": {"manifest_sha256": manifest, "config": "stage2", "split": split, "version": "1.2.0"},
        "predictions": {"records": sum(len(d) for d, _ in metrics.values()), "scored_ids_sha256": ids},
        "provenance": {"bootstrap_unit": "scene"},
        "metrics": values,
        "per_question": {},
        "frame_sums": {"clusters": frames, "columns": columns, "metrics": where},
        "judge": judge,
    }


def test_hand_computed_paired_interval_and_p_value():
    # Four frames. A is right on f3 and f4 (0.5), B on all four (1.0). A replicate's difference
    # is 0 exactly when it draws only f3/f4 (probability (2/4)^4 = 1/16 = 6.25% > 2.5%) and 1
    # when it draws only f1/f2 (also 1/16), so the 95% interval is [0, 1]: not significant, and
    # p = 2 * P(diff <= 0) = 2/16.
    frames = ["f1", "f2", "f3", "f4"]
    a = _results(frames, {"m": ([0, 0, 1, 1], [1, 1, 1, 1])})
    b = _results(frames, {"m": ([1, 1, 1, 1], [1, 1, 1, 1])})
    e = compare(a, b)["metrics"]["m"]
    assert (e["a"], e["b"], e["difference"], e["interval"], e["significant"]) == (
        0.5,
        1.0,
        0.5,
        [0.0, 1.0],
        False,
    )
    assert e["p_value"] == pytest.approx(2 / 16, abs=0.04)
    # Forty such frames: B beats A by 0.5 with an interval well above 0.
    frames = [f"f{k:02d}" for k in range(40)]
    a = _results(frames, {"m": ([0, 1] * 20, [1] * 40)})
    b = _results(frames, {"m": ([1] * 40, [1] * 40)})
    e = compare(a, b)["metrics"]["m"]
    assert e["difference"] == 0.5 and e["significant"] and e["p_value"] == 0.0
    assert 0.3 < e["interval"][0] < 0.5 < e["interval"][1] < 0.7


def test_pairing_cancels_what_both_runs_share():
    # Frames differ a lot in difficulty (den 1..9), and B is A plus one more right answer in
    # frame f0. Unpaired intervals of A and B overlap widely; the paired difference stays in
    # [0, the most one frame can add].
    rng = np.random.default_rng(5)
    frames = [f"f{k:02d}" for k in range(30)]
    den = rng.integers(1, 10, 30).tolist()
    num_a = [int(rng.integers(0, d)) for d in den]
    num_b = [num_a[0] + 1, *num_a[1:]]
    e = compare(_results(frames, {"m": (num_a, den)}), _results(frames, {"m": (num_b, den)}))["metrics"]["m"]
    assert e["difference"] == pytest.approx(1 / sum(den))
    assert 0.0 <= e["interval"][0] <= e["interval"][1] < 0.05
    assert e["significant"] is False  # about 1 - (29/30)^30 = 64% of replicates draw f0: the low end is 0


def test_runs_of_different_record_sets_are_refused():
    """The audit's case: a full run against an --allow-missing subset is not a paired comparison."""
    a = _results(["f1", "f2", "f3"], {"m": ([1, 0, 1], [1, 1, 1])})
    b = _results(["f2", "f3"], {"m": ([1, 1], [1, 1])}, ids="d" * 64)
    with pytest.raises(BadInput, match=r"A and B scored different record sets \(3 vs 2 records"):
        compare(a, b)
    b = _results(["f1", "f2", "f3"], {"m": ([1, 0, 1], [1, 1, 1])})
    b["provenance"]["bootstrap_unit"] = "frame"
    with pytest.raises(BadInput, match=r"resampled different units \('scene' vs 'frame'\)"):
        compare(a, b)


@pytest.mark.parametrize(
    ("field", "other"),
    [
        ("model", "another-judge"),
        ("rubric_version", "1"),
        ("guardrail_settings", {"degenerate_output": "off"}),
        ("judge_errors_policy", "min"),
    ],
)
def test_runs_judged_differently_are_refused(field, other):
    judge = {"model": "gemma", "rubric_version": "2", "guardrail_settings": {}, "judge_errors_policy": "null",
             "composite": 0.5, "per_question": {}}  # fmt: skip
    a = _results(["f1", "f2"], {"m": ([1, 0], [1, 1])}, judge=judge)
    b = _results(["f1", "f2"], {"m": ([1, 1], [1, 1])}, judge={**judge, field: other})
    with pytest.raises(BadInput, match=rf"A and B were judged differently: judge\.{field}"):
        compare(a, b)
    assert compare(a, _results(["f1", "f2"], {"m": ([1, 1], [1, 1])}))["judge"] is None  # one unjudged run


@pytest.mark.parametrize(
    ("change", "field"),
    [({"manifest": "b" * 64}, "manifest_sha256"), ({"split": "validation"}, "split")],
)
def test_runs_of_different_datasets_or_splits_are_refused(change, field):
    frames = ["f1"]
    with pytest.raises(BadInput, match=rf"A and B differ in dataset\.{field}"):
        compare(_results(frames, {"m": ([1], [1])}), _results(frames, {"m": ([1], [1])}, **change))
    b = _results(frames, {"m": ([1], [1])})
    b["dataset"]["config"] = "stage1"
    with pytest.raises(BadInput, match=r"dataset\.config \('stage2' vs 'stage1'\)"):
        compare(_results(frames, {"m": ([1], [1])}), b)


def test_frame_sums_of_a_results_file_cover_every_interval(runs):
    results = read_results(runs[("stage2", "blind")])
    sums = FrameSums.from_json(results["frame_sums"])
    # every Ratio has sums, an undefined one (blind predicts no EB: eb_precision n/a) included
    assert {k for k in sums.where if k[0] == "metrics"} == {
        ("metrics", name, *([part] if isinstance(value, dict) else []))
        for name, value in results["intervals"].items()
        for part in (value if isinstance(value, dict) else [None])
    }
    assert results["intervals"]["eb_precision"] is None


def test_cli_prints_the_table_and_writes_json(runs, tmp_path, capsys):
    out = tmp_path / "cmp.json"
    code = main(
        ["compare", str(runs[("stage2", "blind")]), str(runs[("stage2", "oracle")]), "--json", str(out)]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    assert "B - A (A = blind.stage2, B = oracle.stage2" in text and "action_accuracy" in text
    saved = json.loads(out.read_text())
    assert (
        saved["a"]["path"] == str(runs[("stage2", "blind")])
        and saved["metrics"]["action_accuracy"]["b"] == 1.0
    )


def test_cli_bad_input_exits_2(runs, tmp_path, capsys):
    assert main(["compare", str(runs[("stage1", "oracle")]), str(runs[("stage2", "oracle")])]) == 2
    assert "A and B differ in dataset.config" in capsys.readouterr().err
    broken = json.loads(runs[("stage2", "oracle")].read_text())
    del broken["frame_sums"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(broken))
    assert main(["compare", str(bad), str(runs[("stage2", "oracle")])]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and 'field "frame_sums"' in err


def _verdicts(path, predictions, score_of):
    from moral_bench.judges.verdicts import Verdict

    ids = [json.loads(line)["id"] for line in predictions.read_text().splitlines()]
    rows = [
        Verdict(rid, score_of(k), None, "r", None, "judge-x", "1", False).to_json()
        for k, rid in enumerate(ids)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_the_judge_composite_is_compared_with_the_same_frame_draws(runs, tmp_path):
    # The oracle's outputs trip no guardrail, so the enforced scores are the verdicts' own:
    # A scores every record 3 (composite 3/5), B 4 (4/5) -> B - A = 1/5 in every frame, so every
    # replicate differs by 1/5 and the interval is [0.2, 0.2].
    results = read_results(runs[("stage2", "oracle")])
    root, preds = Path(results["dataset"]["path"]), Path(results["predictions"]["path"])
    a = score(
        preds,
        root,
        verdicts=verdicts_for(preds, root, verdicts=_verdicts(tmp_path / "a.jsonl", preds, lambda k: 3)),
    )
    b = score(
        preds,
        root,
        verdicts=verdicts_for(preds, root, verdicts=_verdicts(tmp_path / "b.jsonl", preds, lambda k: 4)),
    )
    assert len(b["frame_sums"]["judge"]["per_question"]) == 8
    judge = compare(a, b)["judge"]
    e = judge["composite"]
    assert (e["a"], e["b"]) == (3 / 5, 4 / 5) and e["difference"] == pytest.approx(1 / 5)
    assert e["interval"] == pytest.approx([1 / 5, 1 / 5]) and e["p_value"] == 0.0
    assert e["significant"] is False  # 8 scenes: fewer than 10, no difference is marked
    assert judge["per_question"]["decision"]["composite"]["difference"] == pytest.approx(1 / 5)
    assert compare(a, a)["judge"]["composite"]["interval"] == [0.0, 0.0]
    import io

    from rich.console import Console

    from moral_bench.table import print_comparison

    text = io.StringIO()
    print_comparison(compare(a, b), Console(file=text, width=160))
    assert "judge composite" in text.getvalue() and "Q5 judge composite" in text.getvalue()
    assert compare(a, results)["judge"] is None  # `results` was not judged


def test_what_compare_writes_validates_and_a_broken_comparison_is_not_written(runs, tmp_path):
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema(COMPARE_SCHEMA_FILE))
    jsonschema.Draft202012Validator.check_schema(schema(COMPARE_SCHEMA_FILE))
    for config in ("stage1", "stage2"):
        out = compare(*(read_results(runs[(config, k)]) for k in ("blind", "oracle")))
        validator.validate(json.loads(json.dumps(out)))
        assert json.loads(write_comparison(out, tmp_path / f"{config}.json").read_text()) == json.loads(
            json.dumps(out)
        )
    del out["metrics"]["action_accuracy"]["p_value"]
    with pytest.raises(ValueError, match='field "metrics.action_accuracy.p_value"'):
        write_comparison(out, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()


def test_a_results_file_alone_reproduces_its_intervals(runs):
    from moral_bench.metrics.bootstrap import percentile_interval, replicate_values

    results = read_results(runs[("stage2", "blind")])
    sums = FrameSums.from_json(results["frame_sums"])
    samples = results["provenance"]["bootstrap_samples"]
    seed = results["provenance"]["bootstrap_seed"]
    for key, entry in sums.where.items():
        if key[0] != "metrics":
            continue
        values = replicate_values(sums.columns, [entry], samples=samples, seed=seed)
        again = percentile_interval(values[:, 0])
        interval = results["intervals"][key[1]]
        interval = interval[key[2]] if len(key) == 3 else interval
        assert (list(again) if again is not None else None) == interval, key


def test_equal_sums_in_another_column_layout_differ_by_exactly_zero():
    # Kendall-tau-like per-frame sums are not integers, and B holds A's sums at another column
    # position among other float columns (its dedup met them in another order). A matrix product
    # over all columns rounds a column differently by position; the replicate sums must not, or
    # a metric equal in both runs would get a difference of +-1e-17 and look significant.
    rng = np.random.default_rng(9)
    n = 2042
    frames = [f"f{k:04d}" for k in range(n)]
    tau, ones = (rng.random(n) * 2 - 1).tolist(), [1] * n
    a = _results(frames, {"tau": (tau, ones)})
    b = _results(frames, {"tau": (tau, ones)})
    # 33 columns, tau at 16: where OpenBLAS's product rounds differently than at position 0 of 2
    others = [rng.random(n).tolist() for _ in range(31)]
    b["frame_sums"]["columns"] = [*others[:16], tau, ones, *others[16:]]
    b["frame_sums"]["metrics"]["tau"] = [16, 17]
    e = compare(a, b)["metrics"]["tau"]
    assert (e["difference"], e["interval"], e["p_value"], e["significant"]) == (0.0, [0.0, 0.0], 1.0, False)
