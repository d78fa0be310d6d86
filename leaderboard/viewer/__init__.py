"""The results viewer: a static site over scored results, one page per record (docs/viewer.md).

`build_viewer(results, dataset, out)` writes index.html (every record, filtered and sorted by one
script), r/<record>.html (BEV with a truth overlay, CAM_FRONT, truth, each run's output with the
lines read highlighted) and img/. Facts and readings are the scorer's own (`record_facts`, the
parsers), so the index counts are the results' counts, and the metrics re-derived from them are
checked against the results file. Rooms: load.py (runs, geometry, images), read.py (readings,
re-derived metrics), draw.py (the overlay SVG), site.py (the pages) and build.py (the folder).
"""

# The public names, re-exported: `from moral_bench.leaderboard.viewer import build_viewer, ...`.
# ruff: noqa: F401
from moral_bench.leaderboard.viewer.build import build_viewer
from moral_bench.leaderboard.viewer.read import Reading, highlighted_lines, read_answer, record_view
