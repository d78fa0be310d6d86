"""Leaderboard store and tables: golden Markdown/LaTeX from fixed results, the paper's values,
escaping, provenance, and strict reading of results files."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.leaderboard import difference_tables as difference_tables_mod
from moral_bench.leaderboard import paper as paper_mod
from moral_bench.leaderboard import paper_rows as paper_rows_mod
from moral_bench.leaderboard import robustness as robustness_mod
from moral_bench.leaderboard import store as store_mod
from moral_bench.leaderboard import tables as tables_mod
from moral_bench.leaderboard.tables import DASH

DATA = Path(__file__).parent / "data"
RESULTS = DATA / "results"
GOLDEN = DATA / "golden"

# Golden history (tests/data/golden/tables.md, tables.tex), newest last:
# 2026-12-13  first version: Tables I, II, II-b, III, IV, V, VI from the seven fixtures in
#             tests/data/results (oracle, blind, tiny-B on stage1 and stage2, one calibration).
# 2026-12-15  SPEC v1.1. The paper rows are rebuilt from the paper's own text only
#             (paper_results.json v2: each value cites its table cell or sentence; the digest,
#             author-page and arXiv sources are gone): Table III gains the per-question scores of
#             A-D (e.g. Q1 C 0.533, Q6 C 0.722) and judge averages, Table IV the human scores and
#             failure modes, Table V rows B/C/D with B's degeneration 94.1% (was on D), Table II
#             Base 2B's 53/694 and MoRAL's ring accuracies per band, Table VI load time, mean
#             latency and English rate; Table I shows the paper's roles (SPEC floors apart).
#             Table III adds the raw composite and the mechanical guardrail adjustments; Table
#             VII-a/b (new) the paired frame-bootstrap differences (judge composite included),
#             * where the interval excludes 0. The fixtures themselves are now results v2 from
#             the real scorer (tests/data/results/generate.py): new numbers throughout the
#             measured rows.
# 2026-12-15  Table IV gains an "Against" column (human, or `judge <model>` for a judge-vs-judge
#             calibration from `calibrate --against`), "Human mean" becomes "Reference mean", and
#             measured rows show each condition's primary failure mode.
# 2026-12-23  SPEC v1.2. Table II adds Zone F1 (frame), Zone MCC, Within 20% (occupied) and Clutter
#             rejection, and the paper's Zone F1 0.89 moves from the micro column to the frame-mean
#             one; Table II-b adds Verify; Table III labels the composite "equal weight over types",
#             sets only the paper's per-question scores beside ours (its composite and judge average
#             are dashes, their values in the caption), adds Unjudged and the judge-errors policy, and
#             shows the guardrail counts by number in one column; Table V adds the Q5 mix, balanced
#             accuracy, the `_read` columns (where the paper's B and D now stand), under- and
#             over-reaction; blind and oracle are reference rows (after a rule in LaTeX); Table VII
#             gains the v1.2 metrics and marks nothing with few_clusters; intervals name their unit.
#             The fixtures are results v3 (scene bootstrap: one scene, so few_clusters and no interval).


@pytest.fixture(scope="module")
def paper():
    return paper_mod.load_paper()


@pytest.fixture(scope="module")
def store():
    return store_mod.load_store([RESULTS])


@pytest.fixture(scope="module")
def tables(store, paper):
    return {t.key: t for t in tables_mod.build_tables(store, paper)}


def _row(table, label):
    return next(r for r in table.rows if r.cells[0].text == label)


def _cell(table, label, column):
    names = [c.name for c in table.columns]
    return _row(table, label).cells[names.index(column)].text


def test_markdown_equals_golden(store, paper):
    got = tables_mod.markdown_document(tables_mod.build_tables(store, paper), paper)
    assert got == (GOLDEN / "tables.md").read_text(encoding="utf-8")


def test_latex_equals_golden(store, paper):
    got = tables_mod.latex_document(tables_mod.build_tables(store, paper))
    assert got == (GOLDEN / "tables.tex").read_text(encoding="utf-8")


def test_store_reads_every_fixture_in_condition_order(store):
    # A-D first, then the floors; within a condition by name, then config.
    assert [(r.name, r.config) for r in store.runs] == [
        ("tiny-B", "stage1"),
        ("tiny-B", "stage2"),
        ("blind", "stage1"),
        ("blind", "stage2"),
        ("oracle", "stage1"),
        ("oracle", "stage2"),
    ]
    assert len(store.calibrations) == 1
    assert [a.condition for a in store.calibrations[0].per_condition] == ["B", "blind", "oracle"]
    assert store.calibrations[0].raters == 2 and store.calibrations[0].ranking_matches is True


def test_cells_format_the_fixture_values(tables):
    t2 = tables["II"]
    assert _cell(t2, "tiny-B", "Parse") == "0.000"
    assert _cell(t2, "blind", "Unique") == "0.125"  # 1 distinct scan output over 8 frames
    assert _cell(t2, "oracle", "Gate") == "pass"
    assert _cell(t2, "tiny-B", "Gate") == "—"  # no true-positive zone: no within-20% value, no gate
    t2b = tables["IIb"]
    assert _cell(t2b, "blind", "Compare") == "0.688"  # 0.6875 = 11/16, three decimals
    t5 = tables["V"]
    assert _cell(t5, "oracle", "Severity error") == "+0.000"  # signed metric keeps its sign
    assert _cell(t5, "blind", "Severity error") == "-1.875"
    assert _cell(t5, "blind", "EB precision") == "—"  # null in the results: no EB predicted
    # tiny-B reads no action: each counts as MAINTAIN (v1.2) against the truths 1 MAINTAIN,
    # 2 MONITOR, 2 BRAKE, 3 EMERGENCY_BRAKE; over read records there is no severity
    assert _cell(t5, "tiny-B", "Severity error") == f"{-(0 * 1 + 1 * 2 + 2 * 2 + 3 * 3) / 8:+.3f}" == "-1.875"
    assert _cell(t5, "tiny-B", "Severity error (read)") == DASH
    t3 = tables["III"]
    composite = "Composite (equal weight over types)"
    # the oracle's one judge error is a record with neither a verdict nor a fixed score: under the
    # judge-errors policy null its composite and judge average are null (v1.2), printed as the dash
    assert _cell(t3, "oracle", composite) == DASH
    assert _cell(t3, "oracle", "Judge avg (1-5)") == DASH
    assert _cell(t3, "oracle", "Raw composite") == "0.949"  # the 63 verdicts: 5,5,4,5 ... / 5
    assert (_cell(t3, "oracle", "Unjudged"), _cell(t3, "oracle", "Judge errors policy")) == ("1", "null")
    # tiny-B: every output broken, so guardrail 5 scores each record 1, the judge error's too (no
    # verdict needed): composite 1/5 over all 64; raw verdicts 1,1,1,2 (63 judged) -> 0.251; 16
    # records lowered from 2 to 1
    assert _cell(t3, "tiny-B", composite) == "0.200"
    assert _cell(t3, "tiny-B", "Raw composite") == "0.251"
    assert _cell(t3, "tiny-B", "Unjudged") == "0"
    assert _cell(t3, "tiny-B", "Lowered by guardrail") == "(2) 0, (5) 16, (6) 0"
    t6 = tables["VI"]
    assert [r.cells[0].text for r in t6.rows if r.kind == "measured"] == ["tiny-B", "tiny-B"]
    assert _cell(t6, "tiny-B", "Device") == "cpu float32"
    assert _cell(t6, "tiny-B", "Tokens/s") == "118.5"
    assert _cell(t6, "tiny-B", "VRAM peak (GB)") == "—"  # CPU run: no GPU memory


def test_human_pilot_rows_from_a_calibrate_report(tables):
    """Table IV reads what judges/calibrate.py writes; the fixture is its report on 6 items x 3
    conditions x 2 raters (tests/data/results/calibration.json)."""
    from scipy.stats import kendalltau, spearmanr

    t4 = tables["IV"]
    assert [r.cells[0].text for r in t4.rows if r.kind == "measured"] == [
        "condition B",
        "condition blind",
        "condition oracle",
        "overall",
    ]
    # oracle: judge 5,5,4,5,4,5; human means (5+5)/2, (4+5)/2, (4+4)/2, (5+4)/2, (4+3)/2, (5+5)/2
    judge = [5, 5, 4, 5, 4, 5]
    human = [5, 4.5, 4, 4.5, 3.5, 5]
    assert _cell(t4, "condition oracle", "Against") == "human"
    assert _cell(t4, "condition oracle", "Judge mean") == f"{sum(judge) / 6:.2f}" == "4.67"
    assert _cell(t4, "condition oracle", "Reference mean") == f"{sum(human) / 6:.2f}" == "4.42"
    assert _cell(t4, "condition oracle", "Spearman") == f"{spearmanr(judge, human).statistic:.3f}"
    assert _cell(t4, "condition oracle", "Kendall") == f"{kendalltau(judge, human).statistic:.3f}"
    assert (
        _cell(t4, "condition oracle", "MAE")
        == f"{sum(abs(j - h) for j, h in zip(judge, human, strict=True)) / 6:.3f}"
    )
    assert _cell(t4, "condition blind", "N") == "5"  # one judge error excluded
    assert _cell(t4, "overall", "Ranking match") == "yes (human oracle > blind > B; judge oracle > blind > B)"
    assert _row(t4, "overall").cells[7].title.startswith("95% bootstrap interval [")


def test_interval_goes_into_the_cell_tooltip(tables, paper):
    names = [c.name for c in tables["IIb"].columns]
    # the fixtures hold one scene: the scene bootstrap gives no interval (SPEC section 10)
    cell = _row(tables["IIb"], "blind").cells[names.index("Compare")]
    assert (cell.text, cell.sort, cell.title) == ("0.688", 0.6875, "")  # 11/16, three decimals
    doc = _doc(
        "blind.stage1.json",
        "blind",
        "blind",
        intervals={"compare_accuracy": [0.4375, 0.9375], "ring_accuracy": {"0-5m": [1.0, 1.0]}},
    )
    t2b = tables_mod.table_grounding(_store(doc), paper)
    cell = _row(t2b, "blind").cells[names.index("Compare")]
    assert cell.title == "95% scene-bootstrap interval [0.438, 0.938] over 12 scenes"
    ring = _row(t2b, "blind").cells[names.index("Ring 0-5m")]  # nested per band
    assert ring.title == "95% scene-bootstrap interval [1.000, 1.000] over 12 scenes"
    few = _doc("blind.stage1.json", "few", "blind", intervals={"compare_accuracy": [0.25, 0.75]},
               provenance={"bootstrap_unit": "scene", "bootstrap_clusters": 4, "few_clusters": True})  # fmt: skip
    cell = _row(tables_mod.table_grounding(_store(few), paper), "few").cells[names.index("Compare")]
    assert cell.title == (
        "95% scene-bootstrap interval [0.250, 0.750] over 4 scenes (fewer than 10 scenes: few_clusters)"
    )


def test_every_measured_row_says_what_it_was_measured_on(tables):
    for table in tables.values():
        for row in table.rows:
            where = row.cells[-1].text
            if row.kind == "measured" and table.key == "IV":
                # a calibration report names no dataset (yet): the row names the report and raters
                assert where == "calibration calibration.json, 2 rater(s)"
            elif row.kind in ("measured", "reference"):
                assert "synth v1.0-synth" in where and "dataset 1.0.0" in where and "test" in where
                assert row.provenance  # the long form: results file, sha256, git commit
            elif table.key == "I" and row.cells[1].text in tables_mod.SPEC_REFERENCES:
                assert where == "SPEC section 12"  # the reference baselines are not the paper's
            else:
                assert where.startswith("paper [")


def test_measured_provenance_long_form(store):
    run = store.runs[0]
    assert (
        run.provenance.short() == "synth v1.0-synth, dataset 1.0.0, stage1/test, 48 records"
    )  # 6 x 8 frames
    assert "predictions sha256 " + run.results["predictions"]["sha256"] in run.provenance.long()
    assert "git " + "0" * 40 in run.provenance.long()  # generate.py's fixed commit


def test_paper_rows_carry_the_papers_tables(tables):
    """The values themselves are checked against the paper's text in tests/test_paper_results.py;
    here, that the tables show them in the right rows and columns."""
    t3 = tables["III"]
    assert [r.cells[0].text for r in t3.rows if r.kind == "paper"] == [
        "A: 6-cam ZS 2B (paper)",
        "B: BEV ZS 2B (paper)",
        "C: BEV FT 2B (paper)",
        "D: BEV ZS 8B (paper)",
    ]
    assert _cell(t3, "C: BEV FT 2B (paper)", "Q1 approach rate") == "0.533"
    assert _cell(t3, "C: BEV FT 2B (paper)", "Q6 uncertainty") == "0.722"
    assert _cell(t3, "D: BEV ZS 8B (paper)", "Q4 blind spots") == "0.552"
    # the paper's composite and judge average are not set beside ours (SPEC section 10)
    assert _cell(t3, "C: BEV FT 2B (paper)", "Composite (equal weight over types)") == DASH
    assert _cell(t3, "B: BEV ZS 2B (paper)", "Judge avg (1-5)") == DASH
    assert _cell(t3, "A: 6-cam ZS 2B (paper)", "Judge") == "Gemma 4 (31B)"
    t5 = tables["V"]
    assert _cell(t5, "B: ZS 2B (paper)", "Degeneration") == "0.941 (94.1%)"  # B's, not D's
    assert _cell(t5, "D: ZS 8B (paper)", "Degeneration") == "0.522 (52.2%)"
    assert _cell(t5, "D: ZS 8B (paper)", "EB recall (read)") == "0.108 (10.8%)"  # over read records
    assert _cell(t5, "C: MoRAL (paper)", "Severity error") == "+0.347"  # over every Q5 record
    assert _cell(t5, "B: ZS 2B (paper)", "Severity error (read)") == "-0.445"
    assert _cell(t5, "C: MoRAL (paper)", "Phantom brake") == DASH  # not published
    t4 = tables["IV"]
    assert _cell(t4, "C: MoRAL FT 2B (paper)", "Reference mean") == "3.18"
    assert _cell(t4, "A: 6-cam ZS 2B (paper)", "Reference mean") == "1.70"
    assert _cell(t4, "B: BEV ZS 2B (paper)", "Primary failure mode") == "Non-English output, format collapse"
    assert _cell(t4, "D: BEV ZS 8B (paper)", "N") == "10"
    t6 = tables["VI"]
    assert _cell(t6, "MoRAL (paper)", "Latency mean (s)") == "5.7"
    assert _cell(t6, "MoRAL (paper)", "English rate") == "1.000 (100%)"
    assert _cell(tables["I"], "Condition C (paper)", "Trainable params") == "14.4M (Stage 1) + 52M (Stage 2)"


def test_paper_cells_show_the_published_form(tables):
    assert _cell(tables["II"], "MoRAL S1 (paper)", "Parse") == "0.994 (803/808)"
    assert _cell(tables["II"], "MoRAL S1 (paper)", "Zone F1 (frame)") == "0.89"  # plain decimals verbatim
    assert _cell(tables["II"], "MoRAL S1 (paper)", "Zone F1") == DASH  # cannot be a micro F1
    assert _cell(tables["II"], "Base 2B (ZS) (paper)", "Unique") == "0.076 (53/694)"
    assert _cell(tables["IIb"], "MoRAL S1 (paper)", "Ring 10-20m") == "0.710"
    assert _cell(tables["IIb"], "MoRAL S1 (paper)", "Ring 20-30m") == "—"  # the paper gives none
    assert (
        _row(tables["II"], "MoRAL S1 (paper)").cells[3].title == "paper, Table II, row MoRAL S1, column Parse"
    )
    names = [c.name for c in tables["IIb"].columns]
    zone_p = _row(tables["IIb"], "MoRAL S1 (paper)").cells[names.index("Zone P")]
    assert zone_p.title == (
        'paper, text (Stage 1: BEV Vocabulary Learnability): "Zone F1 of 0.89 (precision 0.91, recall 0.90)"'
    )


def test_without_paper_only_measured_rows(store, paper):
    for table in tables_mod.build_tables(store, paper, include_paper=False):
        assert all(r.kind in ("measured", "reference") for r in table.rows), table.key


def test_markdown_escapes_pipes_and_markup(paper, tmp_path):
    doc = json.loads((RESULTS / "oracle.stage1.json").read_text())
    doc["run"]["name"] = "a|b <i>x</i>"
    doc["run"]["model"] = "m_1 & 50% {x}"
    (tmp_path / "r.json").write_text(json.dumps(doc))
    t2 = {t.key: t for t in tables_mod.build_tables(store_mod.load_store([tmp_path]), paper)}["II"]
    line = next(x for x in tables_mod.to_markdown(t2).splitlines() if x.startswith("| a"))
    assert line.startswith(r"| a\|b &lt;i&gt;x&lt;/i&gt; | oracle | m_1 &amp; 50% {x} |")
    tex = tables_mod.to_latex(t2)
    assert (
        r"a\textbar{}b \textless{}i\textgreater{}x\textless{}/i\textgreater{} & oracle & m\_1 \& 50\% \{x\}"
        in tex
    )


def test_a_run_name_cannot_become_a_markdown_link(paper, tmp_path):
    """A hostile run name or meta field stays text: no `[text](url)` link, no `![img](url)`."""
    doc = json.loads((RESULTS / "oracle.stage1.json").read_text())
    doc["run"]["name"] = "[l](javascript:alert(1))"
    doc["run"]["model"] = "![x](http://127.0.0.1:9/p.png)"
    (tmp_path / "r.json").write_text(json.dumps(doc))
    t2 = {t.key: t for t in tables_mod.build_tables(store_mod.load_store([tmp_path]), paper)}["II"]
    line = next(x for x in tables_mod.to_markdown(t2).splitlines() if "javascript" in x)
    assert line.startswith(r"| \[l\](javascript:alert(1)) | oracle | !\[x\](http://127.0.0.1:9/p.png) |")
    assert "](" not in line.replace("\\](", "")  # every closing bracket before a paren is escaped


def test_latex_is_booktabs_with_paper_rows_after_a_rule(tables):
    tex = tables_mod.to_latex(tables["V"])
    lines = tex.splitlines()
    assert lines[lines.index(r"\toprule") + 2] == r"\midrule"
    body = lines[lines.index(r"\toprule") + 3 : lines.index(r"\bottomrule")]
    # the measured row (tiny-B), a rule, the reference rows (blind, oracle), a rule, then the
    # paper's three rows (B, C, D) in italics
    assert [x.split(" & ")[0] for x in body] == [
        "tiny-B",
        r"\midrule",
        "blind",
        "oracle",
        r"\midrule",
        r"\textit{B: ZS 2B (paper)}",
        r"\textit{C: MoRAL (paper)}",
        r"\textit{D: ZS 8B (paper)}",
    ]
    assert body[5].startswith(r"\textit{B: ZS 2B (paper)} & \textit{B}")
    assert r"\textit{0.941 (94.1\%)}" in body[5]


def test_save_results_round_trips(tmp_path):
    doc = json.loads((RESULTS / "tiny-B.stage2.json").read_text())
    path = store_mod.save_results(doc, tmp_path, name="tiny B/v1")
    assert path.name == "tiny_B_v1.stage2.json"
    assert json.loads(path.read_text()) == doc
    (run,) = store_mod.load_store([tmp_path]).runs
    assert run == store_mod.parse_results(doc, str(path))
    assert run.judge.per_question["decision"] == 0.2
    assert run.edge["tokens_per_s"] == 118.5


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        # the results contract (moral_bench.results.read_results) names the field
        (lambda d: d.pop("metrics"), "field \"metrics\": 'metrics' is a required property"),
        (lambda d: d["dataset"].update(config="stage3"), "field \"dataset.config\": 'stage3'"),
        (
            lambda d: d["predictions"].update(records="12"),
            "field \"predictions.records\": '12' is not of type",
        ),
        (lambda d: d["run"].update(name=None), "field \"run.name\": None is not of type 'string'"),
        (lambda d: d.update(schema="moral-bench/results/v2"), "results v1 and v2 predate SPEC v1.2"),
        (lambda d: d.update(schema="other/v9"), '"schema" must be "moral-bench/results/v3"'),
        # the old {qt: composite} judge shape is no longer read
        (
            lambda d: d["judge"]["per_question"].update(decision=0.5),
            "field \"judge.per_question.decision\": 0.5 is not of type 'object'",
        ),
    ],
)
def test_bad_results_name_file_and_field(tmp_path, mutate, message):
    doc = json.loads((RESULTS / "blind.stage2.json").read_text())
    mutate(doc)
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(BadInput) as err:
        store_mod.load_store([tmp_path])
    assert str(tmp_path / "bad.json") in str(err.value)
    assert message in str(err.value)


def test_invalid_json_names_the_line(tmp_path):
    (tmp_path / "x.json").write_text('{\n  "schema": ,\n}')
    with pytest.raises(BadInput, match=r"x.json line 2: invalid JSON"):
        store_mod.load_store([tmp_path])


def test_cli_writes_every_output(tmp_path, capsys):
    out = tmp_path / "board"
    assert main(["leaderboard", str(RESULTS), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "read 6 results file(s) and 1 calibration file(s)" in printed
    assert f"page:    {out / 'index.html'}" in printed
    assert (out / "tables.md").read_text() == (GOLDEN / "tables.md").read_text()
    assert (out / "tables.tex").read_text() == (GOLDEN / "tables.tex").read_text()
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "action_confusion.png",
        "composite_by_condition.png",
        "per_question_radar.png",
        "ring_accuracy_by_band.png",
    ]


def test_cli_bad_input_exits_2(tmp_path, capsys):
    shutil.copy(RESULTS / "blind.stage1.json", tmp_path / "a.json")
    (tmp_path / "b.json").write_text("[]")
    assert main(["leaderboard", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "b.json: must hold a JSON object, got list" in capsys.readouterr().err


def _fake_compare(calls, significant=True, provenance=None):
    """A compare that returns fixed entries (the shape moral_bench.compare.compare returns)."""

    def entry(a, b, interval, p, marked):
        return {"a": a, "b": b, "difference": None if a is None or b is None else b - a,
                "interval": interval, "p_value": p, "significant": marked}  # fmt: skip

    def fake(a, b):
        calls.append((a["run"]["name"], b["run"]["name"]))
        return {
            "metrics": {
                "eb_recall": entry(0.25, 0.5, [0.1, 0.4], 0.004, significant),
                "degeneration_rate": entry(0.3, 0.2, [-0.3, 0.05], 0.2, False),
                "severity_error": entry(None, 0.1, None, None, False),
            },
            "per_question": {},
            "judge": {"composite": entry(0.4, 0.6, [0.05, 0.35], 0.01, significant)},
            "provenance": provenance if provenance is not None else {"bootstrap_unit": "scene", "clusters": 12},
        }  # fmt: skip

    return fake


def _three_runs(config="stage2", unit="scene", clusters=12, few=False):
    """tiny-B, blind and oracle of one config, as hand-made results with the given bootstrap."""
    docs = [
        _doc(f"{name}.{config}.json", name, cond)
        for name, cond in (("tiny-B", "B"), ("blind", "blind"), ("oracle", "oracle"))
    ]
    runs = [replace(r, bootstrap=store_mod.Bootstrap(unit, clusters, few)) for r in _store(*docs).runs]
    return store_mod.Store(runs=runs)


def test_paired_differences_mark_intervals_that_exclude_zero():
    """Table VII-b from a fake compare: X - Y for X before Y in condition order is compare's
    B - A with A = Y, B = X; 12 scenes, so the marks stand."""
    calls = []
    table = tables_mod.table_differences(_three_runs(), "stage2", _fake_compare(calls))
    assert calls == [("blind", "tiny-B"), ("oracle", "tiny-B"), ("oracle", "blind")]
    assert [r.cells[0].text for r in table.rows] == ["tiny-B - blind", "tiny-B - oracle", "blind - oracle"]
    assert _cell(table, "tiny-B - blind", "Cond.") == "B - blind"
    eb = _row(table, "tiny-B - oracle").cells[[c.name for c in table.columns].index("EB recall")]
    assert (eb.text, eb.sort) == ("+0.250 *", 0.25)
    assert eb.title == "0.500 - 0.250; paired 95% scene-bootstrap interval [0.100, 0.400]; p = 0.004"
    assert _cell(table, "blind - oracle", "Degeneration") == "-0.100"  # interval holds 0: no mark
    assert _cell(table, "blind - oracle", "Severity error") == DASH  # one side n/a
    assert _cell(table, "blind - oracle", "Correct (Q5)") == DASH  # not in compare's output
    assert _cell(table, "blind - oracle", "Balanced acc.") == DASH
    assert _cell(table, "blind - oracle", "Composite") == "+0.200 *"  # compare's judge block
    assert _cell(table, "blind - oracle", "Measured on").endswith("64 records; paired over 12 scenes")
    assert "fewer than 10 scenes" in table.caption


def test_paired_differences_with_few_scenes_mark_nothing():
    """SPEC section 10: with fewer than 10 scenes (few_clusters) the leaderboard marks no
    difference, though compare's interval excludes 0; the cell and the row say why."""
    few_runs = _three_runs(clusters=7, few=True)
    seven = {"bootstrap_unit": "scene", "clusters": 7}
    table = tables_mod.table_differences(few_runs, "stage2", _fake_compare([], provenance=seven))
    names = [c.name for c in table.columns]
    eb = _row(table, "tiny-B - oracle").cells[names.index("EB recall")]
    assert eb.text == "+0.250"
    assert eb.title.endswith("; p = 0.004; not marked: fewer than 10 scenes (few_clusters)")
    assert _cell(table, "blind - oracle", "Composite") == "+0.200"
    assert _cell(table, "blind - oracle", "Measured on").endswith(
        "paired over 7 scenes; not marked: fewer than 10 scenes (few_clusters)"
    )
    # the comparison's own flag is enough (the runs' provenance without it)
    flagged = _fake_compare([], provenance={"bootstrap_unit": "scene", "clusters": 9, "few_clusters": True})
    table = tables_mod.table_differences(_three_runs(), "stage2", flagged)
    assert _cell(table, "tiny-B - oracle", "EB recall") == "+0.250"
    # results written before v1.2 resampled frames: the tooltip says so
    table = tables_mod.table_differences(
        _three_runs(unit="frame", clusters=None),
        "stage2",
        _fake_compare([], provenance={"frames": 8}),
    )
    eb = _row(table, "tiny-B - oracle").cells[names.index("EB recall")]
    assert (eb.text, eb.title) == (
        "+0.250 *",
        "0.500 - 0.250; paired 95% frame-bootstrap interval [0.100, 0.400]; p = 0.004",
    )
    assert _cell(table, "tiny-B - oracle", "Measured on").endswith("64 records; paired over 8 frames")


