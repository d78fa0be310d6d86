"""Markdown and LaTeX (booktabs) renderings of the leaderboard's Table records.

Cells are escaped so that a run name or meta field stays text (no HTML, Markdown table break, link
or image; every LaTeX special escaped); our own prose only has its whitespace collapsed.
"""

from __future__ import annotations

import re

from moral_bench.leaderboard.paper import Paper
from moral_bench.leaderboard.table_model import DASH, ROW_KINDS, SIGNIFICANT, Table
from moral_bench.spec import FEW_CLUSTERS

# --- Markdown -------------------------------------------------------------------------------


def _md_escape(text: str) -> str:
    """A cell's text as inert Markdown: no HTML, no table break, and no link or image (a run name
    or meta field such as `[l](javascript:alert(1))` stays text), whitespace collapsed."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    text = text.replace("\\", "\\\\").replace("|", "\\|").replace("[", "\\[").replace("]", "\\]")
    return _prose(text)


def _prose(text: str) -> str:
    """Our own prose (titles, captions, notes): whitespace collapsed, no escaping needed."""
    return re.sub(r"\s+", " ", text).strip()


def to_markdown(table: Table) -> str:
    head = "| " + " | ".join(_md_escape(c.name) for c in table.columns) + " |"
    rule = "| " + " | ".join("---:" if c.numeric else "---" for c in table.columns) + " |"
    lines = [f"### {_prose(table.title)}", "", _prose(table.caption), "", head, rule]
    for row in table.rows:
        lines.append("| " + " | ".join(_md_escape(c.text) for c in row.cells) + " |")
    if not table.rows:
        lines.append("| " + " | ".join([DASH] * len(table.columns)) + " |")
    return "\n".join(lines) + "\n"


def markdown_document(tables: list[Table], paper: Paper | None) -> str:
    """The Markdown file: every table, then the paper's citation, where its values come from, and notes."""
    parts = ["# moral-bench leaderboard", ""]
    parts.append(
        "Measured rows first, then the reference baselines (blind, oracle, pixel-reader and the constant "
        "answers of SPEC section 12; their Model cell says `reference: ...`); rows marked `(paper)` are the "
        "values the MoRAL paper published, each citing the paper's table cell or sentence it was read from "
        f"(below: where the values come from). `{DASH}` = not measured, not published or undefined (an "
        f"empty denominator), never 0; in Table VII `{SIGNIFICANT}` marks a difference whose paired 95% "
        f"scene-bootstrap interval excludes 0, and nothing is marked with fewer than {FEW_CLUSTERS} scenes."
    )
    parts += ["", *(to_markdown(t) for t in tables)]
    if paper is not None:
        c = paper.citation
        citation = _prose(f"{', '.join(c['authors'])}. {c['title']}. {c['url']}")
        parts += ["## Paper reference values", "", citation, "", _prose(paper.source), ""]
        parts += [*(f"- {_prose(n)}" for n in paper.notes), ""]
    return "\n".join(parts)


# --- LaTeX (booktabs) ------------------------------------------------------------------------

_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    DASH: "---",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in _prose(text))


def to_latex(table: Table) -> str:
    """A booktabs table (needs \\usepackage{booktabs}): measured rows, then reference rows, then
    paper rows in italics, each group after a rule."""
    spec = "".join("r" if c.numeric else "l" for c in table.columns)
    label = f"tab:moral-{table.key.lower()}"
    lines = [
        r"\begin{table*}[t]",
        r"\centering",
        r"\scriptsize",
        rf"\caption{{{latex_escape(table.title)}: {latex_escape(table.caption)}}}",
        rf"\label{{{label}}}",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(c.latex or latex_escape(c.name) for c in table.columns) + r" \\",
        r"\midrule",
    ]
    groups = [[r for r in table.rows if r.kind == kind] for kind in ROW_KINDS]
    for rows in (g for g in groups if g):
        if lines[-1] != r"\midrule":
            lines.append(r"\midrule")
        for row in rows:
            cells = (latex_escape(c.text) for c in row.cells)
            if row.kind == "paper":
                cells = (r"\textit{" + c + "}" for c in cells)
            lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def latex_document(tables: list[Table]) -> str:
    header = "% moral-bench leaderboard tables; needs \\usepackage{booktabs}. Paper rows in italics.\n"
    return header + "\n".join(to_latex(t) for t in tables)
