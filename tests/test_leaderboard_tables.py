"""Leaderboard store and tables: golden Markdown/LaTeX from fixed results, the paper's values,
escaping, provenance, and strict reading of results files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.leaderboard import store as store_mod
from moral_bench.leaderboard import tables as tables_mod

DATA = Path(__file__).parent / "data"
RESULTS = DATA / "results"
GOLDEN = DATA / "golden"

# Golden history (tests/data/golden/tables.md, tables.tex), newest last:
# 2026-12-13  first version: Tables I, II, II-b, III, IV, V, VI from the seven fixtures in
#             tests/data/results (oracle, blind, tiny-B on stage1 and stage2, one calibration).
# 2026-12-15  SPEC v1.1 (issue 11). The paper rows are rebuilt from the paper's own text only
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
#             measured rows show each condition's primary failure mode (issue 14).


@pytest.fixture(scope="module")
def paper():
    return store_mod.load_paper()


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
    assert _cell(t5, "tiny-B", "Severity error") == "—"  # no action read: no severity (v1.1)
    t3 = tables["III"]
    assert _cell(t3, "oracle", "Composite") == "0.949"
    assert _cell(t3, "oracle", "Judge avg (1-5)") == "4.75"
    # tiny-B: every output degenerate, so guardrail 5 sets each judged score to 1: composite 1/5,
    # raw verdicts 1,1,1,2 (one judge error) -> 0.251; 16 records lowered from 2 to 1
    assert _cell(t3, "tiny-B", "Composite") == "0.200"
    assert _cell(t3, "tiny-B", "Raw composite") == "0.251"
    assert _cell(t3, "tiny-B", "Set to 1 (degenerate)") == "16"
    assert _cell(t3, "tiny-B", "Capped (wrong action)") == "0"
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


def test_interval_goes_into_the_cell_tooltip(tables):
    names = [c.name for c in tables["IIb"].columns]
    cell = _row(tables["IIb"], "blind").cells[names.index("Compare")]  # fixture interval [0.4375, 0.9375]
    assert (cell.text, cell.sort) == ("0.688", 0.6875)
    assert cell.title == "95% bootstrap interval [0.438, 0.938]"
    ring = _row(tables["IIb"], "oracle").cells[names.index("Ring 0-5m")]  # nested per band
    assert (ring.text, ring.title) == ("1.000", "95% bootstrap interval [1.000, 1.000]")


def test_every_measured_row_says_what_it_was_measured_on(tables):
    for table in tables.values():
        for row in table.rows:
            where = row.cells[-1].text
            if row.kind == "measured" and table.key == "IV":
                # a calibration report names no dataset (yet): the row names the report and raters
                assert where == "calibration calibration.json, 2 rater(s)"
            elif row.kind == "measured":
                assert "synth v1.0-synth" in where and "dataset 1.0.0" in where and "test" in where
                assert row.provenance  # the long form: results file, sha256, git commit
            elif table.key == "I" and row.cells[1].text in ("blind", "oracle"):
                assert where == "SPEC section 12"  # the floors are not the paper's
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
    assert _cell(t3, "C: BEV FT 2B (paper)", "Composite") == "0.565"
    assert _cell(t3, "B: BEV ZS 2B (paper)", "Judge avg (1-5)") == "1.33"
    assert _cell(t3, "A: 6-cam ZS 2B (paper)", "Judge") == "Gemma 4 (31B)"
    t5 = tables["V"]
    assert _cell(t5, "B: ZS 2B (paper)", "Degeneration") == "0.941 (94.1%)"  # B's, not D's
    assert _cell(t5, "D: ZS 8B (paper)", "Degeneration") == "0.522 (52.2%)"
    assert _cell(t5, "D: ZS 8B (paper)", "EB recall") == "0.108 (10.8%)"
    assert _cell(t5, "C: MoRAL (paper)", "Severity error") == "+0.347"
    assert _cell(t5, "B: ZS 2B (paper)", "Severity error") == "-0.445"
    assert _cell(t5, "C: MoRAL (paper)", "Phantom brake") == "—"  # not published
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
    assert _cell(tables["II"], "MoRAL S1 (paper)", "Zone F1") == "0.89"  # plain decimals verbatim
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
        assert all(r.kind == "measured" for r in table.rows), table.key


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


def test_latex_is_booktabs_with_paper_rows_after_a_rule(tables):
    tex = tables_mod.to_latex(tables["V"])
    lines = tex.splitlines()
    assert lines[lines.index(r"\toprule") + 2] == r"\midrule"
    body = lines[lines.index(r"\toprule") + 3 : lines.index(r"\bottomrule")]
    # three measured rows, a rule, then the paper's three rows (B, C, D) in italics
    assert [x.startswith(r"\textit") for x in body] == [False, False, False, False, True, True, True]
    assert body[3] == r"\midrule"
    assert body[4].startswith(r"\textit{B: ZS 2B (paper)} & \textit{B}")
    assert r"\textit{0.941 (94.1\%)}" in body[4]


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
        (lambda d: d.update(schema="moral-bench/results/v1"), "results v1 predate SPEC v1.1"),
        (lambda d: d.update(schema="other/v9"), '"schema" must be "moral-bench/results/v2"'),
        # the old {qt: composite} judge shape is no longer read
        (
            lambda d: d["judge"]["per_question"].update(decision=0.5),
            "judge.per_question.decision must be an object",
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


def test_paired_differences_mark_intervals_that_exclude_zero(store):
    """Table VII-b from a fake compare (the shape moral_bench.compare.compare returns): X - Y for
    X before Y in condition order is compare's B - A with A = Y, B = X."""
    calls = []

    def fake(a, b):
        calls.append((a["run"]["name"], b["run"]["name"]))
        return {
            "metrics": {
                "eb_recall": {
                    "a": 0.25,
                    "b": 0.5,
                    "difference": 0.5 - 0.25,
                    "interval": [0.1, 0.4],
                    "p_value": 0.004,
                    "significant": True,
                },  # fmt: skip
                "degeneration_rate": {
                    "a": 0.3,
                    "b": 0.2,
                    "difference": 0.2 - 0.3,
                    "interval": [-0.3, 0.05],
                    "p_value": 0.2,
                    "significant": False,
                },  # fmt: skip
                "severity_error": {
                    "a": None,
                    "b": 0.1,
                    "difference": None,
                    "interval": None,
                    "p_value": None,
                    "significant": False,
                },  # fmt: skip
            },
            "per_question": {},
            "judge": {
                "composite": {
                    "a": 0.4,
                    "b": 0.6,
                    "difference": 0.6 - 0.4,
                    "interval": [0.05, 0.35],
                    "p_value": 0.01,
                    "significant": True,
                }
            },  # fmt: skip
            "provenance": {"frames": 8},
        }

    table = tables_mod.table_differences(store, "stage2", fake)
    assert calls == [("blind", "tiny-B"), ("oracle", "tiny-B"), ("oracle", "blind")]
    assert [r.cells[0].text for r in table.rows] == ["tiny-B - blind", "tiny-B - oracle", "blind - oracle"]
    assert _cell(table, "tiny-B - blind", "Cond.") == "B - blind"
    eb = _row(table, "tiny-B - oracle").cells[[c.name for c in table.columns].index("EB recall")]
    assert (eb.text, eb.sort) == ("+0.250 *", 0.25)
    assert eb.title == "0.500 - 0.250; paired 95% frame-bootstrap interval [0.100, 0.400]; p = 0.004"
    assert _cell(table, "blind - oracle", "Degeneration") == "-0.100"  # interval holds 0: no mark
    assert _cell(table, "blind - oracle", "Severity error") == "—"  # one side n/a
    assert _cell(table, "blind - oracle", "Correct (Q5)") == "—"  # not in compare's output
    assert _cell(table, "blind - oracle", "Composite") == "+0.200 *"  # compare's judge block
    assert _cell(table, "blind - oracle", "Measured on").endswith(
        "stage2/test, 64 records; paired over 8 frames"
    )


def test_paired_differences_with_the_real_compare(store, tmp_path):
    t7 = {t.key: t for t in tables_mod.build_tables(store, store_mod.load_paper())}["VIIb"]
    # tiny-B parses nothing, the oracle everything: a difference of -1 in every frame
    assert _cell(t7, "tiny-B - oracle", "Parse") == "-1.000 *"
    assert _cell(t7, "tiny-B - oracle", "Degeneration") == "+1.000 *"
    # a results file against a copy of itself: difference 0, interval [0, 0], not marked
    doc = json.loads((RESULTS / "oracle.stage2.json").read_text())
    (tmp_path / "oracle.json").write_text(json.dumps(doc))
    doc["run"]["name"] = "oracle-again"
    (tmp_path / "again.json").write_text(json.dumps(doc))
    (table,) = [
        t
        for t in tables_mod.build_tables(store_mod.load_store([tmp_path]), store_mod.load_paper())
        if t.key == "VIIb"
    ]
    (row,) = table.rows
    assert row.cells[0].text == "oracle - oracle-again"
    assert [c.text for c in row.cells[2:-1]] == ["+0.000"] * 8  # the judge composite first
    assert "interval [0.000, 0.000]" in row.cells[2].title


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