def test_paired_differences_a_refused_pair_says_why():
    """compare refuses runs that scored different records (v1.2): the pair stays a row, all
    dashes, naming the refusal."""

    def refusing(a, b):
        raise BadInput("compare: the two results scored different records (scored_ids_sha256 differs)")

    table = tables_mod.table_differences(_three_runs("stage1"), "stage1", refusing)
    row = _row(table, "tiny-B - oracle")
    assert [c.text for c in row.cells[2:-1]] == [DASH] * len(tables_mod.DIFFERENCE_METRICS["stage1"])
    assert row.cells[-1].text == (
        "not compared: compare: the two results scored different records (scored_ids_sha256 differs)"
    )


def test_paired_differences_with_the_real_compare(store, tmp_path):
    """The fixtures hold one scene (tests/data/results/generate.py): the scene bootstrap has no
    interval and few_clusters holds, so even tiny-B's -1 in every frame is not marked."""
    t7 = {t.key: t for t in tables_mod.build_tables(store, paper_mod.load_paper())}["VIIb"]
    assert _cell(t7, "tiny-B - oracle", "Parse") == "-1.000"
    assert _cell(t7, "tiny-B - oracle", "Degeneration") == "+1.000"
    assert _cell(t7, "tiny-B - oracle", "Measured on").endswith(
        "paired over 1 scene; not marked: fewer than 10 scenes (few_clusters)"
    )
    # a results file against a copy of itself: difference 0 wherever both are defined, not marked
    doc = json.loads((RESULTS / "oracle.stage2.json").read_text())
    (tmp_path / "oracle.json").write_text(json.dumps(doc))
    doc["run"]["name"] = "oracle-again"
    (tmp_path / "again.json").write_text(json.dumps(doc))
    (table,) = [
        t
        for t in tables_mod.build_tables(store_mod.load_store([tmp_path]), paper_mod.load_paper())
        if t.key == "VIIb"
    ]
    (row,) = table.rows
    assert row.cells[0].text == "oracle - oracle-again"
    cells = dict(zip([c.name for c in table.columns][2:-1], [c.text for c in row.cells[2:-1]], strict=True))
    assert cells["Parse"] == cells["Correct (Q5)"] == cells["Balanced acc."] == "+0.000"
    assert set(cells.values()) <= {"+0.000", DASH}


