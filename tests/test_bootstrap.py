"""Bootstrap intervals: a naive reference, determinism, chunk invariance, degenerate cases."""

import numpy as np
import pytest

from moral_bench.metrics import bootstrap as bs
from moral_bench.metrics.bootstrap import bootstrap_intervals
from moral_bench.metrics.registry import Distinct, Ratio
from moral_bench.spec import BOOTSTRAP_SEED


def _naive(num, den, samples, seed):
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(samples):
        idx = rng.integers(0, num.size, size=(1, num.size))[0]
        if den[idx].sum() > 0:
            values.append(num[idx].sum() / den[idx].sum())
    return tuple(np.percentile(values, [2.5, 97.5]))


def _data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    den = (rng.random(n) < 0.3).astype(float)
    num = den * (rng.random(n) < 0.6)
    return num, den


def test_matches_a_naive_resampling_loop():
    num, den = _data()
    got = bootstrap_intervals({"m": Ratio(num, den)}, num.size, samples=200, seed=7)["m"]
    assert got == pytest.approx(_naive(num, den, 200, 7), abs=1e-12)


def test_chunking_does_not_change_the_draws(monkeypatch):
    num, den = _data()
    metrics = {"m": Ratio(num, den), "d": Distinct(np.arange(num.size) % 17)}
    whole = bootstrap_intervals(metrics, num.size, samples=100)
    monkeypatch.setattr(bs, "_CHUNK_ELEMENTS", 3 * num.size)  # three replicates per chunk
    assert bootstrap_intervals(metrics, num.size, samples=100) == whole


def test_fixed_seed_is_deterministic_and_default():
    num, den = _data()
    a = bootstrap_intervals({"m": Ratio(num, den)}, num.size, samples=100)
    b = bootstrap_intervals({"m": Ratio(num, den)}, num.size, samples=100, seed=BOOTSTRAP_SEED)
    c = bootstrap_intervals({"m": Ratio(num, den)}, num.size, samples=100, seed=BOOTSTRAP_SEED + 1)
    assert a == b != c


def test_interval_width_matches_the_normal_approximation():
    rng = np.random.default_rng(3)
    n = 2000
    num = (rng.random(n) < 0.5).astype(float)
    low, high = bootstrap_intervals({"m": Ratio(num, np.ones(n))}, n)["m"]
    p = num.mean()
    half = 1.96 * np.sqrt(p * (1 - p) / n)
    assert low == pytest.approx(p - half, abs=0.006)
    assert high == pytest.approx(p + half, abs=0.006)


def test_degenerate_cases():
    assert bootstrap_intervals({"m": Ratio(np.zeros(0), np.zeros(0))}, 0) == {"m": None}
    n = 50
    assert bootstrap_intervals({"m": Ratio(np.zeros(n), np.zeros(n))}, n)["m"] is None  # never defined
    assert bootstrap_intervals({"m": Ratio(np.ones(n), np.ones(n))}, n)["m"] == (1.0, 1.0)


def test_distinct_rate_has_no_interval():
    # Resampling with replacement keeps about 63% of all-distinct outputs, so a percentile
    # interval would lie wholly below the estimate 1.0: none is reported.
    n = 400
    out = bootstrap_intervals(
        {"u": Distinct(np.arange(n)), "r": Ratio(np.ones(n), np.ones(n))}, n, samples=50
    )
    assert out == {"u": None, "r": (1.0, 1.0)}


# --- frame bootstrap (SPEC section 10, v1.1) ---------------------------------------------


def test_frame_sums_add_up_each_frames_records():
    # frames f2, f1, f2: f1 holds record 1, f2 records 0 and 2 (frame ids sorted)
    sums = bs.frame_sums(
        {"m": Ratio(np.array([1.0, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]))}, ["f2", "f1", "f2"], 3
    )
    assert sums.frames == ("f1", "f2")
    num, den = sums.where["m"]
    assert sums.columns[:, num].tolist() == [0.0, 1.0 + 0.5]
    assert sums.columns[:, den].tolist() == [1.0, 1.0 + 1.0]


