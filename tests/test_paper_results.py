"""leaderboard/paper_results.json against the paper's own text: an independent check that no
value was invented.

The test reads the paper's LaTeX source (../shared/paper/moral-paper.txt, or $MORAL_PAPER), parses
its six tabulars itself, and checks (1) every table-cell value against the cell it names, (2) every
quoted value against the paper's sentence, (3) every number written anywhere in the file occurs in
the paper, and (4) by hand, the cells the issue names (Q1 C 0.533, Q6 C 0.722, B degeneration 94.1%).
"""

from __future__ import annotations

import json
import os
import re
from fractions import Fraction
from pathlib import Path

import pytest

from moral_bench.leaderboard import paper as paper_mod

ROOT = Path(__file__).resolve().parents[1]
PAPER_JSON = ROOT / "leaderboard" / "paper_results.json"
PAPER_TEXT = Path(os.environ.get("MORAL_PAPER", ROOT.parent / "shared" / "paper" / "moral-paper.txt"))
ROMAN = ("I", "II", "III", "IV", "V", "VI")

# The paper's number forms, as tokens: 2,304 / 0.533 / 808 (a thousands separator kept inside).
_NUMBER = re.compile(r"\d{1,3}(?:,\d{3})+(?!\d)|\d+(?:\.\d+)?")


def normalise(tex: str) -> str:
    """LaTeX source -> the text a reader sees, for the few constructs the paper's numbers use."""
    text = tex.replace("{,}", ",").replace(r"\%", "%").replace(r"\_", "_").replace(r"\,", " ")
    text = text.replace("$-$", "-").replace("$+$", "+").replace("$^*$", "").replace("{---}", "—")
    text = re.sub(r"\\(?:textbf|textit|footnotesize)\{([^{}]*)\}", r"\1", text)
    text = text.replace("~", " ").replace("--", "-")
    return re.sub(r"\s+", " ", text).strip()


@pytest.fixture(scope="module")
def paper_tex() -> str:
    if not PAPER_TEXT.is_file():
        pytest.skip(f"the paper's text is not at {PAPER_TEXT} (set MORAL_PAPER to its path)")
    return PAPER_TEXT.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def paper_text(paper_tex) -> str:
    return normalise(paper_tex)


def parse_tables(tex: str) -> dict[str, list[list[str]]]:
    """The paper's tabulars in order of appearance (= Table I, II, ...): rows of normalised cells.
    Rules and footnote rows (\\multicolumn) are dropped; the first row is the header."""
    bodies = re.findall(r"\\begin\{tabular\}\{[^}]*\}(.*?)\\end\{tabular\}", tex, re.DOTALL)
    tables = {}
    for numeral, body in zip(ROMAN, bodies, strict=True):
        body = re.sub(r"\\(?:toprule|midrule|bottomrule)", "", body)
        rows = []
        for line in re.split(r"\\\\", body):
            if not line.strip() or "\\multicolumn" in line:
                continue
            rows.append([normalise(cell) for cell in re.split(r"(?<!\\)&", line)])
        tables[numeral] = rows
    return tables


@pytest.fixture(scope="module")
def tables(paper_tex):
    return parse_tables(paper_tex)


def cell(tables, where: dict) -> str:
    rows = tables[where["table"]]
    header = rows[0]
    row = next((r for r in rows if r[0] == where["row"]), None)
    assert row is not None, f"Table {where['table']} has no row {where['row']!r}"
    if "column" not in where:  # Table I: a whole row
        return " & ".join(row)
    assert where["column"] in header, f"Table {where['table']} has no column {where['column']!r}"
    return row[header.index(where["column"])]


def value_of(published: str) -> float:
    """The number a published form stands for: 645/808, 79.2%, -0.445, +0.347, 14.4M, 52M, 1.70."""
    text = published.replace(",", "")
    if m := re.fullmatch(r"(\d+)/(\d+)", text):
        return float(Fraction(int(m[1]), int(m[2])))
    if m := re.fullmatch(r"(\d+(?:\.\d+)?)%", text):
        return float(Fraction(m[1]) / 100)
    if m := re.fullmatch(r"(\d+(?:\.\d+)?)M", text):
        return float(Fraction(m[1]) * 1_000_000)
    return float(text)


def _walk(node, path=""):
    """Every (path, dict) of the document."""
    if isinstance(node, dict):
        yield path, node
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")


def _published_values(doc):
    return [(p, d) for p, d in _walk(doc) if "published" in d and "where" in d]


@pytest.fixture(scope="module")
def doc():
    return json.loads(PAPER_JSON.read_text(encoding="utf-8"))


def test_tables_parse_as_the_paper_prints_them(tables):
    # the parser itself, by hand on a few cells: Table III is questions x conditions
    assert tables["III"][0] == ["Question", "A", "B", "C", "D"]
    assert tables["V"][0] == ["Condition", "Correct", "Sev. Err.", "EB Recall", "Degen."]
    assert cell(tables, {"table": "V", "row": "D: ZS 8B", "column": "Sev. Err."}) == "-0.788"
    assert cell(tables, {"table": "II", "row": "Base 2B (ZS)", "column": "Empty"}) == "—"


