"""The leaderboard's Temporal table and the viewer's image sequence (SPEC section 14).

A fixture folder written through the builder's shard writer (tests/dataset_fixture.py): two T1,
two T2 and three T3 records (scene-0001 keyframes 2, 3, 4: BRAKE, BRAKE, MAINTAIN; outcomes
conflict, conflict, clear), and two stage2 Q5 records of the same --temporal build (EB with a
clear outcome, BRAKE with a conflict). The reference baselines are scored by the project's scorer;
every expected cell below is worked out by hand from those truths.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.leaderboard import tables as tables_mod
from moral_bench.leaderboard.paper import load_paper
from moral_bench.leaderboard.store import load_store, save_results
from moral_bench.leaderboard.table_model import DASH
from moral_bench.leaderboard.temporal_table import table_temporal
from moral_bench.scoring import score
from moral_bench.spec import TEMPORAL_CONFIG
from tests.dataset_fixture import S2, ST, write_temporal_dataset

RUNS = ("oracle", "blind", "constant:emergency_brake")


def _temporal() -> list[ST]:
    t3 = "decision_confirmed"
    return [
        ST("s2t-a-track_closing-0", "track_closing", "scene-0001", 2, object_id="obj_00", closing=5.0, ttc=2.55),
        ST("s2t-a-track_closing-1", "track_closing", "scene-0001", 2, object_id="obj_01", closing=-1.0, ttc=None),
        ST("s2t-a-zone_history-0", "zone_history", "scene-0001", 2, object_id="obj_01", zone_then="RL",
           zone_now="R"),
        ST("s2t-b-zone_history-0", "zone_history", "scene-0001", 3, object_id="obj_00", zone_then="L",
           zone_now="L"),
        ST(f"s2t-a-{t3}-0", t3, "scene-0001", 2, action="BRAKE", action_single="EMERGENCY_BRAKE", outcome="conflict"),
        ST(f"s2t-b-{t3}-0", t3, "scene-0001", 3, action="BRAKE", action_single="BRAKE", outcome="conflict"),
        ST(f"s2t-c-{t3}-0", t3, "scene-0001", 4, action="MAINTAIN", action_single="MAINTAIN", outcome="clear"),
    ]  # fmt: skip


STAGE2 = [S2("s2-t0-decision-0", "decision", action="EMERGENCY_BRAKE"), S2("s2-t1-decision-0", "decision",
          action="BRAKE")]  # fmt: skip
OUTCOMES = {"s2-t0-decision-0": "clear", "s2-t1-decision-0": "conflict"}


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> tuple[Path, Path]:
    """(the dataset folder, the results folder of every reference run on both configs)."""
    root = tmp_path_factory.mktemp("lbt")
    dataset = write_temporal_dataset(root / "ds", {"test": _temporal()}, {"test": STAGE2}, OUTCOMES)
    results = root / "results"
    for kind in RUNS:
        for config in (TEMPORAL_CONFIG, "stage2"):
            preds = root / "preds" / config / f"{kind.replace(':', '-')}.jsonl"
            write_reference_predictions(dataset, config, "test", kind, preds)
            doc = score(preds, dataset, config, "test", bootstrap_samples=20, progress=False)
            save_results(doc, results, name=kind.replace(":", "-"))
    return dataset, results


def _cells(table, row_name: str) -> dict[str, str]:
    names = [c.name for c in table.columns]
    (row,) = [r for r in table.rows if r.cells[0].text == row_name and r.cells[names.index("Records")].text]
    return {n: c.text for n, c in zip(names, row.cells, strict=True)}


def _rows(table, records: str) -> dict[str, dict[str, str]]:
    names = [c.name for c in table.columns]
    out = {}
    for row in table.rows:
        cells = {n: c.text for n, c in zip(names, row.cells, strict=True)}
        if cells["Records"] == records:
            out[cells["Row"]] = cells
    return out


COLUMNS = ("T1 closing", "T1 TTC", "T2 zone then", "T2 moved", "T3 bal. acc.", "T3 EB recall", "Flip rate",
           "Seq. consistency", "Conflict recall", "False alarms", "Unscored")  # fmt: skip


def test_the_temporal_table_rows_of_the_reference_runs(scored):
    """oracle: every check right; the one pair of consecutive same-truth T3 records (k 2, 3: BRAKE)
    does not flip, the one window (k 2-4) is right throughout; both conflicts braked for, the clear
    record not called EB. blind (nothing closing, the zone the question names now, MAINTAIN): T1
    closing 0 of 2 (0.0 is not within 0.1 m/s of -1.0 either), TTC 1 of 2 (inf = inf); the fixture's
    question text names no zone, so F: 0 of 2, and 0 of the 1 that moved (RL then, R at t); T3 recall BRAKE 0/2, MAINTAIN 1/1 -> 0.5; no conflict
    braked for. constant:emergency_brake: T1/T2 unread; recall BRAKE 0/2, MAINTAIN 0/1 -> 0.0; every
    conflict braked for, the clear record a false alarm. No T3 record lacks 3 s of future."""
    store = load_store([scored[1]])
    table = table_temporal(store, load_paper())
    t = _rows(table, "T1-T3")
    assert sorted(t) == ["blind", "constant-emergency_brake", "oracle"]
    expected = {
        "oracle": ("1.000", "1.000", "1.000", "1.000", "1.000", DASH, "0.000", "1.000", "1.000", "0.000", "0"),
        "blind": ("0.000", "0.500", "0.000", "0.000", "0.500", DASH, "0.000", "0.000", "0.000", "0.000", "0"),
        "constant-emergency_brake": ("0.000", "0.000", "0.000", "0.000", "0.000", DASH, "0.000", "0.000",
                                     "1.000", "1.000", "0"),
    }  # fmt: skip
    for name, values in expected.items():  # no truth is EB: EB recall has no denominator
        assert tuple(t[name][c] for c in COLUMNS) == values, name


def test_stage2_runs_of_a_temporal_build_show_their_q5_outcomes_only(scored):
    """Q5: EB with a clear outcome, BRAKE with a conflict. The oracle restates the rule: it brakes for
    the conflict (recall 1.0) and calls EB where nothing would have happened (false alarms 1.0), the
    benchmark's own rule-versus-outcome gap; blind (MAINTAIN) brakes for nothing. Every T column is
    empty on a stage2 row: a Q5 action is no T3 one."""
    table = table_temporal(load_store([scored[1]]), load_paper())
    q5 = _rows(table, "Q5")
    assert sorted(q5) == ["blind", "constant-emergency_brake", "oracle"]
    assert [q5["oracle"][c] for c in COLUMNS] == [DASH] * 8 + ["1.000", "1.000", "0"]
    assert [q5["blind"][c] for c in COLUMNS] == [DASH] * 8 + ["0.000", "0.000", "0"]
    assert q5["oracle"]["Measured on"].startswith("synth")


def test_the_table_joins_the_leaderboard_only_with_temporal_runs(scored, tmp_path):
    """After the paper's Tables I-VI and before the differences; a single-frame build's stage2 runs
    have no outcomes, so their leaderboard has no Temporal table and is what it was."""
    from tests.dataset_fixture import write_dataset

    paper = load_paper()
    keys = [t.key for t in tables_mod.build_tables(load_store([scored[1]]), paper)]
    assert keys.index("T") == keys.index("VI") + 1
    markdown = tables_mod.markdown_document(tables_mod.build_tables(load_store([scored[1]]), paper), paper)
    assert "Temporal. Keyframe sequences and outcome-grounded actions" in markdown
    single = write_dataset(tmp_path / "single", stage2={"test": STAGE2})
    preds = write_reference_predictions(single, "stage2", "test", "oracle", tmp_path / "oracle.jsonl")
    doc = score(preds, single, "stage2", "test", bootstrap_samples=20, progress=False)
    assert "outcome_unscored" not in doc["metrics"]
    save_results(doc, tmp_path / "results", name="oracle")
    keys = [t.key for t in tables_mod.build_tables(load_store([tmp_path / "results"]), paper)]
    assert "T" not in keys and "VI" in keys


# --- the viewer ---------------------------------------------------------------------------------


def test_the_viewer_shows_the_sequence_side_by_side_and_agrees_with_the_results(scored, tmp_path):
    from moral_bench.leaderboard.viewer import build_viewer

    dataset, results = scored
    files = [results / f"{kind.replace(':', '-')}.{TEMPORAL_CONFIG}.json" for kind in RUNS]
    site = build_viewer(files, dataset, tmp_path / "site")
    assert site.mismatches == {
        kind.replace(":", "-"): [] for kind in RUNS
    }  # the re-derived metrics are the results'
    assert site.records == len(_temporal()) and site.frames == 3  # keyframes 2, 3 and 4 of scene-0001
    page = (tmp_path / "site" / "r" / "s2t-a-track_closing-0.html").read_text()
    captions = ["BEV at t - 1.0 s", "BEV at t - 0.5 s", "BEV at t"]
    assert [page.index(f'<figcaption class="legend">{c}</figcaption>') for c in captions] == sorted(
        page.index(f'<figcaption class="legend">{c}</figcaption>') for c in captions
    )  # oldest first
    assert "grid-template-columns:repeat(3, minmax(0, 1fr))" in page  # side by side
    for i in range(3):
        assert f'src="../img/scene-0001_002.seq{i}.png"' in page
        assert (tmp_path / "site" / "img" / f"scene-0001_002.seq{i}.png").read_bytes() == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "site" / "img" / "scene-0001_002.png").exists()  # the BEV at t is seq2
    assert "closing speed / TTC</dt><dd>5.00 m/s / 2.55 s" in page
    t3 = (tmp_path / "site" / "r" / "s2t-a-decision_confirmed-0.html").read_text()
    assert "action of t alone</dt><dd>EMERGENCY_BRAKE" in t3 and "MAINTAIN outcome</dt><dd>conflict" in t3
    index = (tmp_path / "site" / "index.html").read_text()
    data = json.loads(index.split('id="viewer-data">', 1)[1].split("</script>", 1)[0])
    assert data["order"] == [TEMPORAL_CONFIG]
    section = data["configs"][TEMPORAL_CONFIG]
    assert section["types"] == ["track_closing", "zone_history", "decision_confirmed"]
    oracle = {rec[0]: rec[4][0] for rec in section["records"]}
    assert (
        oracle["s2t-a-track_closing-0"]["a"] == "closing 5 m/s, TTC 2.5 s"
        and oracle["s2t-a-track_closing-0"]["c"] == 1
    )
    assert oracle["s2t-a-zone_history-0"]["a"] == "zone then RL"
    assert (oracle["s2t-a-decision_confirmed-0"]["t"], oracle["s2t-a-decision_confirmed-0"]["x"]) == (2, 2)


# --- robustness: a temporal variant against its clean config -----------------------------------


def test_a_temporal_variant_gets_its_robustness_table(scored, tmp_path):
    """The oracle's lines on `stage2-temporal-no_lidar` (the same records) with one T1 answer
    wrong: closing within 20% drops by 1 of the 2 T1 records, -0.5; the rest does not move."""
    import json

    from moral_bench.builders.folder import ShardWriter
    from moral_bench.leaderboard.difference_tables import robustness_tables, table_robustness
    from tests.dataset_fixture import _temporal_row

    dataset, results = scored
    variant = f"{TEMPORAL_CONFIG}-no_lidar"
    writer = ShardWriter(dataset, variant, "test")
    for r in _temporal():
        writer.write(_temporal_row(r, b"\x89PNG\r\n\x1a\n"))
    writer.close()
    clean = tmp_path / "oracle.jsonl"
    write_reference_predictions(dataset, TEMPORAL_CONFIG, "test", "oracle", clean)
    lines = [json.loads(x) for x in clean.read_text().splitlines()]
    lines[0]["output"] = lines[0]["output"].replace("CLOSING_SPEED: 5.0 m/s", "CLOSING_SPEED: 1.0 m/s")
    preds = tmp_path / "oracle-no_lidar.jsonl"
    preds.write_text("".join(json.dumps(x) + "\n" for x in lines))
    from moral_bench.results import write_results

    store_dir = tmp_path / "store"
    save_results(
        score(clean, dataset, TEMPORAL_CONFIG, "test", bootstrap_samples=20, progress=False), store_dir
    )
    doc = score(preds, dataset, variant, "test", bootstrap_samples=20, progress=False)
    write_results(doc, store_dir / f"oracle.{variant}.json")  # as the demo writes a variant's
    (table,) = robustness_tables(load_store([store_dir]))
    assert table.stage == TEMPORAL_CONFIG and table.variants == ["no_lidar"] and table.runs == ["oracle"]
    rendered = table_robustness(table)
    assert rendered.key == "VIIIc"
    cells = {r.cells[1].text: (r.cells[2].text, r.cells[3].text) for r in rendered.rows}
    assert cells == {
        "closing_within_20pct": ("1.000", "-0.500"),
        "zone_history_accuracy": ("1.000", "+0.000"),
        "balanced_accuracy": ("1.000", "+0.000"),
    }
