"""The results viewer: a static site over scored results, one page per record.

`build_viewer(results, dataset, out)` reads one or more results files of one dataset split
(stage1 and/or stage2; several runs of a config are shown side by side), the predictions
each results file names (its SHA-256 must match) and the dataset folder, and writes:

    index.html          every record: type, frame, read answer, parsed / correct per run,
                        degeneration rules fired, judge score after the mechanical guardrails
                        (with --verdicts); filters, sort, search, counts
    r/<record>.html     BEV with a truth overlay toggle (zone sectors, truth and read zone arcs;
                        object footprints and drawn wedges when the source dataroot is given),
                        CAM_FRONT, prompt, target, truth, each run's raw output with the answer
                        lines that were read highlighted, the judge's rationale and reasoning
    img/<frame>.png     the BEV, written once per frame; img/<frame>.jpg CAM_FRONT (at most
                        VIEW_CAMERA_WIDTH_PX wide), loaded lazily

Per-record facts come from the scorer's own `record_facts` (metrics/stage1.py, stage2.py) and
answers from its own `parsing.answer_text` and `locate` / `locate_zones` (the `parse_*` readings
with the lines they came from, which the record pages highlight), so the index counts are the
results' counts; `build_viewer` re-derives every metric from those facts with the scorer's `evaluate`
and reports any difference from the results file (docs/viewer.md).
Everything from a results, predictions or verdicts file is HTML-escaped (record pages carry no
script at all; the overlay toggle is CSS); pages ship a Content-Security-Policy, as the
leaderboard page does. Opens from disk: no server, nothing fetched from the network.

The rooms: load.py (runs, predictions, verdicts, source geometry, images), read.py (what was
read per record, the re-derived metrics), draw.py (the overlay SVG), site.py (the pages, with
assets/viewer.js and assets/*.css, package data) and build.py (writing the folder).
"""

# The public names, re-exported: `from moral_bench.leaderboard.viewer import build_viewer, ...`.
# ruff: noqa: F401
from moral_bench.leaderboard.viewer.build import build_viewer
from moral_bench.leaderboard.viewer.read import Reading, highlighted_lines, read_answer, record_view