def test_every_table_value_is_the_cell_it_names(doc, tables):
    checked = 0
    for path, v in _published_values(doc):
        where = v["where"]
        if "table" not in where:
            continue
        shown = cell(tables, where)
        assert re.search(rf"(?<![\d.]){re.escape(v['published'])}(?![\d.])", shown), (path, shown)
        checked += 1
    # Tables II (2 + 3 + 5 cells), III (10 x 4), IV (2 x 4), V (4 x 3), VI (8), Table VI's trainable count
    assert checked == (2 + 3 + 5) + 10 * 4 + 2 * 4 + 4 * 3 + 8 + 1


def test_conditions_are_table_one(doc, tables):
    for c in doc["conditions"]:
        assert cell(tables, c["where"]).split(" & ") == [c["condition"], c["model"], c["inputs"], c["role"]]


def test_every_quoted_value_is_in_the_papers_sentence(doc, paper_text):
    quotes = [(p, d) for p, d in _walk(doc) if "quote" in d]
    assert quotes
    for path, where in quotes:
        assert where["quote"] in paper_text, (path, where["quote"])
    for path, v in _published_values(doc):
        if "quote" in v["where"]:
            assert v["published"] in v["where"]["quote"], path


def test_every_value_is_its_published_form(doc):
    for path, v in _published_values(doc):
        if isinstance(v["value"], str):
            assert v["value"] == v["published"], path
        else:
            assert v["value"] == pytest.approx(value_of(v["published"]), abs=1e-12), path


def test_every_number_in_the_file_occurs_in_the_paper(doc, paper_text):
    """No number of the file is absent from the paper: numbers in every string (notes, labels,
    quotes, published forms) and every JSON number that is not a value derived from its
    published form (those are checked against the published form above)."""
    in_paper = set(_NUMBER.findall(paper_text))
    derived = {id(d) for _, d in _published_values(doc)}
    found: list[tuple[str, str]] = []

    def visit(node, path, parent_derived):
        if isinstance(node, dict):
            for k, v in node.items():
                visit(v, f"{path}.{k}", id(node) in derived and k == "value")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                visit(v, f"{path}[{i}]", False)
        elif isinstance(node, str):
            found.extend((path, n) for n in _NUMBER.findall(node))
        elif isinstance(node, int | float) and not isinstance(node, bool) and not parent_derived:
            found.append((path, f"{node:g}"))

    visit(doc, "", False)
    assert len(found) > 100
    missing = [(p, n) for p, n in found if n not in in_paper]
    assert not missing, missing


def test_tables_two_to_six_are_fully_populated(doc, tables):
    """Every numeric cell the paper prints in Tables II-VI is in the file (N/A and — are not values)."""
    cited = {
        (v["where"]["table"], v["where"]["row"], v["where"].get("column"))
        for _, v in _published_values(doc)
        if "table" in v["where"]
    }
    for numeral in ROMAN[1:]:
        header, *rows = tables[numeral]
        for row in rows:
            if not row[0]:  # Table III's second and third header rows
                continue
            for column, text in zip(header[1:], row[1:], strict=True):
                if _NUMBER.search(text) and not text.startswith("bfloat16"):
                    assert (numeral, row[0], column) in cited, (numeral, row[0], column, text)


def test_spot_checks_by_hand():
    paper = paper_mod.load_paper()
    by = {(r.table, r.condition): r for r in paper.rows}
    assert by[("III", "C")].values["approach_rate"].value == 0.533  # Q1, condition C
    assert by[("III", "C")].values["uncertainty"].value == 0.722  # Q6, condition C
    assert by[("III", "D")].values["blind_spots"].value == 0.552  # Q4: D's only win
    assert by[("III", "C")].values["composite"].value == 0.565
    assert by[("V", "B")].values["degeneration_rate"].value == pytest.approx(94.1 / 100)  # B, not D
    assert by[("V", "D")].values["degeneration_rate"].value == pytest.approx(52.2 / 100)
    assert by[("V", "D")].values["eb_recall"].value == pytest.approx(10.8 / 100)
    assert by[("V", "C")].values["eb_recall"].value == pytest.approx(47.8 / 100)
    assert by[("IV", "C")].values["human_mean"].value == 3.18
    assert by[("IV", "B")].values["human_mean"].value == 1.13
    assert by[("II", "B")].values["unique_output_rate"].value == pytest.approx(53 / 694)
    assert by[("II", "D")].values["parse_rate"].value == 645 / 808
    assert by[("VI", "C")].values["tokens_per_s"].value == 42
    trainable = paper.condition("C")["trainable"]
    assert (trainable["stage1"]["value"], trainable["stage2"]["value"]) == (14_400_000, 52_000_000)


def test_no_secondary_source_remains(doc):
    text = json.dumps(doc)
    for word in ("digest", "author_page", "arxiv", "2608"):
        assert word not in text.lower()