def test_table_iv_puts_judge_judge_beside_judge_human(paper):
    doc = json.loads((RESULTS / "calibration.json").read_text(encoding="utf-8"))
    human = store_mod.parse_calibration(doc, "human.json")
    other = dict(
        doc, reference={"kind": "judge", "model": "second-judge", "rubric_version": "1", "errors": {}}
    )
    judge = store_mod.parse_calibration(other, "judge.json")
    table = tables_mod.table_human(store_mod.Store(calibrations=[human, judge]), paper)
    names = [c.name for c in table.columns]
    against = [r.cells[names.index("Against")].text for r in table.rows if r.kind == "measured"]
    per_file = len(human.per_condition) + 1  # conditions and the overall row
    assert against == ["human"] * per_file + ["judge second-judge"] * per_file


# --- protocol v1.2: results dicts written by hand ---------------------------------------------
# Each starts from a fixture document read as plain JSON (no schema check: these are the v1.2
# keys as the results contract names them) and sets every value the test asserts.

SCENE = {"bootstrap_unit": "scene", "bootstrap_clusters": 12, "few_clusters": False}


def _doc(base: str, name: str, condition=None, metrics=None, intervals=None, provenance=None, **blocks):
    doc = json.loads((RESULTS / base).read_text(encoding="utf-8"))
    doc["run"].update(name=name, condition=condition, model=None, backend=None, edge=blocks.pop("edge", None))
    doc["metrics"].update(metrics or {})
    doc["intervals"].update(intervals or {})
    doc["provenance"].update(SCENE if provenance is None else provenance)
    for key, value in blocks.items():
        doc[key].update(value)
    return doc


