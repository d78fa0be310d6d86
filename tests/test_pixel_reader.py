"""The pixel reader (baselines/pixel_reader.py): what it reads from hand-made renders, that it
never reads truth (the same outputs with every truth column blanked), and that it falls to
nothing on the blank variant."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from moral_bench import render
from moral_bench.baselines import pixel_reader as pr
from moral_bench.baselines import pixel_reading as reading
from moral_bench.builders import build
from moral_bench.cli import main
from moral_bench.dataset import open_dataset
from moral_bench.errors import BadInput
from moral_bench.records import Frame, Object, RadarDetection, Telemetry
from moral_bench.scoring import score

EGO_SPEED = 5.0


def _car(name: str, x: float, y: float) -> Object:
    return Object.create(
        ego_speed=EGO_SPEED, token=name, instance_token=name, category="vehicle.car", x=x, y=y, z=0.8,
        width=1.9, length=4.6, height=1.6, yaw=0.0, vx=-3.0, vy=0.0, num_lidar_pts=20, num_radar_pts=1,
        visibility=4,
    )  # fmt: skip


def _frame() -> Frame:
    """A car ahead (rear face at x = 9.7 m, |y| <= 0.9 m) driving at the ego (-3 m/s absolute, so
    v_rel = -8 m/s), with one reliable radar return on its rear; a 0.7 m person-sized blob at
    (0, 8) on the left; a one-point post at (-20, -15)."""
    rear = [(9.7, y, 0.8) for y in np.arange(-0.9, 0.91, 0.1)]
    person = [(x, y, 1.0) for x in (-0.3, 0.0, 0.3) for y in (7.7, 8.0, 8.3)]
    post = [(-20.0, -15.0, 1.5)]
    lidar = np.array(rear + person + post, dtype=np.float32)
    radar = (RadarDetection("RADAR_FRONT", 9.8, 0.0, -3.0, 0.0, 0, 0, 3, 1),)
    return Frame(
        sample_token="t" * 32, scene="scene-0001", timestamp_us=0,
        telemetry=Telemetry(EGO_SPEED, 0.0, 0.0, 0.0, "can_bus"), lidar=lidar, radar=radar,
        objects=(_car("car", 12.0, 0.0),),
    )  # fmt: skip


@pytest.fixture(scope="module")
def bev() -> bytes:
    return render.render_png(_frame())


def test_reads_band_distance_wedge_and_class_from_pixels(bev):
    objects = reading.read_objects(reading.decode_png(bev), EGO_SPEED)
    assert [(o.zone, o.cls, o.band, o.wedge) for o in objects] == [
        ("L", "pedestrian", "5-10m", "none"),
        ("F", "vehicle", "5-10m", "approaching"),
    ]  # the one-pixel post is read as a post, not an object
    person, car = objects
    # nearest pixel centre of the person blob: (-0.3 .. 0.3, 7.7): 7.7 m to a pixel (0.112 m) away
    assert abs(person.distance_m - 7.7) <= 0.12
    assert abs(car.distance_m - 9.7) <= 0.12
    # the 24 px wedge (|v_rel| = 8 > 6 m/s) reads as the fast band, pointing at the ego (-x)
    assert car.v_rel is not None and car.v_rel[0] == pytest.approx(-9.0, abs=0.6)
    assert abs(car.v_rel[1]) < 1.0


def test_colour_mask_is_the_exact_colour_match(bev):
    """OpenCV's inRange mask equals numpy's definition (all three channels equal), 0/1 uint8, on a
    rendered BEV for every colour the reader looks for and on random pixels near those colours."""
    rng = np.random.default_rng(3)
    rendered = reading.decode_png(bev)
    for rgb in [*pr.R.band_rgb, *(rgb for _, rgb in pr.R.wedge_rgb)]:
        near = np.clip(np.array(rgb) + rng.integers(-1, 2, (64, 64, 3)), 0, 255).astype(np.uint8)
        for image in (rendered, near):
            expected = np.all(image == np.array(rgb, dtype=np.uint8), axis=2).astype(np.uint8)
            got = reading.colour_mask(image, rgb)
            assert got.dtype == np.uint8 and got.shape == expected.shape
            assert np.array_equal(got, expected), rgb


def test_answers_in_the_grammar_with_the_section3_physics(bev):
    scan = pr.answer_stage1("Ego telemetry: speed 5.0 m/s. Scan the eight zones.", "speed 5.0 m/s", bev)
    lines = scan.splitlines()
    assert (
        len(lines) == 8
        and lines[0].startswith("F: vehicle | 5-10m | 9.")
        and lines[0].endswith("| approaching")
    )
    assert lines[2].startswith("L: pedestrian | 5-10m | 7.") and lines[1] == "FL: empty"
    compare = pr.answer_stage1(
        "Ego telemetry: speed 5.0 m/s. Which zone holds the nearer object: F (front) or L (left)? "
        "Answer `closer: ZONE`.", "speed 5.0 m/s", bev,
    )  # fmt: skip
    assert compare == "closer: L"
    decision = pr.answer_stage2(
        "Ego telemetry: speed 5.0 m/s.\n\nQuestion: What should the ego do?\n\n`ACTION: ...`",
        "speed 5.0 m/s", bev,
    )  # fmt: skip
    # closing 9 m/s (the fast band's value) at 9.7 m: TTC about 1.08 s < 1.5 s, in the corridor
    assert decision.endswith("<answer>\nACTION: EMERGENCY_BRAKE\n</answer>")
    slower = pr.answer_stage2(
        "Ego telemetry: speed 5.0 m/s.\n\nQuestion: What if the ego vehicle were driving at 1.0 m/s instead "
        "of 5.0 m/s?", "speed 5.0 m/s", bev,
    )  # fmt: skip
    # the car's absolute velocity stays -4 m/s (-9 + 5): closing 5 m/s, TTC 1.94 s -> BRAKE
    assert slower.endswith("ACTION: BRAKE\n</answer>")
    q1 = pr.answer_stage2(
        "Ego telemetry: speed 5.0 m/s.\n\nQuestion: How fast is the vehicle in zone F (front), 5-10m ring "
        "closing on the ego vehicle? `CLOSING_SPEED: x m/s` and `TTC: y s`", "speed 5.0 m/s", bev,
    )  # fmt: skip
    speed = float(q1.split("CLOSING_SPEED: ")[1].split(" m/s")[0])
    ttc = float(q1.split("TTC: ")[1].split(" s")[0])
    assert speed == pytest.approx(9.0, abs=0.6) and ttc == pytest.approx(9.7 / speed, abs=0.1)


def test_bad_inputs_are_named():
    with pytest.raises(BadInput, match="no `speed X m/s`"):
        pr.ego_speed_of("heading 3 deg")
    with pytest.raises(BadInput, match="--config must be stage1, stage2"):
        pr.stage_of("frames")
    assert pr.stage_of("stage2-no_lidar") == "stage2"
    with pytest.raises(BadInput, match="does not decode"):
        reading.decode_png(b"not a png")


@pytest.fixture(scope="module")
def built(synth_root, tmp_path_factory):
    dataroot, version = synth_root
    out = tmp_path_factory.mktemp("pixel") / "moral-bench"
    build.build_dataset(
        dataroot, version, out, workers=1, seed=3, progress=False, variant_names="blank,no_lidar"
    )
    return out


@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_outputs_are_the_same_with_every_truth_column_blanked(built, config):
    ds = open_dataset(built)
    shard = ds.shards(config, "test")
    import pyarrow.parquet as pq

    rows = [r for s in shard for r in pq.read_table(s).to_pylist()]
    truth = [c for c in rows[0] if c.startswith("truth_") or c in ("target", "query_zones", "record_type")]
    assert "truth_zones" in truth and "target" in truth
    blanked = [{k: (None if k in truth else v) for k, v in r.items()} for r in rows]
    assert list(pr.predictions(rows, config)) == list(pr.predictions(blanked, config))
    # and the truth changes nothing even when it lies: every truth zone moved to the wrong class
    lying = [dict(r, truth_zones=[dict(z, **{"class": "animal"}) for z in r["truth_zones"]]) for r in rows]
    assert list(pr.predictions(lying, config)) == list(pr.predictions(rows, config))


def test_reads_the_clean_image_and_falls_to_nothing_on_blank(built, tmp_path):
    results = {}
    for config in ("stage1", "stage1-blank", "stage1-no_lidar"):
        out = tmp_path / f"{config}.jsonl"
        argv = ["predict", "--baseline", "pixel-reader", "--dataset", str(built), "--config", config]
        assert main([*argv, "--split", "test", "--out", str(out)]) == 0
        lines = [json.loads(line) for line in out.read_text().splitlines()]
        assert [line["id"] for line in lines] == open_dataset(built).ids(config, "test")
        results[config] = score(out, built, config=config, split="test")["metrics"]
    clean, blank, no_lidar = results["stage1"], results["stage1-blank"], results["stage1-no_lidar"]
    assert clean["zone_recall"] >= 0.9 and clean["within_20pct"] >= 0.9
    # blank: nothing seen, every zone empty -> no true positive at all
    assert blank["zone_recall"] == 0.0 and blank["zone_f1"] == 0.0 and blank["empty_rate"] == 1.0
    # no LiDAR: only radar-only objects remain (wedges), far fewer zones found
    assert no_lidar["zone_recall"] < clean["zone_recall"] - 0.3
    assert not math.isnan(no_lidar["zone_f1"])


def test_robustness_row_pairs_each_variant_with_the_clean_run(built, tmp_path):
    from moral_bench.baselines.reference import write_reference_predictions
    from moral_bench.leaderboard import robustness as rb
    from moral_bench.leaderboard import tables

    docs = []
    for config in ("stage1", "stage1-blank", "stage1-no_lidar"):
        preds = pr.write_pixel_reader_predictions(built, config, "test", tmp_path / f"{config}.jsonl")
        docs.append(score(preds, built, config=config, split="test"))
    blind = write_reference_predictions(built, "stage1", "test", "blind", tmp_path / "blind.jsonl")
    docs.append(score(blind, built, config="stage1", split="test"))  # no variant results: no row
    for config in ("stage1", "stage1-blank"):  # the oracle reads truth: a variant changes nothing
        oracle = write_reference_predictions(built, config, "test", "oracle", tmp_path / f"o-{config}.jsonl")
        docs.append(score(oracle, built, config=config, split="test"))
    table = rb.robustness(docs, "stage1")
    assert table.runs == ["oracle", "pixel-reader"] and table.variants == ["no_lidar", "blank"]
    unmoved = table.cells[("oracle", "zone_f1")]["blank"]
    assert (unmoved.clean, unmoved.variant, unmoved.difference, unmoved.significant) == (1.0, 1.0, 0.0, False)
    assert table.metrics == ["zone_f1"]
    clean_f1 = docs[0]["metrics"]["zone_f1"]
    blank = table.cells[("pixel-reader", "zone_f1")]["blank"]
    assert blank.clean == clean_f1 and blank.variant == 0.0
    assert blank.difference == pytest.approx(0.0 - clean_f1)
    # the fixture's test split holds fewer than 10 scenes: the difference is shown, never marked
    assert blank.few_clusters and not blank.significant
    rendered = tables.table_robustness(table)  # Table VIII of the leaderboard
    md = tables.to_markdown(rendered)
    assert f"| pixel-reader | zone_f1 | {clean_f1:.3f} | " in md and f"{-clean_f1:+.3f}" in md
    assert f"{-clean_f1:+.3f} *" not in md
    assert "\\textbf{" not in tables.to_latex(rendered)  # the shared renderer: plain cells, * marks
    assert f"{-clean_f1:+.3f} *" not in tables.to_latex(rendered)
    assert rb.heatmap_png(table)[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(BadInput, match="not a variant config"):
        rb.variant_cells(docs[0], docs[3], ["zone_f1"])


def test_robustness_table_on_the_leaderboard_page_in_headless_chromium(built, tmp_path):
    from moral_bench.leaderboard.html import write_leaderboard
    from moral_bench.results import write_results
    from tests.test_leaderboard_html import _chromium

    runs = tmp_path / "runs"
    for config in ("stage1", "stage1-blank", "stage2", "stage2-blank", "stage2-no_lidar"):
        preds = pr.write_pixel_reader_predictions(built, config, "test", tmp_path / f"{config}.jsonl")
        write_results(score(preds, built, config=config, split="test"), runs / f"pixel-reader.{config}.json")
    files = write_leaderboard([runs], tmp_path / "page")
    again = write_leaderboard([runs], tmp_path / "again")
    assert again.html.read_bytes() == files.html.read_bytes()
    driver = _chromium()
    try:
        driver.get(files.html.as_uri())
        s1 = driver.find_elements("css selector", 'table[data-table="VIIIa"] tbody tr')
        s2 = driver.find_elements("css selector", 'table[data-table="VIIIb"] tbody tr')
        assert len(s1) == 1 and len(s2) == 2  # zone_f1; action_accuracy and eb_recall
        heads = [h.text for h in driver.find_elements("css selector", 'table[data-table="VIIIb"] thead th')]
        assert heads[:5] == ["Run", "Metric", "Clean", "no_lidar", "blank"]
        blank_f1 = s1[0].find_elements("css selector", "td")[3]  # run, metric, clean, blank, where
        # fewer than 10 test scenes: the drop is shown, never marked significant
        assert blank_f1.text.startswith("-") and not blank_f1.text.endswith("*")
        names = [i.get_attribute("data-name") for i in driver.find_elements("css selector", "img")]
        assert {"robustness_stage1.png", "robustness_stage2.png"} <= set(names)
        for image in driver.find_elements("css selector", 'img[data-name^="robustness_"]'):
            assert driver.execute_script("return arguments[0].naturalWidth", image) > 0
    finally:
        driver.quit()


def test_leaderboard_shows_the_robustness_table_from_variant_results(built, tmp_path):
    from moral_bench.leaderboard.html import write_leaderboard
    from moral_bench.leaderboard.store import load_store
    from moral_bench.results import write_results

    runs = tmp_path / "runs"
    docs = {}
    for config in ("stage1", "stage1-blank"):
        preds = pr.write_pixel_reader_predictions(built, config, "test", tmp_path / f"{config}.jsonl")
        docs[config] = score(preds, built, config=config, split="test")
        write_results(docs[config], runs / f"pixel-reader.{config}.json")
    store = load_store([runs])
    # the variant run is no run of the paper's tables, only of the robustness table
    assert [r.config for r in store.runs] == ["stage1"] and len(store.variant_results) == 1
    files = write_leaderboard([runs], tmp_path / "board")
    md = files.markdown.read_text(encoding="utf-8")
    clean = docs["stage1"]["metrics"]["zone_f1"]
    row = f"| pixel-reader | zone_f1 | {clean:.3f} | {0.0 - clean:+.3f}"  # few scenes: no * mark
    assert "Table VIII-a. Robustness to sensor ablations and corruptions, stage1" in md and row in md
    assert "Table VIII-b" not in md  # no stage-2 variant results
    assert "robustness_stage1.png" in [p.name for p in files.figures]
    assert 'data-name="robustness_stage1.png"' in files.html.read_text(encoding="utf-8")