def test_frame_sums_share_columns_and_round_trip_through_json():
    num, den = _data(30)
    metrics = {("metrics", "m", None): Ratio(num, den), ("metrics", "all", None): Ratio(den, np.ones(30)),
               ("per_question", "decision", "m", None): Ratio(num, den), ("metrics", "band", "0-5m"): Ratio(num, den),
               ("metrics", "u", None): Distinct(np.arange(30))}  # fmt: skip
    frames = [f"f{k // 3:02d}" for k in range(30)]
    sums = bs.frame_sums(metrics, frames, 30)
    assert sums.columns.shape == (10, 3)  # num, den (= the second metric's num) and the ones column
    block = sums.to_json()
    assert block["metrics"] == {"m": [0, 1], "all": [1, 2], "band": {"0-5m": [0, 1]}}
    assert block["per_question"] == {"decision": {"m": [0, 1]}}
    assert all(isinstance(v, int) for column in block["columns"] for v in column)  # counts stay integers
    back = bs.FrameSums.from_json(block)
    assert back.frames == sums.frames and np.array_equal(back.columns, sums.columns)
    assert back.where == {tuple(p for p in k if p is not None): v for k, v in sums.where.items()}


def test_one_record_per_frame_is_the_record_bootstrap():
    num, den = _data()
    frames = [f"r{k:04d}" for k in range(num.size)]  # sorted = record order
    record = bootstrap_intervals({"m": Ratio(num, den)}, num.size, samples=200, seed=7)
    assert bootstrap_intervals({"m": Ratio(num, den)}, num.size, frames=frames, samples=200, seed=7) == record


def _naive_frames(num, den, frames, samples, seed):
    ids = sorted(set(frames))
    fn = np.array([num[[f == i for f in frames]].sum() for i in ids])
    fd = np.array([den[[f == i for f in frames]].sum() for i in ids])
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(samples):
        idx = rng.integers(0, len(ids), size=(1, len(ids)))[0]
        if fd[idx].sum() > 0:
            values.append(fn[idx].sum() / fd[idx].sum())
    return tuple(np.percentile(values, [2.5, 97.5]))


def test_frame_bootstrap_matches_a_naive_frame_resampling_loop():
    num, den = _data(240)
    frames = [f"f{(k * 7) % 60:02d}" for k in range(240)]  # 4 records per frame, interleaved
    got = bootstrap_intervals({"m": Ratio(num, den)}, 240, frames=frames, samples=200, seed=3)["m"]
    assert got == pytest.approx(_naive_frames(num, den, frames, 200, 3), abs=1e-12)


def test_correlated_records_get_a_wider_frame_interval():
    # 100 frames of 6 records each; a frame's records are all right or all wrong. The records
    # carry the information of 100 draws, not 600: the frame interval is about sqrt(6) wider.
    rng = np.random.default_rng(11)
    per_frame = (rng.random(100) < 0.5).astype(float)
    num = np.repeat(per_frame, 6)
    frames = [f"f{k:03d}" for k in range(100) for _ in range(6)]
    ratio = {"m": Ratio(num, np.ones(600))}
    r_low, r_high = bootstrap_intervals(ratio, 600)["m"]
    f_low, f_high = bootstrap_intervals(ratio, 600, frames=frames)["m"]
    assert f_high - f_low > 2.0 * (r_high - r_low)  # sqrt(6) = 2.45
    p = num.mean()
    assert f_high - f_low == pytest.approx(2 * 1.96 * np.sqrt(p * (1 - p) / 100), rel=0.15)


def test_frame_ids_must_match_the_records():
    with pytest.raises(ValueError, match="one frame id per record"):
        bootstrap_intervals({"m": Ratio(np.ones(3), np.ones(3))}, 3, frames=["a", "b"])


def test_float32_and_float64_products_give_bit_identical_replicates():
    # Small integer columns go through a float32 product (exact below 2**24), large ones through
    # float64 and non-integral ones one by one: the same ratio must come out bit for bit the same.
    rng = np.random.default_rng(5)
    frames = 400
    num = rng.integers(0, 4, frames).astype(float)
    den = num + rng.integers(0, 3, frames)
    scale = 2.0**20  # 2**20 x 6 x 400 frames > 2**24: the float64 path
    columns = np.stack([num, den, num * scale, den * scale, num + 0.5, den + 0.5], axis=1)
    values = bs.replicate_values(columns, [(0, 1), (2, 3), (4, 5)], samples=300, seed=11)
    assert np.array_equal(values[:, 0], values[:, 1])
    draws = np.random.default_rng(11)
    expected = []
    for _ in range(300):  # the naive loop: one row of draws per replicate, float64 sums
        idx = draws.integers(0, frames, size=frames)
        expected.append([num[idx].sum() / den[idx].sum(), (num[idx] + 0.5).sum() / (den[idx] + 0.5).sum()])
    expected = np.array(expected)
    assert np.array_equal(values[:, 0], expected[:, 0])
    np.testing.assert_allclose(values[:, 2], expected[:, 1], rtol=1e-12)