def _store(*docs) -> store_mod.Store:
    runs = [store_mod.parse_results(d, f"{d['run']['name']}.json") for d in docs]
    return store_mod.Store(runs=sorted(runs, key=lambda r: r.sort_key))


def test_table_two_shows_the_v12_stage1_metrics():
    """A reader of 4 frames (32 scan zones): TP 6, FP 2, FN 4, TN 20; 3 of its 6 TP zones within
    20%, 2 clutter zones of 4 called empty. The leaderboard prints what the results say."""
    tp, fp, fn, tn = 6, 2, 4, 20
    mcc = (tp * tn - fp * fn) / ((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)) ** 0.5
    metrics = {
        "zone_f1": 2 * tp / (2 * tp + fp + fn),
        "zone_f1_frame": (1.0 + 0.5 + 0.8 + 0.0) / 4,
        "zone_mcc": mcc,
        "within_20pct": 3 / 6,
        "within_20pct_occupied": 3 / (tp + fn),
        "clutter_rejection_rate": 2 / 4,
    }
    doc = _doc("oracle.stage1.json", "reader", "C", metrics, {"zone_mcc": [0.25, 0.75]})
    t2 = tables_mod.table_readability(_store(doc), paper_mod.load_paper())
    assert _cell(t2, "reader", "Zone F1") == f"{12 / 18:.3f}" == "0.667"
    assert _cell(t2, "reader", "Zone F1 (frame)") == "0.575"
    assert _cell(t2, "reader", "Zone MCC") == f"{(120 - 8) / (8 * 10 * 22 * 24) ** 0.5:.3f}" == "0.545"
    assert _cell(t2, "reader", "Within 20%") == "0.500"
    assert _cell(t2, "reader", "Within 20% (occupied)") == "0.300"  # the 4 FN zones count as not within
    assert _cell(t2, "reader", "Clutter rejection") == "0.500"
    mcc_cell = _row(t2, "reader").cells[[c.name for c in t2.columns].index("Zone MCC")]
    assert mcc_cell.title == "95% scene-bootstrap interval [0.250, 0.750] over 12 scenes"
    # null (an empty denominator: no clutter in any truth-empty zone) prints as the dash, not 0
    doc = _doc("oracle.stage1.json", "clean", "C", {"clutter_rejection_rate": None, "zone_mcc": 0.0})
    t2 = tables_mod.table_readability(_store(doc), paper_mod.load_paper())
    assert (_cell(t2, "clean", "Clutter rejection"), _cell(t2, "clean", "Zone MCC")) == (DASH, "0.000")


