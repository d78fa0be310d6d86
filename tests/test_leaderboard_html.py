"""The static HTML leaderboard page: self-contained, escaped, sortable; opened in headless Chromium."""

from __future__ import annotations

import base64
import hashlib
import json
import re
import shutil
import tempfile
from pathlib import Path

import pytest

from moral_bench.leaderboard import html as page_mod
from moral_bench.leaderboard.paper import load_paper
from moral_bench.leaderboard.store import load_store
from moral_bench.leaderboard.tables import build_tables

RESULTS = Path(__file__).parent / "data" / "results"
EVIL = '<script>window.__moral_pwned = 1</script><img src=x onerror="window.__moral_pwned = 2">'


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """The fixtures plus one run whose name and model carry markup, rendered to a folder."""
    folder = tmp_path_factory.mktemp("results")
    for f in RESULTS.glob("*.json"):
        shutil.copy(f, folder / f.name)
    doc = json.loads((RESULTS / "tiny-B.stage1.json").read_text())
    doc["run"].update(name="evil " + EVIL, model=EVIL, condition="A")
    (folder / "evil.stage1.json").write_text(json.dumps(doc))
    out = tmp_path_factory.mktemp("board")
    files = page_mod.write_leaderboard([folder], out)
    tables = build_tables(load_store([folder]), load_paper())
    return files, tables


def test_page_is_self_contained_and_escaped(board):
    files, _ = board
    text = files.html.read_text(encoding="utf-8")
    assert EVIL not in text
    assert "&lt;script&gt;window.__moral_pwned = 1&lt;/script&gt;" in text
    assert text.count("<script>") == 1  # only the page's own sorting script
    # nothing fetched: images inline, links only in-page or the paper's artefacts link (never loaded)
    assert not re.search(r"""(src|href)=["'](?!data:|#|https://huggingface\.co/AmbarishGK/)""", text)
    assert text.count('src="data:image/png;base64,') == 4


def test_csp_allows_only_the_pages_script(board):
    files, _ = board
    text = files.html.read_text(encoding="utf-8")
    script = re.search(r"<script>(.*)</script>", text, re.S).group(1)
    digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
    assert f"script-src &#x27;sha256-{digest}&#x27;" in text
    assert "default-src &#x27;none&#x27;" in text


def test_figures_inline_are_the_figure_files(board):
    files, _ = board
    text = files.html.read_text(encoding="utf-8")
    for path in files.figures:
        assert base64.b64encode(path.read_bytes()).decode() in text


def test_page_shows_the_papers_tables_and_the_paired_marks(board):
    files, _ = board
    text = files.html.read_text(encoding="utf-8")
    table3 = re.search(r'<table class="sortable" data-table="III">.*?</table>', text, re.S).group(0)
    row_c = re.search(
        r'<tr class="paper"[^>]*><td[^>]*>C: BEV FT 2B \(paper\)</td>.*?</tr>', table3, re.S
    ).group(0)
    assert ">0.533</td>" in row_c and ">0.722</td>" in row_c  # Q1 and Q6 of condition C
    assert 'title="paper, Table III, row Q1 Approach Rate, column C"' in row_c
    table5 = re.search(r'<table class="sortable" data-table="V">.*?</table>', text, re.S).group(0)
    row_b = re.search(r'<tr class="paper"[^>]*><td[^>]*>B: ZS 2B \(paper\)</td>.*?</tr>', table5, re.S).group(
        0
    )
    assert ">0.941 (94.1%)</td>" in row_b
    # the baselines are reference rows, after the model runs
    assert re.search(r'<tr class="reference"[^>]*><td[^>]*>oracle</td>', table5)
    assert re.search(r'<tr class="measured"[^>]*><td[^>]*>tiny-B</td>', table5)
    table7 = re.search(r'<table class="sortable" data-table="VIIb">.*?</table>', text, re.S).group(0)
    # tiny-B - oracle parse rate: the fixtures hold one scene (few_clusters), so nothing is marked
    assert ">-1.000</td>" in table7 and " *</td>" not in table7


def test_same_results_same_page(tmp_path):
    first = page_mod.write_leaderboard([RESULTS], tmp_path / "a")
    again = page_mod.write_leaderboard([RESULTS], tmp_path / "b")
    assert again.html.read_bytes() == first.html.read_bytes()


def _chromium():
    """A headless Chromium driver, or a skip saying what is missing."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_bin = shutil.which("chromedriver")
    if not chromium or not driver_bin:
        pytest.skip(
            "Chromium or chromedriver not installed (Debian: apt-get install chromium chromium-driver)"
        )
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = chromium
    for arg in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-quic",
        "--no-first-run",
        "--window-size=1400,1000",
        f"--user-data-dir={tempfile.mkdtemp(prefix='moral-chromium-')}",
    ):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(driver_bin), options=options)


@pytest.fixture(scope="module")
def browser(board):
    driver = _chromium()
    files, _ = board
    driver.get(files.html.as_uri())
    yield driver
    driver.quit()


def test_browser_shows_every_row(browser, board):
    _, tables = board
    assert browser.title == "moral-bench leaderboard"
    for table in tables:
        rows = browser.find_elements("css selector", f'table[data-table="{table.key}"] tbody tr')
        assert len(rows) == len(table.rows), table.key
        assert [r.get_attribute("class") for r in rows] == [r.kind for r in table.rows]
    names = [
        r.text
        for r in browser.find_elements("css selector", 'table[data-table="II"] tbody tr td:first-child')
    ]
    assert names[:4] == ["evil " + EVIL, "tiny-B", "blind", "oracle"]  # condition A first, then B, floors


def test_markup_in_a_model_name_is_text_and_never_runs(browser):
    assert browser.execute_script("return typeof window.__moral_pwned") == "undefined"
    assert browser.find_elements("css selector", "tbody script, tbody img") == []
    row = next(
        r
        for r in browser.find_elements("css selector", 'table[data-table="II"] tbody tr')
        if r.find_elements("css selector", "td")[0].text.startswith("evil ")
    )
    cells = row.find_elements("css selector", "td")
    assert cells[0].text == "evil " + EVIL
    assert cells[2].text == EVIL


def test_clicking_a_header_sorts_numbers_with_empty_cells_last(browser):
    header = browser.find_elements("css selector", 'table[data-table="II"] thead th')
    zone_f1 = [h.text for h in header].index("Zone F1")

    def column():
        rows = browser.find_elements("css selector", 'table[data-table="II"] tbody tr')
        return [r.find_elements("css selector", "td")[zone_f1].get_attribute("data-sort") for r in rows]

    header[zone_f1].click()
    asc = column()
    numbers = [float(v) for v in asc if v is not None]
    assert numbers == sorted(numbers) and asc[len(numbers) :] == [None] * (len(asc) - len(numbers))
    assert header[zone_f1].get_attribute("aria-sort") == "ascending"
    header[zone_f1].click()
    desc = column()
    assert [float(v) for v in desc if v is not None] == sorted(numbers, reverse=True)
    assert desc[-1] is None  # empty cells stay last in both directions
    assert browser.get_log("browser") == []  # no CSP violation, no script error