def test_scene_interval_is_wider_than_the_frame_interval_by_the_factor_the_data_implies():
    """Predictions right on whole scenes and wrong on others (SPEC section 10, v1.2): 40 scenes of
    16 keyframes, 8 records each, every record of a scene right or every one wrong. Records hold
    the information of 40 draws, not 640 frames: the scene interval is sqrt(640 / 40) = 4 times
    the frame interval, and each matches its normal approximation."""
    from moral_bench.records import scene_of

    rng = np.random.default_rng(12)
    right = (rng.random(40) < 0.5).astype(float)
    num = np.repeat(right, 16 * 8)
    frames = [f"scene-{s:04d}_{k:03d}" for s in range(40) for k in range(16) for _ in range(8)]
    ratio = {"m": Ratio(num, np.ones(num.size))}
    f_low, f_high = bootstrap_intervals(ratio, num.size, frames=frames)["m"]
    s_low, s_high = bootstrap_intervals(ratio, num.size, frames=[scene_of(f) for f in frames])["m"]
    p = num.mean()
    assert f_high - f_low == pytest.approx(2 * 1.96 * np.sqrt(p * (1 - p) / 640), rel=0.15)
    assert s_high - s_low == pytest.approx(2 * 1.96 * np.sqrt(p * (1 - p) / 40), rel=0.15)
    assert (s_high - s_low) / (f_high - f_low) == pytest.approx(4.0, rel=0.2)


def test_pooled_statistics_match_a_naive_resampling_loop():
    from sklearn.metrics import matthews_corrcoef

    from moral_bench.metrics.registry import Pooled

    rng = np.random.default_rng(2)
    n, clusters = 120, 12
    truth, pred = rng.random(n) < 0.4, rng.random(n) < 0.5
    counts = tuple(((truth == t) & (pred == p)).astype(float) for t, p in ((1, 1), (0, 1), (1, 0), (0, 0)))
    ids = [f"s{k % clusters:02d}" for k in range(n)]
    got = bootstrap_intervals({"mcc": Pooled("mcc", counts)}, n, frames=ids, samples=200, seed=4)["mcc"]
    draws = np.random.default_rng(4).integers(0, clusters, size=(200, clusters))
    members = [np.flatnonzero(np.array(ids) == f"s{c:02d}") for c in range(clusters)]
    values = [
        matthews_corrcoef(truth[idx], pred[idx])
        for idx in (np.concatenate([members[c] for c in row]) for row in draws)
    ]
    assert got == pytest.approx(tuple(np.percentile(values, [2.5, 97.5])), abs=1e-12)


def test_an_interval_undefined_on_more_than_five_percent_of_resamples_is_null():
    # one record of 20 clusters holds the only denominator: a draw misses it with (19/20)^20 = 36%
    n = 20
    den = np.zeros(n)
    den[0] = 1
    ids = [f"s{k:02d}" for k in range(n)]
    sums = bs.frame_sums({"m": Ratio(den, den)}, ids, n)
    drawn = bs.resample(sums, samples=1000, seed=1)["m"]
    assert drawn.interval is None and 300 < drawn.skipped < 420
    # ... while the same metric on 20 records that each carry a denominator has an interval
    sums = bs.frame_sums({"m": Ratio(np.ones(n), np.ones(n))}, ids, n)
    assert bs.resample(sums, samples=1000, seed=1)["m"] == bs.Resampled((1.0, 1.0), 0)


def test_one_cluster_has_no_interval():
    sums = bs.frame_sums({"m": Ratio(np.array([1.0, 0.0]), np.ones(2))}, ["s1", "s1"], 2)
    assert bs.resample(sums)["m"] == bs.Resampled(None, 0)