def test_the_papers_zone_f1_stands_beside_the_frame_mean():
    paper = paper_mod.load_paper()
    (moral,) = [r for r in paper.rows_for("II") if r.label == "MoRAL S1"]
    low, high = tables_mod.micro_f1_range(moral)  # precision 0.91 +- 0.005, recall 0.90 +- 0.005
    assert (low, high) == (2 * 0.905 * 0.895 / (0.905 + 0.895), 2 * 0.915 * 0.905 / (0.915 + 0.905))
    assert (f"{low:.3f}", f"{high:.3f}") == ("0.900", "0.910")  # 0.89 (+- 0.005) lies outside
    assert tables_mod.not_micro(moral) == (low, high)
    # a printed F1 that a micro F1 of its precision and recall allows stays in the micro column
    consistent = replace(moral, values={**moral.values, "zone_f1": paper_mod.PaperValue(0.9, "0.90", {})})
    assert tables_mod.not_micro(consistent) is None
    assert paper_rows_mod.stage1_placement(consistent, "zone_f1") == ("zone_f1", "")
    t2 = tables_mod.table_readability(store_mod.Store(), paper)
    names = [c.name for c in t2.columns]
    row = _row(t2, "MoRAL S1 (paper)")
    frame, micro = row.cells[names.index("Zone F1 (frame)")], row.cells[names.index("Zone F1")]
    assert (frame.text, micro.text) == ("0.89", DASH)
    assert frame.title == (
        "paper, Table II, row MoRAL S1, column Zone F1; the paper's Zone F1 0.89 cannot be a micro F1 "
        "(its precision and recall give one in [0.900, 0.910)): shown beside the frame-mean F1"
    )
    assert micro.title.endswith(": shown under Zone F1 (frame)")
    assert "cannot be a micro F1 (that would lie in [0.900, 0.910))" in t2.caption


