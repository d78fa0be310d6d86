"""The static, self-contained HTML leaderboard page, and the leaderboard's output folder.

`render_page` is pure: tables + figure bytes + paper -> one HTML string, figures inline as data
URIs. Every string from a results file is HTML-escaped and the page's Content-Security-Policy
allows only its own script (by hash), so markup smuggled into a model name can never execute.
`write_leaderboard` is the I/O edge the CLI and the demo call.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from moral_bench import __version__
from moral_bench.leaderboard.figures import FIGURES, render_figures
from moral_bench.leaderboard.paper import Paper, load_paper
from moral_bench.leaderboard.robustness import heatmap_png
from moral_bench.leaderboard.store import RUN_CONFIGS, load_store
from moral_bench.leaderboard.tables import (
    Cell,
    Table,
    build_tables,
    latex_document,
    markdown_document,
    robustness_tables,
)
from moral_bench.media import data_uri
from moral_bench.page import csp
from moral_bench.page import escape as _e
from moral_bench.page import head as page_head
from moral_bench.spec import FEW_CLUSTERS


def _asset(name: str) -> str:
    """A file of viewer/assets/ (package data), which also holds this page's script and stylesheet."""
    return resources.files(__package__).joinpath("viewer", "assets", name).read_text(encoding="utf-8")


_SCRIPT = _asset("leaderboard.js")  # sorts a table by clicking a header
_STYLE = "\n" + _asset("leaderboard.css")


def _sort_attr(cell: Cell) -> str:
    if cell.sort is None:
        return ""
    value = repr(float(cell.sort)) if isinstance(cell.sort, (int, float)) else str(cell.sort)
    return f' data-sort="{_e(value)}"'


def _table_html(table: Table) -> str:
    head = "".join(f'<th scope="col" title="click to sort">{_e(c.name)}</th>' for c in table.columns)
    body = []
    for row in table.rows:
        cells = []
        for k, (col, cell) in enumerate(zip(table.columns, row.cells, strict=True)):
            cls = "where" if k == len(table.columns) - 1 else ("num" if col.numeric else "")
            cls_attr = f' class="{cls}"' if cls else ""
            title = f' title="{_e(cell.title)}"' if cell.title else ""
            cells.append(f"<td{cls_attr}{_sort_attr(cell)}{title}>{_e(cell.text)}</td>")
        body.append(f'<tr class="{_e(row.kind)}" title="{_e(row.provenance)}">{"".join(cells)}</tr>')
    anchor = f"table-{table.key.lower()}"
    return (
        f'<section id="{anchor}"><h2>{_e(table.title)}</h2><p class="caption">{_e(table.caption)}</p>'
        f'<div class="scroll"><table class="sortable" data-table="{_e(table.key)}">'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div></section>"
    )


def _figures_html(figures: dict[str, bytes]) -> str:
    captions = dict(FIGURES) | {
        f"robustness_{stage}.png": f"Robustness, {stage}: variant - clean per run (* = interval excludes 0)"
        for stage in RUN_CONFIGS
    }
    parts = []
    for name, png in figures.items():
        uri = data_uri(png, "image/png")
        caption = captions.get(name, name)
        parts.append(
            f'<figure><img src="{uri}" alt="{_e(caption)}" data-name="{_e(name)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>"
        )
    return f'<section id="figures"><h2>Figures</h2>{"".join(parts)}</section>'


def _paper_html(paper: Paper) -> str:
    c = paper.citation
    cite = f"{', '.join(c['authors'])}. {c['title']}. {c['affiliation']}."
    notes = "".join(f"<li>{_e(n)}</li>" for n in paper.notes)
    return (
        '<section id="paper"><h2>Paper reference values</h2>'
        f'<p class="caption">{_e(cite)} <a href="{_e(c["url"])}">{_e(c["url"])}</a></p>'
        f'<p class="caption">{_e(paper.source)} Hover a paper cell for the table cell or sentence it was '
        f'read from.</p><ul class="sources">{notes}</ul></section>'
    )


def render_page(
    tables: list[Table],
    figures: dict[str, bytes],
    paper: Paper | None,
    title: str = "moral-bench leaderboard",
) -> str:
    """The whole page as one HTML string (no external resource; same inputs, same bytes)."""
    nav = "".join(f'<a href="#table-{t.key.lower()}">{_e(t.title.split(".")[0])}</a>' for t in tables)
    nav += '<a href="#figures">Figures</a>' + ('<a href="#paper">Paper</a>' if paper else "")
    lead = (
        "Measured rows first, each saying what it was measured on (source, dataset version, config and "
        "split, records; hover a row for the results file, predictions hash and git commit), then the "
        "reference baselines (green: blind, oracle, pixel-reader and the constant answers). Rows marked "
        "paper are the values the MoRAL paper published, each citing the table cell or sentence of the paper "
        "it was read from. Hover a value for its 95% bootstrap interval (over scenes; frames in results "
        "written before v1.2). Table VII marks with * a difference whose paired interval excludes 0, and "
        f"nothing with fewer than {FEW_CLUSTERS} scenes. Click a column header to sort; \u2014 means not "
        "measured, not published or undefined (an empty denominator), never 0."
    )
    head = page_head(
        title, csp(_SCRIPT, "data:"), _STYLE, [("viewport", "width=device-width, initial-scale=1")]
    )
    tables_html = "\n".join(_table_html(t) for t in tables)
    paper_html = _paper_html(paper) if paper else ""
    return (
        f'{head}\n<body><header><h1>{_e(title)}</h1><p class="lead">{_e(lead)}</p><nav>{nav}</nav></header>\n'
        f"{tables_html}\n{_figures_html(figures)}\n{paper_html}\n"
        f"<footer>Generated by moral-bench {_e(__version__)}.</footer>\n<script>{_SCRIPT}</script>\n</body></html>\n"
    )


@dataclass(frozen=True)
class LeaderboardFiles:
    """What `write_leaderboard` wrote."""

    markdown: Path
    latex: Path
    html: Path
    figures: tuple[Path, ...]
    runs: int
    calibrations: int


def write_leaderboard(
    results: list[str | Path],
    out: str | Path,
    include_paper: bool = True,
    title: str = "moral-bench leaderboard",
) -> LeaderboardFiles:
    """Render the store at `results` into `out`: tables.md, tables.tex, figures/*.png and index.html."""
    store = load_store(list(results))
    paper = load_paper()
    shown = paper if include_paper else None
    robust = robustness_tables(store)
    tables = build_tables(store, paper, include_paper=include_paper, robust=robust)
    figures = render_figures(store, shown)
    figures.update({f"robustness_{t.stage}.png": heatmap_png(t) for t in robust})
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    md, tex, page = out / "tables.md", out / "tables.tex", out / "index.html"
    md.write_text(markdown_document(tables, shown), encoding="utf-8")
    tex.write_text(latex_document(tables), encoding="utf-8")
    figure_paths = tuple(out / "figures" / name for name in figures)
    for path, png in zip(figure_paths, figures.values(), strict=True):
        path.write_bytes(png)
    page.write_text(render_page(tables, figures, shown, title), encoding="utf-8")
    return LeaderboardFiles(md, tex, page, figure_paths, len(store.runs), len(store.calibrations))
