"""The results viewer: a static site over scored results, one page per record (docs/viewer.md).

`build_viewer(results, dataset, out)` reads results files of one dataset split, the predictions
each names (SHA-256 checked) and the dataset folder, and writes index.html (every record, with
filters, sort and search), r/<record>.html (BEV with a truth overlay, CAM_FRONT, prompt, truth,
each run's output with the lines that were read highlighted, the judge's verdict) and img/.
Facts and readings come from the scorer's own `record_facts` and parsers, so the index counts are
the results' counts; the metrics re-derived from them are checked against the results file.
Everything read from a file is HTML-escaped and every page ships a Content-Security-Policy.

The rooms: load.py (runs, predictions, verdicts, source geometry, images), read.py (what was
read per record, the re-derived metrics), draw.py (the overlay SVG), site.py (the pages, with
assets/viewer.js and assets/*.css, package data) and build.py (writing the folder).
"""

# The public names, re-exported: `from moral_bench.leaderboard.viewer import build_viewer, ...`.
# ruff: noqa: F401
from moral_bench.leaderboard.viewer.build import build_viewer
from moral_bench.leaderboard.viewer.read import Reading, highlighted_lines, read_answer, record_view