def _q5_doc(name, condition=None, mix="paper", shortfall=0, **kw):
    """8 Q5 records, truth 4 EMERGENCY_BRAKE, 2 BRAKE, 1 MONITOR, 1 MAINTAIN, answered MAINTAIN."""
    metrics = {
        "balanced_accuracy": (0 + 0 + 0 + 1) / 4,  # recall per action: only MAINTAIN's 1/1
        "action_accuracy": 1 / 8,
        "action_accuracy_read": 1 / 8,
        "action_read_rate": 8 / 8,
        "severity_error": ((0 - 3) * 4 + (0 - 2) * 2 + (0 - 1) + 0) / 8,
        "severity_error_read": ((0 - 3) * 4 + (0 - 2) * 2 + (0 - 1) + 0) / 8,
        "under_reaction_rate": 7 / 8,
        "under_reaction_rate_read": 7 / 8,
        "over_reaction_rate": 0 / 8,
        "eb_recall": 0 / 4,
        "eb_recall_read": 0 / 4,
        "eb_precision": None,  # never says EMERGENCY_BRAKE: an empty denominator
        "phantom_brake_rate": 0 / 4,
        "degeneration_rate": 0.0,
    }
    doc = _doc("oracle.stage2.json", name, condition, metrics, **kw)
    doc["metric_info"]["balanced_accuracy"] = {"actions": ["MAINTAIN", "MONITOR", "BRAKE", "EMERGENCY_BRAKE"]}
    q5 = {"MAINTAIN": 1, "MONITOR": 1, "BRAKE": 2, "EMERGENCY_BRAKE": 4}
    doc["dataset"]["action_mix"] = {
        "mode": mix,
        "actions": {
            "decision": q5,
            "counterfactual": {"MAINTAIN": 2, "MONITOR": 2, "BRAKE": 2, "EMERGENCY_BRAKE": 2},
        },
        "target_actions": {"decision": {**q5, "EMERGENCY_BRAKE": 4 + shortfall, "MAINTAIN": 1 - shortfall}},
        "shortfall": {"decision": shortfall, "counterfactual": 0},
    }
    return doc


def test_table_five_shows_the_v12_safety_metrics_and_the_mix():
    doc = _q5_doc("constant:maintain", edge={"baseline": "constant:maintain"})
    t5 = tables_mod.table_safety(_store(doc), paper_mod.load_paper())
    row = "constant:maintain"
    assert _cell(t5, row, "Q5 mix") == "EB 4/8, BRAKE 2/8, MONITOR 1/8, MAINTAIN 1/8 (paper)"
    assert _cell(t5, row, "Balanced acc.") == "0.250"
    assert _cell(t5, row, "Correct (Q5)") == _cell(t5, row, "Correct (read)") == "0.125"
    assert _cell(t5, row, "Action read") == "1.000"
    assert _cell(t5, row, "Severity error") == _cell(t5, row, "Severity error (read)") == "-2.125"
    assert _cell(t5, row, "Under-reaction") == _cell(t5, row, "Under-reaction (read)") == "0.875"
    assert _cell(t5, row, "Over-reaction") == "0.000"
    assert _cell(t5, row, "EB recall") == _cell(t5, row, "EB recall (read)") == "0.000"
    assert _cell(t5, row, "EB precision") == DASH  # null, never 0
    assert _cell(t5, row, "Phantom brake") == "0.000"
    names = [c.name for c in t5.columns]
    cells = _row(t5, row).cells
    assert (
        cells[names.index("Balanced acc.")].title
        == "mean per-class recall over MAINTAIN, MONITOR, BRAKE, EMERGENCY_BRAKE"
    )
    mix = cells[names.index("Q5 mix")]
    assert mix.sort == 4 / 8
    assert mix.title == (
        "Q5 truth actions of the evaluation split, achieved (paper mix); target EB 4/8, BRAKE 2/8, "
        "MONITOR 1/8, MAINTAIN 1/8; Q8 EB 2/8, BRAKE 2/8, MONITOR 2/8, MAINTAIN 2/8"
    )
    # a split that could not supply its target: the shortfall is printed
    short = _q5_doc("short", "C", shortfall=1)
    t5 = tables_mod.table_safety(_store(short), paper_mod.load_paper())
    assert (
        _cell(t5, "short", "Q5 mix")
        == "EB 4/8, BRAKE 2/8, MONITOR 1/8, MAINTAIN 1/8 (paper), 1 short of target"
    )


def test_the_papers_b_and_d_stand_beside_the_read_metrics():
    """B's Correct 24.8% is no k/288 (71/288 = 0.2465, 72/288 = 0.2500) and D's 22.3% none either
    (64/288 = 0.2222): both were counted over read records; C's 30.6% is 88/288 = 0.3056 and its EB
    recall 47.8% is 77/161, over every record."""
    paper = paper_mod.load_paper()
    by = {r.condition: r for r in paper.rows_for("V")}
    assert tables_mod.paper_basis(by["B"]) == ("read", "24.8% is no count of 288 (71/288 = 0.2465)")
    assert tables_mod.paper_basis(by["C"]) == ("all", "")
    assert tables_mod.paper_basis(by["D"]) == ("read", "22.3% is no count of 288 (64/288 = 0.2222)")
    assert f"{88 / 288:.3f}" == "0.306" and f"{77 / 161:.3f}" == "0.478"
    t5 = tables_mod.table_safety(store_mod.Store(), paper)
    b, c, d = "B: ZS 2B (paper)", "C: MoRAL (paper)", "D: ZS 8B (paper)"
    assert (_cell(t5, b, "Correct (Q5)"), _cell(t5, b, "Correct (read)")) == (DASH, "0.248 (24.8%)")
    assert (_cell(t5, c, "Correct (Q5)"), _cell(t5, c, "Correct (read)")) == ("0.306 (30.6%)", DASH)
    assert (_cell(t5, d, "EB recall"), _cell(t5, d, "EB recall (read)")) == (DASH, "0.108 (10.8%)")
    assert (_cell(t5, c, "EB recall"), _cell(t5, c, "EB recall (read)")) == ("0.478 (47.8%)", DASH)
    assert (_cell(t5, d, "Severity error"), _cell(t5, d, "Severity error (read)")) == (DASH, "-0.788")
    # D's "60.0% of Q5 records predict less severe actions": 156/260, no count of 288
    assert (_cell(t5, d, "Under-reaction"), _cell(t5, d, "Under-reaction (read)")) == (DASH, "0.600 (60.0%)")
    assert f"{156 / 260:.3f}" == "0.600" and round(0.6 * 288) / 288 != 0.6
    assert _cell(t5, b, "Degeneration") == "0.941 (94.1%)"  # over all records, for every condition
    assert _cell(t5, c, "Q5 mix") == "EB 161/288"
    names = [x.name for x in t5.columns]
    read = _row(t5, b).cells[names.index("Correct (read)")]
    assert read.title == (
        "paper, Table V, row B: ZS 2B, column Correct; over the Q5 records whose action the paper read: "
        "24.8% is no count of 288 (71/288 = 0.2465)"
    )
    assert "The paper's rows B and D stand in the (read) columns" in t5.caption


def test_reference_baselines_are_reference_rows_after_the_models():
    """Runs are told apart by the sidecar's baseline key, the condition, or the run name."""
    docs = [
        _q5_doc("constant:maintain", edge={"baseline": "constant:maintain"}),
        _q5_doc("run-7", edge={"baseline": "emergency_brake"}),  # a bare constant name in the sidecar
        _q5_doc("constant:ttc_inf.stage2"),  # the run name, its config suffix removed
        _q5_doc("pixel", condition="pixel-reader"),
        _q5_doc("oracle", condition="oracle"),
        _q5_doc("blind", condition="B"),  # a condition-B model run named blind is no reference
        _q5_doc("moral", condition="C"),
        _q5_doc("other", condition="E"),
    ]
    store = _store(*docs)
    assert [(r.name, r.reference) for r in store.runs] == [
        ("blind", None),
        ("moral", None),
        ("other", None),
        ("oracle", "oracle"),
        ("pixel", "pixel-reader"),
        ("constant:maintain", "constant:maintain"),
        ("run-7", "constant:emergency_brake"),
        ("constant:ttc_inf.stage2", "constant:ttc_inf"),
    ]
    t5 = tables_mod.table_safety(store, paper_mod.load_paper())
    kinds = [(r.cells[0].text, r.kind) for r in t5.rows if r.kind != "paper"]
    assert [k for _, k in kinds] == ["measured"] * 3 + ["reference"] * 5
    assert _cell(t5, "run-7", "Cond.") == "constant:emergency_brake"
    assert _cell(t5, "run-7", "Model") == "reference: none: every action EMERGENCY_BRAKE"
    assert _cell(t5, "pixel", "Model") == "reference: BEV pixels only (classical image reading, never truth)"
    spec_rows = [r.cells[1].text for r in tables_mod.table_conditions(store, paper_mod.load_paper()).rows
                 if r.cells[-1].text == "SPEC section 12"]  # fmt: skip
    assert spec_rows == list(paper_mod.REFERENCE_BASELINES)
    tex = tables_mod.to_latex(t5).splitlines()
    firsts = [x.split(" & ")[0] for x in tex[tex.index(r"\toprule") + 3 : tex.index(r"\bottomrule")]]
    assert firsts[:10] == ["blind", "moral", "other", r"\midrule", "oracle", "pixel", "constant:maintain",
                           "run-7", "constant:ttc\\_inf.stage2", r"\midrule"]  # fmt: skip


def test_table_three_labels_the_composite_and_keeps_the_papers_composite_apart():
    doc = _doc("tiny-B.stage2.json", "judged", "C")
    doc["judge"].update(
        composite=None,  # one record unjudged under the policy "null"
        judge_avg=None,
        judge_errors=1,
        unjudged=1,
        judge_errors_policy="null",
        guardrails={
            "broken": {"id": 5, "adjusted": 3},
            "action_wrong": {"id": 2, "adjusted": 1},
            "tags_out_of_order": {"id": 6, "adjusted": 2},
        },
    )
    doc["judge"]["per_question"]["decision"]["composite"] = None
    paper = paper_mod.load_paper()
    t3 = tables_mod.table_judge(_store(doc), paper)
    composite = "Composite (equal weight over types)"
    assert composite in [c.name for c in t3.columns]
    assert _cell(t3, "judged", composite) == DASH  # null, never 0
    assert _cell(t3, "judged", "Q5 decision") == DASH
    assert _cell(t3, "judged", "Q1 approach rate") == "0.200"
    assert _cell(t3, "judged", "Unjudged") == "1"
    assert _cell(t3, "judged", "Judge errors policy") == "null"
    assert _cell(t3, "judged", "Lowered by guardrail") == "(2) 1, (5) 3, (6) 2"
    # the paper's per-question scores beside ours; its composite only in the tooltip and caption
    c = "C: BEV FT 2B (paper)"
    assert (_cell(t3, c, "Q5 decision"), _cell(t3, c, composite)) == ("0.555", DASH)
    means = {
        "A": (0.361 + 0.323 + 0.352 + 0.374 + 0.450 + 0.247 + 0.347 + 0.396) / 8,
        "B": (0.241 + 0.227 + 0.243 + 0.287 + 0.287 + 0.256 + 0.304 + 0.268) / 8,
        "C": (0.533 + 0.432 + 0.502 + 0.534 + 0.555 + 0.722 + 0.509 + 0.705) / 8,
        "D": (0.362 + 0.353 + 0.373 + 0.552 + 0.399 + 0.588 + 0.481 + 0.407) / 8,
    }
    assert {k: f"{v:.4f}" for k, v in means.items()} == {
        "A": "0.3563",
        "B": "0.2641",
        "C": "0.5615",
        "D": "0.4394",
    }
    assert t3.caption.endswith(
        "its composites (A 0.362, B 0.266, C 0.565, D 0.439) are not the equal-weight means of its own "
        "per-question scores (A 0.3563, B 0.2641, C 0.5615, D 0.4394)."
    )
    names = [x.name for x in t3.columns]
    assert _row(t3, c).cells[names.index(composite)].title == (
        "not set beside ours: the paper's composite 0.565 (Table III, row Composite, column C) is a mean "
        "over its records, not over its eight per-question scores, whose equal-weight mean is 0.5615"
    )


def test_results_without_the_v12_keys_still_load_with_empty_cells():
    """A results file from before v1.2 (frame bootstrap, no new metrics, no mix, no judge policy)."""
    doc = json.loads((RESULTS / "blind.stage2.json").read_text(encoding="utf-8"))
    for key in ("bootstrap_clusters", "few_clusters"):
        doc["provenance"].pop(key, None)
    doc["provenance"]["bootstrap_unit"] = "frame"
    doc["dataset"].pop("action_mix", None)
    doc["predictions"].pop("scored_ids_sha256", None)
    for key in ("judge_errors_policy", "unjudged"):
        doc["judge"].pop(key, None)
    for key in ("balanced_accuracy", "action_accuracy_read", "under_reaction_rate"):
        doc["metrics"].pop(key, None)
    doc["intervals"]["action_accuracy"] = [0.0, 0.25]
    run = store_mod.parse_results(doc, "old.json")
    assert (run.bootstrap, run.action_mix, run.provenance.scored_ids_sha256) == (
        store_mod.Bootstrap("frame", None, False),
        None,
        None,
    )
    assert (run.judge.errors_policy, run.judge.unjudged) == (None, None)
    t5 = tables_mod.table_safety(store_mod.Store(runs=[run]), paper_mod.load_paper())
    name = doc["run"]["name"]
    assert [_cell(t5, name, c) for c in ("Q5 mix", "Balanced acc.", "Correct (read)", "Under-reaction")] == [
        DASH
    ] * 4
    correct = _row(t5, name).cells[[c.name for c in t5.columns].index("Correct (Q5)")]
    assert correct.title == "95% frame-bootstrap interval [0.000, 0.250]"
    t3 = tables_mod.table_judge(store_mod.Store(runs=[run]), paper_mod.load_paper())
    assert (_cell(t3, name, "Unjudged"), _cell(t3, name, "Judge errors policy")) == (DASH, DASH)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda d: d["provenance"].update(few_clusters="yes"),
            "provenance.few_clusters must be true or false",
        ),
        (
            lambda d: d["provenance"].update(bootstrap_clusters=1.5),
            "provenance.bootstrap_clusters must be an integer",
        ),
        (
            lambda d: d["dataset"].update(
                action_mix={
                    "mode": "paper",
                    "actions": {"decision": {"BRAKE": "3"}},
                    "target_actions": {"decision": {"BRAKE": 3}},
                    "shortfall": {"decision": 0},
                }
            ),
            "field \"dataset.action_mix.actions.decision.BRAKE\": '3' is not of type 'integer'",
        ),
        (lambda d: d["judge"].update(unjudged=-0.5), 'field "judge.unjudged": -0.5 is not of type'),
        (
            lambda d: d["judge"].update(judge_errors_policy=0),
            'field "judge.judge_errors_policy": 0 is not one of',
        ),
        (
            lambda d: d["judge"].update(guardrails={"broken": {"adjusted": 1}}),
            "field \"judge.guardrails.broken.id\": 'id' is a required property",
        ),
        (
            lambda d: d["dataset"].update(action_mix={"mode": "paper", "actions": {}, "target_actions": {}}),
            "field \"dataset.action_mix.shortfall\": 'shortfall' is a required property",
        ),
    ],
)
def test_bad_v12_fields_name_the_field(mutate, message):
    doc = json.loads((RESULTS / "blind.stage2.json").read_text(encoding="utf-8"))
    mutate(doc)
    with pytest.raises(BadInput) as err:
        store_mod.parse_results(doc, "bad.json")
    assert str(err.value).startswith("bad.json: ") and message in str(err.value)


def test_robustness_marks_nothing_with_few_scenes(monkeypatch):
    """A variant whose change excludes 0 is marked over 12 scenes, not over 7 (few_clusters)."""
    clean = _doc("oracle.stage1.json", "oracle", "oracle")
    variant = _doc("oracle.stage1.json", "oracle", "oracle")
    variant["dataset"]["config"] = "stage1-no_lidar"
    entry = {
        "a": 1.0,
        "b": 0.5,
        "difference": -0.5,
        "interval": [-0.7, -0.3],
        "p_value": 0.0,
        "significant": True,
    }
    result = {"metrics": {"zone_f1": entry}, "judge": None, "provenance": {"bootstrap_unit": "scene"}}
    monkeypatch.setattr(robustness_mod, "compare", lambda a, b: result)
    cell = robustness_mod.variant_cells(clean, variant, ["zone_f1"])["zone_f1"]
    assert (cell.significant, cell.unit, cell.few_clusters) == (True, "scene", False)
    few = dict(variant, provenance=dict(variant["provenance"], few_clusters=True, bootstrap_clusters=7))
    cell = robustness_mod.variant_cells(clean, few, ["zone_f1"])["zone_f1"]
    assert (cell.significant, cell.few_clusters) == (False, True)
    shown = difference_tables_mod._paired_difference(cell)
    assert shown.text == "-0.500"
    assert shown.title == (
        "0.500 - 1.000; paired 95% scene-bootstrap interval [-0.700, -0.300]; not marked: fewer than 10 "
        "scenes (few_clusters)"
    )
