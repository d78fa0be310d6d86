"""The results viewer: a static site over scored results, one page per record (issue 14).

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
answers from its own `parsing.answer_text` and `parse_*`, so the index counts are the results'
counts; `build_viewer` re-derives every metric from those facts with the scorer's `evaluate`
and reports any difference from the results file (docs/viewer.md).
Everything from a results, predictions or verdicts file is HTML-escaped (record pages carry no
script at all; the overlay toggle is CSS); pages ship a Content-Security-Policy, as the
leaderboard page does. Opens from disk: no server, nothing fetched from the network.
"""

from __future__ import annotations

import base64
import hashlib
import html
import io
import json
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench import __version__
from moral_bench.dataset import CONFIGS, DatasetFolder, open_dataset
from moral_bench.degeneration import RULES
from moral_bench.errors import BadInput
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.parsing import (
    ApproachReading,
    answer_text,
    parse_action,
    parse_approach,
    parse_closer,
    parse_ranking,
    parse_scan,
    parse_tags,
)
from moral_bench.predictions import ValidationReport, read_predictions
from moral_bench.records import scene_of
from moral_bench.results import file_sha256, read_results
from moral_bench.spec import ACTIONS, RENDERER_V1, ZONE_OFFSET_DEG, ZONE_WIDTH_DEG, ZONES

VIEW_CAMERA_WIDTH_PX = 800
"""CAM_FRONT is shown at most this wide (nuScenes' 1600 px JPEGs would make a paper-sized site
exceed 300 MB); narrower images are copied byte for byte."""
VIEW_CAMERA_QUALITY = 85
METRIC_TOLERANCE = 1e-9
"""Re-derived metrics that differ from the results file by more than this are reported."""
_RUN_COLOURS = ("#ff3df5", "#22d3ee", "#f59e0b", "#a3e635")
_TRUTH_COLOUR = "#39ff14"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,120}$")


# --- loading ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """One results file with its predictions (and, optionally, its verdicts)."""

    name: str
    path: Path
    results: dict
    config: str
    outputs: dict[str, tuple[str, str | None]]  # id -> (output, reasoning)
    verdicts: dict[str, dict] = field(default_factory=dict)


def _predictions_path(results: dict, results_path: Path) -> Path:
    """The predictions file a results file names: as written, else beside the results file."""
    named = Path(results["predictions"]["path"])
    for candidate in (named, results_path.parent / named, results_path.parent / named.name):
        if candidate.is_file():
            return candidate
    raise BadInput(
        f"{results_path}: its predictions file {named} was not found (looked as written and beside the "
        "results file); pass --predictions PATH in the same order as the results"
    )


def load_run(
    results_path: str | Path,
    predictions: str | Path | None = None,
    verdicts: str | Path | None = None,
) -> Run:
    """Read a results file, the predictions it scored (SHA-256 checked) and optional verdicts."""
    results_path = Path(results_path)
    results = read_results(results_path)
    config = results["dataset"]["config"]
    if config not in CONFIGS:
        raise BadInput(f"{results_path}: dataset.config must be one of {', '.join(CONFIGS)}, got {config!r}")
    path = Path(predictions) if predictions is not None else _predictions_path(results, results_path)
    digest = file_sha256(path)
    if digest != results["predictions"]["sha256"]:
        raise BadInput(
            f"{path}: SHA-256 {digest[:12]}.. differs from {results['predictions']['sha256'][:12]}.. recorded "
            f"in {results_path}: these are not the predictions that were scored; score them again"
        )
    report = ValidationReport(path)
    outputs = {p.id: (p.output, p.reasoning) for p in read_predictions(path, None, report)}
    report.raise_if_invalid(allow_missing=True)
    rows: dict[str, dict] = {}
    if verdicts is not None:
        from moral_bench.judges.verdicts import read_verdicts

        rows = {row["id"]: row for row in read_verdicts(verdicts)}
    name = str(results["run"].get("name") or results_path.stem)
    return Run(name, results_path, results, config, outputs, rows)


# --- what was read, per record ---------------------------------------------------------------------


def _answer_block(config: str, output: str, reasoning: str | None) -> tuple[int, int]:
    """[start, end) of the output that can hold the read answer lines: a well-formed Stage-2
    output's <answer> block (parsing.answer_text reads exactly that block), else the whole
    output (answer_text then reads it with the thinking removed)."""
    tags = parse_tags(output, reasoning)
    if config == "stage2" and tags.well_formed and tags.answer is not None:
        # the block's text follows the first <answer> tag (the tag may carry spaces or case)
        opening = re.search(r"<[ \t]*answer[ \t]*>", output, re.IGNORECASE)
        if opening is not None and output.startswith(tags.answer, opening.end()):
            return opening.end(), opening.end() + len(tags.answer)
    return 0, len(output)


@dataclass(frozen=True)
class Reading:
    """What was read from one output (the fields its record type asks for)."""

    zones: dict | None = None  # zone -> ZoneReading | None (scan, verify, Q2)
    closer: str | None = None
    action: str | None = None
    approach: ApproachReading | None = None
    ranking: tuple[str, ...] | None = None


def read_answer(config: str, kind: str, text: str) -> Reading:
    """The readings of an answer text with the scorer's own parsers."""
    if config == "stage1":
        if kind == "compare":
            return Reading(closer=parse_closer(text))
        return Reading(zones=parse_scan(text).zones)
    if kind in s2.ACTION_QUESTIONS:
        return Reading(action=parse_action(text))
    if kind == "approach_rate":
        return Reading(approach=parse_approach(text))
    if kind == "zone_grounding":
        return Reading(zones=parse_scan(text).zones)
    if kind == "threat_ranking":
        return Reading(ranking=parse_ranking(text))
    return Reading()


def _zone_text(reading) -> str:
    if reading is None:
        return "empty"
    return f"{reading.cls} | {reading.band} | {reading.distance_m:g}m | {reading.wedge}"


def _truth_zone_text(zone) -> str:
    """A truth zone with its unrounded distance at centimetres (the grammar states decimetres)."""
    if zone is None:
        return "empty"
    return f"{zone.cls} | {zone.band} | {zone.distance_m:.2f}m | {zone.wedge}"


def reading_summary(reading: Reading, query: Sequence[str]) -> str:
    """A one-line account of the read answer for the index."""
    if reading.zones is not None:
        read = [z for z in query if z in reading.zones]
        occupied = [z for z in read if reading.zones[z] is not None]
        return f"{len(read)}/{len(query)} zones read; occupied {' '.join(occupied) or 'none'}"
    if reading.closer is not None:
        return f"closer: {reading.closer}"
    if reading.action is not None:
        return reading.action
    if reading.approach is not None:
        a = reading.approach
        speed = "?" if a.closing_speed_mps is None else f"{a.closing_speed_mps:g} m/s"
        ttc = "?" if a.ttc_s is None else ("inf" if math.isinf(a.ttc_s) else f"{a.ttc_s:g} s")
        return f"closing {speed}, TTC {ttc}"
    if reading.ranking is not None:
        return " > ".join(reading.ranking) or "none"
    return ""


def read_lines(config: str, kind: str, text: str, reading: Reading) -> list[str]:
    """The lines of an answer text that gave the read values: per field, the last line whose own
    reading agrees with the value read from the whole text (the parsers' last-line-wins rule)."""
    last: dict[str, str] = {}
    for line in text.splitlines():
        own = read_answer(config, kind, line)
        if reading.zones is not None and own.zones:
            for zone, value in own.zones.items():
                if zone in reading.zones and reading.zones[zone] == value:
                    last[f"zone:{zone}"] = line
        if reading.closer is not None and own.closer == reading.closer:
            last["closer"] = line
        if reading.action is not None and own.action == reading.action:
            last["action"] = line
        if reading.ranking is not None and own.ranking == reading.ranking:
            last["ranking"] = line
        if reading.approach is not None and own.approach is not None:
            a, b = reading.approach, own.approach
            if a.closing_speed_mps is not None and b.closing_speed_mps == a.closing_speed_mps:
                last["closing"] = line
            if a.ttc_s is not None and b.ttc_s == a.ttc_s:
                last["ttc"] = line
    return [line.strip() for line in last.values() if line.strip()]


def highlighted_lines(config: str, output: str, reasoning: str | None, lines: Sequence[str]) -> set[int]:
    """Indexes of the output's lines (str.splitlines(keepends=True)) to highlight: for each read
    line, the last output line inside the answer block (_answer_block) that contains it."""
    start, end = _answer_block(config, output, reasoning)
    spans = []
    offset = 0
    for line in output.splitlines(keepends=True):
        spans.append((offset, offset + len(line), line))
        offset += len(line)
    marked: set[int] = set()
    for target in lines:
        # whole words only: `L: empty` is not the line `RL: empty`
        pattern = re.compile(rf"(?<![A-Za-z0-9_]){re.escape(target)}(?![A-Za-z0-9_])")
        for k in range(len(spans) - 1, -1, -1):
            lo, hi, _ = spans[k]
            if hi > start and lo < end and pattern.search(output[max(lo, start) : min(hi, end)]):
                marked.add(k)
                break
    return marked


@dataclass(frozen=True)
class RecordView:
    """One run's facts on one record, as the index and the record page show them."""

    facts: object  # Stage1Row | Stage2Row
    reading: Reading
    summary: str
    parsed: bool
    correct: bool | None  # None = not machine-checked (Q4, Q6, Q7)
    check: str  # what `correct` means for this type
    rules: tuple[str, ...]
    highlight: set[int]


def _stage1_correct(row: s1.Stage1Row) -> tuple[bool, str]:
    if row.record_type == "compare":
        return row.compare_ok, "closer zone right"
    return row.zones.fp == 0 and row.zones.fn == 0, "every queried zone's occupancy right"


def _stage2_correct(row: s2.Stage2Row) -> tuple[bool | None, str]:
    qt = row.question_type
    if qt in s2.ACTION_QUESTIONS:
        return row.action_pred == row.action_truth, "action right"
    if qt == "approach_rate":
        return row.ttc_ok, "TTC within 20%"
    if qt == "zone_grounding":
        return row.fp == 0 and row.fn == 0, "every queried zone's occupancy right"
    if qt == "threat_ranking":
        return row.top1_ok, "top-1 zone right"
    return None, "judge only"


def record_view(config: str, truth, output: str, reasoning: str | None) -> RecordView:
    """Facts (the scorer's record_facts), the read answer and the highlighted lines of one output."""
    if config == "stage1":
        facts = s1.record_facts(truth, output)
        kind = truth.record_type
        query = ZONES if kind == "scan" else truth.query_zones
        correct, check = _stage1_correct(facts)
        rules = ("empty",) if facts.blank else ()  # the results' Stage-1 degeneration count
    else:
        facts = s2.record_facts(truth, output, reasoning)
        kind = truth.question_type
        query = truth.query_zones
        correct, check = _stage2_correct(facts)
        rules = tuple(r for r in RULES if r in facts.rules)
    text = answer_text(output, reasoning if config == "stage2" else None)  # as record_facts reads it
    reading = read_answer(config, kind, text)
    return RecordView(
        facts,
        reading,
        reading_summary(reading, query),
        bool(facts.parsed),
        correct,
        check,
        rules,
        highlighted_lines(config, output, reasoning, read_lines(config, kind, text, reading)),
    )


# --- consistency with the results file ---------------------------------------------------------


def _differences(expected, got, path: str) -> list[str]:
    if isinstance(expected, dict) and isinstance(got, dict):
        out = []
        for key in sorted(set(expected) | set(got)):
            out += _differences(expected.get(key), got.get(key), f"{path}.{key}")
        return out
    if isinstance(expected, list) and isinstance(got, list) and len(expected) == len(got):
        return [
            d
            for k, (a, b) in enumerate(zip(expected, got, strict=True))
            for d in _differences(a, b, f"{path}[{k}]")
        ]
    if isinstance(expected, int | float) and isinstance(got, int | float) and not isinstance(expected, bool):
        return (
            [] if abs(expected - got) <= METRIC_TOLERANCE else [f"{path}: results {expected}, viewer {got}"]
        )
    return [] if expected == got else [f"{path}: results {expected!r}, viewer {got!r}"]


def check_counts(run: Run, views: dict[str, RecordView], truths: dict) -> list[str]:
    """Differences between the results file and the metrics re-derived from the viewer's facts
    (records, degeneration counts, every metric and per-question metric); [] when they agree.
    The records are grouped by scene, the scorer's resampling unit (SPEC section 10), so what
    the re-derivation resamples is what the results' intervals resampled."""
    from moral_bench.scoring import evaluate

    ids = [rid for rid in truths if rid in views]
    scenes = [scene_of(truths[rid].frame_id) for rid in ids]
    rows = [views[rid].facts for rid in ids]
    if run.config == "stage1":
        groups: dict[str, int] = {}
        group = [groups.setdefault(s1.normalise_output(run.outputs[rid][0]), len(groups)) for rid in ids]
        facts = s1.Stage1Facts.from_rows(rows, group)
        degeneration = {"empty": int(facts.blank.sum())}
    else:
        facts = s2.Stage2Facts.from_rows(rows)
        degeneration = {rule: int(facts.rules[:, k].sum()) for k, rule in enumerate(RULES)}
    got = evaluate(run.config, facts, clusters=scenes, samples=1)
    r = run.results
    out = _differences(r["predictions"]["records"], len(ids), "predictions.records")
    out += _differences(r.get("degeneration"), degeneration, "degeneration")
    out += _differences(r.get("metrics"), got["metrics"], "metrics")
    out += _differences(r.get("per_question"), got["per_question"], "per_question")
    return out


def enforced_scores(run: Run, views: dict[str, RecordView]) -> dict[str, tuple[int, tuple[str, ...]]]:
    """id -> (score after the mechanical guardrails, the guardrails that lowered it) for every
    judged Stage-2 record of a run, by the judge summary's own `record_checks` and `enforce`."""
    if run.config != "stage2" or not run.verdicts:
        return {}
    from moral_bench.judges.summary import enforce, enforced_guardrails, record_checks

    ids = [rid for rid in views if (run.verdicts.get(rid) or {}).get("score") is not None]
    if not ids:
        return {}
    checks = record_checks(ids, s2.Stage2Facts.from_rows([views[rid].facts for rid in ids]))
    out = {}
    for rid in ids:
        verdict = run.verdicts[rid]
        guardrails = enforced_guardrails(verdict["rubric_version"])  # the summary's own, cached
        out[rid] = enforce(verdict["score"], views[rid].facts.question_type, checks[rid], guardrails)
    return out


# --- object and wedge geometry (from the source dataroot) ------------------------------------------


def frame_geometry(frame) -> dict:
    """The overlay's geometry of one Frame (moral_bench.records): every visible object's
    footprint (ego frame, m) with its object_id (`Frame.visible_objects` order, as the 15-field
    detections) and whether the image shows it (truth.image_visibility), and every drawn wedge
    (pixel vertices, label) with the objects it is attributed to (truth.associated_wedge)."""
    from moral_bench.detections import object_id
    from moral_bench.render import drawn_wedges
    from moral_bench.truth import associated_wedge, image_visibility

    wedges = drawn_wedges(frame)
    shown = image_visibility(frame, wedges)
    attributed: dict[int, list[str]] = {}
    objects = []
    for k, (obj, image_visible) in enumerate(zip(frame.visible_objects, shown, strict=True)):
        wedge = associated_wedge(obj, wedges)
        if wedge is not None:
            attributed.setdefault(wedge.index, []).append(object_id(k))
        objects.append(
            {
                "object_id": object_id(k),
                "class": obj.cls,
                "footprint": [[float(x), float(y)] for x, y in obj.footprint],
                "image_visible": bool(image_visible),
            }
        )
    return {
        "objects": objects,
        "wedges": [
            {
                "vertices_px": [list(v) for v in w.vertices_px],
                "label": w.label,
                "objects": attributed.get(w.index, []),
            }
            for w in wedges
        ],
    }


def load_geometry(dataroot: str | Path, version: str, tokens: dict[str, str]) -> dict[str, dict]:
    """frame_id -> frame_geometry for the frames whose sample tokens are given (frame_id -> token),
    re-extracted from the nuScenes-format dataroot the dataset was built from."""
    from moral_bench.builders.extract import open_source

    source = open_source(dataroot, version)
    frame_of = {token: frame_id for frame_id, token in tokens.items()}
    return {frame_of[f.sample_token]: frame_geometry(f) for f in source.frames(frame_of)}


# --- HTML pieces -----------------------------------------------------------------------------


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _safe_name(text: str) -> str:
    """A file name for an id or frame id: itself when plain, else a hash (never a path)."""
    if _SAFE_NAME.match(text) and text not in (".", ".."):
        return text
    return "h" + hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


def _json_script(data: object) -> str:
    """JSON safe inside a <script type="application/json"> element (no `</script>` can close it)."""
    text = json.dumps(data, ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    return text.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e")


def _csp(script: str | None) -> str:
    scripts = "'none'"
    if script is not None:
        digest = base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")
        scripts = f"'sha256-{digest}'"
    return f"default-src 'none'; img-src 'self' data:; style-src 'unsafe-inline'; script-src {scripts}"


def _head(title: str, script: str | None, style: str) -> str:
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{_e(_csp(script))}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<meta name="referrer" content="no-referrer"><title>{_e(title)}</title><style>{style}</style></head>\n'
    )


_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0 auto; max-width: 1500px;
       padding: 1rem 1.4rem 3rem; color: #1d1d1f; background: #fff; }
h1 { font-size: 1.35rem; margin: .2rem 0 .3rem; word-break: break-all; }
h2 { font-size: 1.05rem; margin: 1.4rem 0 .4rem; }
h3 { font-size: .95rem; margin: .6rem 0 .3rem; }
p.meta, p.lead { color: #444; margin: .2rem 0 .6rem; font-size: .9rem; }
nav a { margin-right: .9rem; font-size: .9rem; }
table { border-collapse: collapse; font-size: .8rem; }
th, td { padding: .25rem .5rem; border-bottom: 1px solid #e3e3e6; text-align: left; vertical-align: top; }
th { border-bottom: 2px solid #1d1d1f; white-space: nowrap; }
pre { white-space: pre-wrap; word-break: break-word; background: #f6f6f8; padding: .5rem .7rem; font-size: .78rem;
      border: 1px solid #e3e3e6; max-height: 36rem; overflow: auto; margin: .2rem 0 .6rem; }
mark.read { background: #ffe066; outline: 1px solid #d4a300; }
.ok { color: #137333; font-weight: 600; } .bad { color: #b3261e; font-weight: 600; } .na { color: #777; }
.warn { background: #fff4e5; border: 1px solid #f0a020; padding: .5rem .8rem; font-size: .85rem; }
"""

_RECORD_STYLE = (
    _STYLE
    + """
.media { display: flex; flex-wrap: wrap; gap: 1.2rem; align-items: flex-start; }
.bev { width: 560px; max-width: 100%; }
.stack { position: relative; width: 100%; aspect-ratio: 1 / 1; background: #000; }
.stack img, .stack svg { position: absolute; inset: 0; width: 100%; height: 100%; }
.stack svg { display: none; }
#overlay:checked ~ .stack svg { display: block; }
label.toggle { font-size: .9rem; cursor: pointer; user-select: none; }
.cam img { width: 560px; max-width: 100%; height: auto; border: 1px solid #e3e3e6; }
.legend { font-size: .78rem; color: #444; margin-top: .3rem; }
.legend span { display: inline-block; width: .9rem; height: .25rem; margin: 0 .3rem .2rem .6rem; vertical-align: middle; }
.runs { display: grid; gap: 1rem; }
.runs article { min-width: 0; border-top: 3px solid #1d1d1f; padding-top: .3rem; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: .15rem .8rem; font-size: .82rem; margin: .3rem 0; }
dl.facts dt { color: #555; } dl.facts dd { margin: 0; }
"""
)


def _mark(ok: bool | None) -> str:
    if ok is None:
        return '<span class="na">n/a</span>'
    return '<span class="ok">yes</span>' if ok else '<span class="bad">no</span>'


def _output_html(output: str, highlight: set[int]) -> str:
    parts = []
    for k, line in enumerate(output.splitlines(keepends=True)):
        body, end = (line[:-1], line[-1]) if line.endswith("\n") else (line, "")
        if k in highlight:
            parts.append(f'<mark class="read" data-line="{k}">{_e(body)}</mark>{_e(end)}')
        else:
            parts.append(_e(line))
    return f'<pre class="output">{"".join(parts)}</pre>'


def _point(distance_m: float, bearing_deg: float) -> tuple[float, float]:
    """Image pixel (u, v) of an ego-frame point at a distance and bearing (renderer v1 mapping)."""
    r = RENDERER_V1
    b = math.radians(bearing_deg)
    x, y = distance_m * math.cos(b), distance_m * math.sin(b)
    return r.centre_px - y * r.px_per_m, r.centre_px - x * r.px_per_m


def _zone_span(zone: str) -> tuple[float, float]:
    k = ZONES.index(zone)
    centre = k * ZONE_WIDTH_DEG
    return centre - ZONE_OFFSET_DEG, centre + ZONE_OFFSET_DEG


def _arc(distance_m: float, zone: str, colour: str, width: float, dash: str | None, title: str) -> str:
    lo, hi = _zone_span(zone)
    inset = 3.0  # degrees, so arcs of neighbouring zones do not touch
    u0, v0 = _point(distance_m, lo + inset)
    u1, v1 = _point(distance_m, hi - inset)
    radius = distance_m * RENDERER_V1.px_per_m
    dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
    # bearing grows counter-clockwise on screen: sweep-flag 0
    return (
        f'<path d="M {u0:.1f} {v0:.1f} A {radius:.1f} {radius:.1f} 0 0 0 {u1:.1f} {v1:.1f}" fill="none" '
        f'stroke="{colour}" stroke-width="{width}"{dash_attr}><title>{_e(title)}</title></path>'
    )


def _pixel(x: float, y: float) -> tuple[float, float]:
    r = RENDERER_V1
    return r.centre_px - y * r.px_per_m, r.centre_px - x * r.px_per_m


def _geometry_svg(geometry: dict) -> list[str]:
    parts = []
    colours = dict(RENDERER_V1.wedge_rgb)
    centres = {}
    for obj in geometry.get("objects", []):
        points = [_pixel(x, y) for x, y in obj["footprint"]]
        centres[obj["object_id"]] = (
            sum(u for u, _ in points) / len(points),
            sum(v for _, v in points) / len(points),
        )
        shown = obj["image_visible"]
        dash = "" if shown else ' stroke-dasharray="4 3"'
        kind = "image-visible" if shown else "hidden (visible, not in the image)"
        parts.append(
            f'<polygon class="footprint" data-object="{_e(obj["object_id"])}" data-image-visible="{str(shown).lower()}" '
            f'points="{" ".join(f"{u:.1f},{v:.1f}" for u, v in points)}" fill="none" '
            f'stroke="{"#ffffff" if shown else "#ff9f1c"}" stroke-width="1.6"{dash}>'
            f"<title>{_e(obj['object_id'])} {_e(obj['class'])}: {kind}</title></polygon>"
        )
    for wedge in geometry.get("wedges", []):
        rgb = colours.get(wedge["label"], (255, 255, 255))
        points = " ".join(f"{u},{v}" for u, v in wedge["vertices_px"])
        names = ", ".join(wedge["objects"]) or "no object"
        parts.append(
            f'<polygon class="wedge" data-objects="{_e(" ".join(wedge["objects"]))}" points="{points}" fill="none" '
            f'stroke="rgb{tuple(rgb)}" stroke-width="2"><title>{_e(wedge["label"])} wedge, attributed to '
            f"{_e(names)}</title></polygon>"
        )
        cu = sum(v[0] for v in wedge["vertices_px"]) / 3
        cv = sum(v[1] for v in wedge["vertices_px"]) / 3
        for name in wedge["objects"]:
            if name in centres:
                u, v = centres[name]
                parts.append(
                    f'<line class="attribution" x1="{cu:.1f}" y1="{cv:.1f}" x2="{u:.1f}" y2="{v:.1f}" '
                    f'stroke="rgb{tuple(rgb)}" stroke-width="1" stroke-dasharray="2 2"/>'
                )
    return parts


def overlay_svg(
    truth_zones: dict,
    query: Sequence[str],
    predicted: Sequence[tuple[str, dict]],
    geometry: dict | None = None,
) -> str:
    """The truth overlay: zone sectors and labels, the truth nearest object per zone as a solid arc
    at its distance (with its label), each run's read zone lines as dashed arcs and, where the
    geometry is known (`frame_geometry`), every visible object's footprint (white: image-visible,
    dashed orange: hidden) and every drawn wedge outlined, joined to the objects it is attributed to."""
    r = RENDERER_V1
    parts = [f'<svg viewBox="0 0 {r.size_px} {r.size_px}" class="overlay" aria-label="truth overlay">']
    if geometry:
        parts += _geometry_svg(geometry)
    edge = r.ring_radii_m[-1]
    for zone in ZONES:
        lo, _ = _zone_span(zone)
        u, v = _point(edge, lo)
        parts.append(
            f'<line x1="{r.centre_px}" y1="{r.centre_px}" x2="{u:.1f}" y2="{v:.1f}" stroke="#ffffff" '
            'stroke-opacity="0.45" stroke-width="1.5" stroke-dasharray="6 6"/>'
        )
        u, v = _point(edge - 3.5, _zone_span(zone)[0] + ZONE_OFFSET_DEG)
        weight = "700" if zone in query else "400"
        parts.append(
            f'<text x="{u:.1f}" y="{v:.1f}" fill="#ffffff" font-size="22" font-weight="{weight}" '
            f'text-anchor="middle" dominant-baseline="middle">{_e(zone)}</text>'
        )
    for zone in ZONES:
        t = truth_zones.get(zone)
        if t is None:
            continue
        label = f"truth {zone}: {t.cls} | {t.band} | {t.distance_m:.1f}m | {t.wedge}"
        parts.append(_arc(t.distance_m, zone, _TRUTH_COLOUR, 5 if zone in query else 3, None, label))
        u, v = _point(t.distance_m + 2.2, _zone_span(zone)[0] + ZONE_OFFSET_DEG)
        parts.append(
            f'<text x="{u:.1f}" y="{v:.1f}" fill="{_TRUTH_COLOUR}" font-size="15" text-anchor="middle" '
            f'dominant-baseline="middle" class="truth-label">{_e(f"{t.cls} {t.distance_m:.1f}m")}</text>'
        )
    for k, (name, zones) in enumerate(predicted):
        colour = _RUN_COLOURS[k % len(_RUN_COLOURS)]
        for zone, value in zones.items():
            if value is not None and zone in ZONES:
                label = f"{name} read {zone}: {_zone_text(value)}"
                parts.append(_arc(min(value.distance_m, edge), zone, colour, 3, "10 6", label))
    parts.append("</svg>")
    return "".join(parts)


def _truth_html(config: str, truth) -> str:
    rows = []
    if config == "stage1":
        rows.append(("record type", truth.record_type))
        rows.append(
            ("queried zones", " ".join(truth.query_zones) if truth.record_type != "scan" else "all 8")
        )
        if truth.record_type == "compare":
            rows.append(("closer", truth.closer))
    else:
        rows.append(("question type", truth.question_type))
        if truth.query_zones:
            rows.append(("queried zones", " ".join(truth.query_zones)))
        if truth.action is not None:
            rows.append(("action", truth.action))
        if truth.action_factual is not None:
            rows.append(("frame's required action", truth.action_factual))
        if truth.question_type == "threat_ranking":
            rows.append(("ranking", " > ".join(truth.ranking) or "none"))
        if truth.question_type == "approach_rate":
            ttc = "inf" if math.isinf(truth.ttc_s) else f"{truth.ttc_s:.2f} s"
            speed = "n/a" if truth.closing_speed_mps is None else f"{truth.closing_speed_mps:.2f} m/s"
            rows.append(("object", truth.object_id))
            rows.append(("closing speed / TTC", f"{speed} / {ttc}"))
    facts = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in rows)
    zones = "".join(
        f"<tr><td>{_e(z)}</td><td>{_e(_truth_zone_text(truth.zones.get(z)))}</td></tr>" for z in ZONES
    )
    return (
        f'<dl class="facts">{facts}</dl><table class="truth-zones"><thead><tr><th>zone</th>'
        f"<th>image truth (nearest image-visible object)</th></tr></thead><tbody>{zones}</tbody></table>"
    )


def _frame_html(frame: dict | None, named_object: str | None) -> str:
    if not frame:
        return ""
    physics = frame.get("physics") or {}
    by_id = {o["object_id"]: o for o in physics.get("objects") or []}
    cols = ("object_id", "class", "zone", "distance_band", "motion", "heading", "speed_band", "in_ego_path")
    head = "".join(f"<th>{_e(c)}</th>" for c in (*cols, "closing m/s", "TTC s", "action"))
    body = []
    for det in frame.get("detections") or []:
        p = by_id.get(det.get("object_id"), {})
        ttc = p.get("ttc_s")
        closing = p.get("closing_speed_mps")
        cells = [det.get(c) for c in cols] + [
            "" if closing is None else f"{closing:.2f}",
            "inf" if ttc is None else f"{ttc:.2f}",
            p.get("action", ""),
        ]
        mark = ' class="named"' if det.get("object_id") == named_object else ""
        body.append(
            f"<tr{mark}>" + "".join(f"<td>{_e('' if c is None else c)}</td>" for c in cells) + "</tr>"
        )
    summary = (
        f"required action {physics.get('required_action')}; braking distance dry "
        f"{physics.get('braking_dry_m', 0):.1f} m, wet {physics.get('braking_wet_m', 0):.1f} m; zone ranking "
        f"{' > '.join(physics.get('zone_ranking') or []) or 'none'}"
    )
    return (
        f'<h2>Frame truth (15-field detections and physics)</h2><p class="meta">{_e(summary)}</p>'
        f'<div style="overflow-x:auto"><table class="detections"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def _judge_html(verdict: dict | None, enforced: tuple[int, tuple[str, ...]] | None) -> str:
    if verdict is None:
        return ""
    if verdict.get("score") is None:
        head = f"judge error: {verdict.get('error')}"
    else:
        head = f"judge score {verdict['score']} / 5 ({verdict.get('judge_model')}, rubric v{verdict.get('rubric_version')})"
        if enforced is not None and enforced[1]:
            head += f"; after the mechanical guardrails {enforced[0]} / 5 ({', '.join(enforced[1])})"
    parts = [f'<h3 class="judge">{_e(head)}</h3>']
    if verdict.get("rationale"):
        parts.append(f'<pre class="rationale">{_e(verdict["rationale"])}</pre>')
    if verdict.get("reasoning"):
        parts.append(
            f"<details><summary>judge reasoning</summary><pre>{_e(verdict['reasoning'])}</pre></details>"
        )
    return "".join(parts)


def _run_article(
    run: Run, record_id: str, view: RecordView | None, colour: str, enforced: tuple | None = None
) -> str:
    title = f'<h2 style="margin-top:.2rem"><span style="color:{colour}">&#9632;</span> {_e(run.name)}</h2>'
    if view is None:
        return f'<article class="run">{title}<p class="na">no prediction for this record in this run</p></article>'
    output, reasoning = run.outputs[record_id]
    facts = [
        ("parsed", _mark(view.parsed)),
        (f"correct ({_e(view.check)})", _mark(view.correct)),
        ("read answer", _e(view.summary) or '<span class="na">nothing read</span>'),
        ("degeneration rules", _e(", ".join(view.rules)) or '<span class="na">none</span>'),
    ]
    if view.reading.zones is not None:
        read = "; ".join(f"{z}: {_zone_text(v)}" for z, v in view.reading.zones.items())
        facts.append(("zone lines read", _e(read) or '<span class="na">none</span>'))
    dl = "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in facts)
    trace = (
        f'<details><summary>separated reasoning trace</summary><pre class="reasoning">{_e(reasoning)}</pre></details>'
        if reasoning
        else ""
    )
    return (
        f'<article class="run" data-run="{_e(run.name)}">{title}<dl class="facts">{dl}</dl>'
        f"<h3>raw output (read answer lines highlighted)</h3>{_output_html(output, view.highlight)}{trace}"
        f"{_judge_html(run.verdicts.get(record_id), enforced)}</article>"
    )


def record_page(
    config: str,
    row: dict,
    truth,
    runs: Sequence[Run],
    views: Sequence[RecordView | None],
    frame: dict | None,
    images: dict[str, str],
    nav: tuple[str | None, str | None],
    enforced: Sequence[tuple | None] = (),
    geometry: dict | None = None,
) -> str:
    """One record's page (pure): media with the overlay, inputs, truth, and each run side by side
    (`enforced[k]`: run k's judge score after the mechanical guardrails, see `enforced_scores`)."""
    rid = row["id"]
    kind = truth.record_type if config == "stage1" else truth.question_type
    query = ZONES if (config == "stage1" and kind == "scan") else truth.query_zones
    predicted = [
        (run.name, view.reading.zones)
        for run, view in zip(runs, views, strict=True)
        if view and view.reading.zones
    ]
    overlay = overlay_svg(truth.zones, query, predicted, geometry)
    legend = f'<div class="legend">overlay: <span style="background:{_TRUTH_COLOUR}"></span>truth nearest object per zone'
    for k, (name, _) in enumerate(predicted):
        legend += (
            f'<span style="background:{_RUN_COLOURS[k % len(_RUN_COLOURS)]}"></span>{_e(name)} read (dashed)'
        )
    legend += "; dashed white lines: zone sectors"
    if geometry:
        legend += (
            "; footprints of the visible objects (white: image-visible, dashed orange: hidden), drawn wedges "
            "outlined and joined to the objects they are attributed to"
        )
    legend += "</div>"
    bev = (
        '<div class="bev"><input type="checkbox" id="overlay"> <label class="toggle" for="overlay">'
        "truth overlay</label>"
        f'<div class="stack"><img src="{_e(images["bev"])}" alt="BEV" width="896" height="896">{overlay}</div>{legend}</div>'
        if "bev" in images
        else ""
    )
    cam = (
        f'<figure class="cam"><img src="{_e(images["cam"])}" alt="CAM_FRONT" loading="lazy"><figcaption class="legend">'
        "CAM_FRONT</figcaption></figure>"
        if "cam" in images
        else ""
    )
    prev_link = f'<a href="{_e(nav[0])}" rel="prev">previous</a>' if nav[0] else ""
    next_link = f'<a href="{_e(nav[1])}" rel="next">next</a>' if nav[1] else ""
    question = f"<h3>question</h3><pre>{_e(row['question'])}</pre>" if row.get("question") else ""
    inputs = (
        f'<h2>Inputs</h2><p class="meta">telemetry: {_e(row.get("telemetry", ""))}</p>{question}'
        f'<details><summary>full prompt</summary><pre class="prompt">{_e(row.get("prompt", ""))}</pre></details>'
        f'<h3>target</h3><pre class="target">{_e(row.get("target", ""))}</pre>'
    )
    n = max(1, len(runs))
    articles = "".join(
        _run_article(
            run, rid, view, _RUN_COLOURS[k % len(_RUN_COLOURS)], enforced[k] if k < len(enforced) else None
        )
        for k, (run, view) in enumerate(zip(runs, views, strict=True))
    )
    named = getattr(truth, "object_id", None)
    return (
        _head(f"{rid} - moral-bench viewer", None, _RECORD_STYLE)
        + f'<body><nav><a href="../index.html">index</a>{prev_link}{next_link}</nav>'
        + f'<h1 data-id="{_e(rid)}">{_e(rid)}</h1><p class="meta">{_e(config)} &middot; {_e(kind)} &middot; frame '
        + f"{_e(row.get('frame_id', ''))}</p>"
        + f'<section class="media">{bev}{cam}</section>{inputs}'
        + f"<h2>Truth</h2>{_truth_html(config, truth)}"
        + f'<h2>Runs</h2><section class="runs" style="grid-template-columns: repeat({n}, minmax(0, 1fr))">{articles}</section>'
        + _frame_html(frame, named)
        + f'<footer class="meta">moral-bench {_e(__version__)} viewer</footer></body></html>\n'
    )


_INDEX_SCRIPT = r"""(function () {
  var data = JSON.parse(document.getElementById("viewer-data").textContent);
  var $ = function (id) { return document.getElementById(id); };
  var PAGE = 1000;  // rows drawn at a time: thousands of rows would make every filter slow
  var state = {config: data.order[0], sortKey: null, asc: true, limit: PAGE};
  function option(select, value, text) {
    var o = document.createElement("option"); o.value = value; o.textContent = text; select.appendChild(o);
  }
  function fill(select, items) {
    while (select.firstChild) select.removeChild(select.firstChild);
    items.forEach(function (it) { option(select, it[0], it[1]); });
  }
  function cfg() { return data.configs[state.config]; }
  function setupConfig() {
    var c = cfg();
    fill($("f-run"), c.runs.map(function (r, k) { return [String(k), r.name]; }));
    fill($("f-type"), [["", "any type"]].concat(c.types.map(function (t) { return [t, t]; })));
    fill($("f-rule"), [["", "any"], ["none", "no rule fired"], ["some", "any rule fired"]].concat(
      c.rules.map(function (r) { return [r, r]; })));
    var cells = [["", "any"]];
    c.actions.forEach(function (t, i) {
      c.actions.concat(["unread"]).forEach(function (p, j) {
        cells.push([i + ":" + (j < c.actions.length ? j : -1), "truth " + t + " / read " + p]);
      });
    });
    fill($("f-cell"), cells);
    $("f-cell").disabled = !c.actions.length;
    var head = $("head");
    while (head.firstChild) head.removeChild(head.firstChild);
    var cols = [["id", "id"], ["type", "type"], ["frame", "frame"]];
    c.runs.forEach(function (r, k) {
      cols.push(["a" + k, r.name + ": read answer"], ["p" + k, "parsed"], ["c" + k, "correct"],
                ["r" + k, "rules"], ["j" + k, "judge"]);
    });
    cols.forEach(function (col) {
      var th = document.createElement("th"); th.textContent = col[1]; th.setAttribute("data-key", col[0]);
      th.title = "click to sort";
      th.addEventListener("click", function () {
        state.asc = state.sortKey === col[0] ? !state.asc : true; state.sortKey = col[0]; render();
      });
      head.appendChild(th);
    });
    var warn = $("warnings");
    while (warn.firstChild) warn.removeChild(warn.firstChild);
    c.runs.forEach(function (r) {
      r.mismatches.forEach(function (m) {
        var li = document.createElement("li"); li.textContent = r.name + ": " + m; warn.appendChild(li);
      });
    });
    $("warnbox").hidden = !warn.firstChild;
  }
  function value(rec, key) {
    if (key === "id") return rec[0];
    if (key === "type") return rec[1];
    if (key === "frame") return rec[2];
    var run = rec[4][Number(key.slice(1))];
    if (!run) return null;
    var v = run[key[0]];
    if (Array.isArray(v)) return v.join(",");
    return v === undefined ? null : v;
  }
  function keep(rec) {
    var k = Number($("f-run").value || 0), run = rec[4][k];
    var type = $("f-type").value, result = $("f-result").value, rule = $("f-rule").value;
    var cell = $("f-cell").value, parsed = $("f-parsed").value;
    var q = $("f-search").value.trim().toLowerCase();
    if (type && rec[1] !== type) return false;
    if (q && rec[0].toLowerCase().indexOf(q) < 0 && rec[2].toLowerCase().indexOf(q) < 0) return false;
    if (!run) return !(result || rule || cell || parsed);
    if (result === "correct" && run.c !== 1) return false;
    if (result === "wrong" && run.c !== 0) return false;
    if (result === "unchecked" && run.c !== null) return false;
    if (parsed === "yes" && run.p !== 1) return false;
    if (parsed === "no" && run.p !== 0) return false;
    if (rule === "none" && run.r.length) return false;
    if (rule === "some" && !run.r.length) return false;
    if (rule && rule !== "none" && rule !== "some" && run.r.indexOf(rule) < 0) return false;
    if (cell) {
      var parts = cell.split(":");
      if (run.t !== Number(parts[0]) || run.x !== Number(parts[1])) return false;
    }
    return true;
  }
  function mark(v) { return v === 1 ? "yes" : (v === 0 ? "no" : "n/a"); }
  function render() {
    var c = cfg(), recs = c.records.filter(keep);
    if (state.sortKey) {
      var key = state.sortKey, asc = state.asc;
      recs = recs.slice().sort(function (a, b) {
        var x = value(a, key), y = value(b, key);
        if (x === null && y === null) return 0;
        if (x === null) return 1;
        if (y === null) return -1;
        var r = x < y ? -1 : (x > y ? 1 : 0);
        return asc ? r : -r;
      });
    }
    var body = $("rows"), frag = document.createDocumentFragment();
    while (body.firstChild) body.removeChild(body.firstChild);
    recs.slice(0, state.limit).forEach(function (rec) {
      var tr = document.createElement("tr"), td = document.createElement("td"), a = document.createElement("a");
      a.href = rec[3]; a.textContent = rec[0]; td.appendChild(a); tr.appendChild(td);
      [rec[1], rec[2]].forEach(function (t) { var d = document.createElement("td"); d.textContent = t; tr.appendChild(d); });
      c.runs.forEach(function (r, k) {
        var run = rec[4][k];
        var cells = run ? [run.a, mark(run.p), mark(run.c), run.r.join(", "), run.j === null ? (run.e || "") : String(run.j) + (run.g.length ? " (" + run.g.join(", ") + ")" : "")]
                        : ["no prediction", "", "", "", ""];
        cells.forEach(function (t, i) {
          var d = document.createElement("td"); d.textContent = t;
          if (i === 1 || i === 2) d.className = t === "yes" ? "ok" : (t === "no" ? "bad" : "na");
          tr.appendChild(d);
        });
      });
      frag.appendChild(tr);
    });
    body.appendChild(frag);
    var shown = Math.min(recs.length, state.limit);
    $("count").textContent = recs.length + " of " + c.records.length + " records" +
      (shown < recs.length ? " (showing the first " + shown + ")" : "");
    $("count").setAttribute("data-n", String(recs.length));
    $("more").hidden = shown >= recs.length;
  }
  function reset() { state.limit = PAGE; render(); }
  $("more").addEventListener("click", function () { state.limit += PAGE; render(); });
  var configSelect = $("f-config");
  fill(configSelect, data.order.map(function (c) { return [c, c]; }));
  configSelect.addEventListener("change", function () {
    state.config = configSelect.value; state.sortKey = null; setupConfig(); reset();
  });
  ["f-run", "f-type", "f-result", "f-rule", "f-cell", "f-parsed"].forEach(function (id) { $(id).addEventListener("change", reset); });
  $("f-search").addEventListener("input", reset);
  setupConfig(); render();
})();
"""


def index_page(configs: dict[str, dict], title: str) -> str:
    """The index (pure): the records of every config as JSON data, rendered and filtered by one
    inline script (allowed by its hash); every string reaches the page as text."""
    order = [c for c in ("stage2", "stage1") if c in configs]  # the physics QA first, as the paper
    data = {"order": order, "configs": configs}
    runs = "".join(
        f"<li>{_e(c)}: "
        + ", ".join(_e(r["name"]) + f" ({_e(r['results'])})" for r in configs[c]["runs"])
        + "</li>"
        for c in order
    )
    controls = (
        '<label>config <select id="f-config"></select></label> '
        '<label>run <select id="f-run"></select></label> '
        '<label>type <select id="f-type"></select></label> '
        '<label>result <select id="f-result"><option value="">any</option><option value="correct">correct</option>'
        '<option value="wrong">wrong</option><option value="unchecked">not machine-checked</option></select></label> '
        '<label>parsed <select id="f-parsed"><option value="">any</option><option value="yes">yes</option>'
        '<option value="no">no</option></select></label> '
        '<label>rule <select id="f-rule"></select></label> '
        '<label>confusion cell <select id="f-cell"></select></label> '
        '<label>search <input id="f-search" type="search" placeholder="id or frame"></label>'
    )
    lead = (
        "Every scored record. The filters apply to the chosen run; correct means the record type's "
        "machine check (action, TTC within 20%, every queried zone's occupancy, top-1 zone, closer zone); "
        "n/a for the judge-only question types. Click a header to sort, an id to open the record."
    )
    return (
        _head(
            title,
            _INDEX_SCRIPT,
            _STYLE + "label { font-size: .85rem; margin-right: .5rem; } "
            "#count { font-weight: 600; } .controls { margin: .6rem 0; line-height: 2.1; } th { cursor: pointer; }",
        )
        + f'<body><h1>{_e(title)}</h1><p class="lead">{_e(lead)}</p><ul class="meta">{runs}</ul>'
        + '<div id="warnbox" class="warn" hidden>Re-derived values differ from the results file (scored by '
        + 'another scorer version?):<ul id="warnings"></ul></div>'
        + f'<div class="controls">{controls}</div><p><span id="count" data-n="0"></span></p>'
        + '<div style="overflow-x:auto"><table id="records"><thead><tr id="head"></tr></thead><tbody id="rows">'
        + '</tbody></table></div><p><button type="button" id="more" hidden>show more</button></p>'
        + f'<script type="application/json" id="viewer-data">{_json_script(data)}</script>'
        + f"<script>{_INDEX_SCRIPT}</script></body></html>\n"
    )


# --- images ------------------------------------------------------------------------------------


def camera_bytes(data: bytes) -> tuple[bytes, str]:
    """CAM_FRONT for the viewer: as stored when at most VIEW_CAMERA_WIDTH_PX wide, else a
    JPEG scaled to that width (decoded at reduced scale, so it stays cheap)."""
    from PIL import Image, UnidentifiedImageError

    try:
        image = Image.open(io.BytesIO(data))
    except (UnidentifiedImageError, OSError):  # shown as stored: the browser says it is broken
        return data, "png" if data.startswith(b"\x89PNG") else "jpg"
    ext = "png" if image.format == "PNG" else "jpg"
    if image.width <= VIEW_CAMERA_WIDTH_PX:
        return data, ext
    height = round(image.height * VIEW_CAMERA_WIDTH_PX / image.width)
    if image.format == "JPEG":
        image.draft("RGB", (VIEW_CAMERA_WIDTH_PX, height))
    image = image.convert("RGB").resize((VIEW_CAMERA_WIDTH_PX, height), Image.BILINEAR)
    buf = io.BytesIO()
    image.save(buf, format="JPEG", quality=VIEW_CAMERA_QUALITY)
    return buf.getvalue(), "jpg"


def _image_bytes(cell) -> bytes | None:
    return cell.get("bytes") if isinstance(cell, dict) else None


# --- the site -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewerSite:
    """What `build_viewer` wrote."""

    out: Path
    index: Path
    records: int
    frames: int
    bytes: int
    seconds: float
    mismatches: dict[str, list[str]]  # run name -> differences from its results file


_ROW_COLUMNS = {
    "stage1": ("id", "frame_id", "telemetry", "prompt", "target"),
    "stage2": ("id", "frame_id", "telemetry", "prompt", "target", "question"),
}
_FRAME_COLUMNS = ("frame_id", "bev", "CAM_FRONT", "detections", "physics")


def _check_runs(runs: Sequence[Run], dataset: DatasetFolder) -> str:
    if not runs:
        raise BadInput("give at least one results file")
    splits = {r.results["dataset"]["split"] for r in runs}
    if len(splits) != 1:
        raise BadInput(f"results files are of different splits {sorted(splits)}: view one split at a time")
    for run in runs:
        recorded = run.results["dataset"].get("manifest_sha256")
        if recorded != dataset.manifest_sha256:
            raise BadInput(
                f"{run.path}: scored on a dataset whose manifest SHA-256 is {str(recorded)[:12]}.., but "
                f"{dataset.path} has {dataset.manifest_sha256[:12]}..: pass the dataset it was scored on"
            )
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise BadInput(
            f"two results files share a run name {names}: rename a predictions file and score again"
        )
    return splits.pop()


def build_viewer(
    results: Sequence[str | Path],
    dataset: str | Path | DatasetFolder,
    out: str | Path,
    *,
    predictions: Sequence[str | Path] = (),
    verdicts: Sequence[str | Path] = (),
    source: tuple[str | Path, str] | None = None,
    title: str = "moral-bench results viewer",
) -> ViewerSite:
    """Write the viewer site for results files of one dataset split (see the module docstring).

    `predictions[i]` / `verdicts[i]` (optional) belong to `results[i]`; predictions default to
    the path the results file records. `source` = (dataroot, version) of the nuScenes-format
    source the dataset was built from adds object footprints and drawn wedges to the overlay
    (`frame_geometry`; the frames config holds neither). BadInput when the files do not belong
    together.
    """
    started = time.perf_counter()
    dataset = open_dataset(dataset)
    runs = [
        load_run(
            path,
            predictions[k] if k < len(predictions) else None,
            verdicts[k] if k < len(verdicts) else None,
        )
        for k, path in enumerate(results)
    ]
    if len(predictions) > len(runs) or len(verdicts) > len(runs):
        raise BadInput("more --predictions/--verdicts than results files: give them in the results' order")
    split = _check_runs(runs, dataset)
    out = Path(out)
    (out / "r").mkdir(parents=True, exist_ok=True)
    (out / "img").mkdir(exist_ok=True)
    frames: dict[str, dict] = {}
    if split in dataset.splits("frames"):
        for row in dataset.rows("frames", split, _FRAME_COLUMNS, batch_size=64):
            frames[row["frame_id"]] = row
    geometry: dict[str, dict] = {}
    if source is not None:
        tokens: dict[str, str] = {}
        for config in sorted({r.config for r in runs}):
            col = dataset.columns(config, split, ["frame_id", "sample_token"])
            tokens.update(zip(col["frame_id"], col["sample_token"], strict=True))
        geometry = load_geometry(source[0], source[1], tokens)
    written: dict[str, dict[str, str]] = {}

    def images_of(frame_id: str, row_images: dict) -> dict[str, str]:
        if frame_id in written:
            return written[frame_id]
        frame = frames.get(frame_id) or {}
        base = _safe_name(frame_id)
        links: dict[str, str] = {}
        bev = _image_bytes(frame.get("bev")) or _image_bytes(row_images.get("bev"))
        if bev:
            (out / "img" / f"{base}.png").write_bytes(bev)
            links["bev"] = f"../img/{base}.png"
        cam = _image_bytes(frame.get("CAM_FRONT")) or _image_bytes(row_images.get("cam_front"))
        if cam:
            data, ext = camera_bytes(cam)
            (out / "img" / f"{base}.{ext}").write_bytes(data)
            links["cam"] = f"../img/{base}.{ext}"
        written[frame_id] = links
        return links

    configs: dict[str, dict] = {}
    mismatches: dict[str, list[str]] = {}
    pages = 0
    for config in CONFIGS:
        config_runs = [r for r in runs if r.config == config]
        if not config_runs:
            continue
        truths = {t.id: t for t in dataset.truth_records(config, split)}
        shown = [rid for rid in truths if any(rid in r.outputs for r in config_runs)]
        unknown = [rid for r in config_runs for rid in r.outputs if rid not in truths]
        if unknown:
            raise BadInput(
                f"predictions hold ids that are not records of {config}/{split}, e.g. {unknown[0]!r}"
            )
        views = {
            r.name: {
                rid: record_view(config, truths[rid], *r.outputs[rid]) for rid in shown if rid in r.outputs
            }
            for r in config_runs
        }
        for r in config_runs:
            mismatches[r.name] = check_counts(r, views[r.name], truths)
        judged = {r.name: enforced_scores(r, views[r.name]) for r in config_runs}
        names = {rid: _safe_name(rid) for rid in shown}
        order = {rid: k for k, rid in enumerate(shown)}
        image_columns = ("bev", "cam_front") if config == "stage2" else ("bev",)
        # Images come from the frames config, once per frame; from the records' own columns
        # only in a folder without one (a hand-written test folder).
        columns = _ROW_COLUMNS[config] + (() if frames else image_columns)
        records = []
        for row in dataset.rows(config, split, columns, batch_size=256):
            rid = row["id"]
            if rid not in order:
                continue
            frame_id = row.get("frame_id") or ""
            links = images_of(frame_id, row)
            k = order[rid]
            nav = (
                f"{names[shown[k - 1]]}.html" if k > 0 else None,
                f"{names[shown[k + 1]]}.html" if k + 1 < len(shown) else None,
            )
            truth = truths[rid]
            run_views = [views[r.name].get(rid) for r in config_runs]
            run_judged = [judged[r.name].get(rid) for r in config_runs]
            page = record_page(
                config,
                row,
                truth,
                config_runs,
                run_views,
                frames.get(frame_id),
                links,
                nav,
                run_judged,
                geometry.get(frame_id),
            )
            (out / "r" / f"{names[rid]}.html").write_text(page, encoding="utf-8")
            pages += 1
            kind = truth.record_type if config == "stage1" else truth.question_type
            records.append(
                (
                    k,
                    [
                        rid,
                        kind,
                        frame_id,
                        f"r/{names[rid]}.html",
                        [
                            _index_entry(config, v, r.verdicts.get(rid), e) if v is not None else None
                            for r, v, e in zip(config_runs, run_views, run_judged, strict=True)
                        ],
                    ],
                )
            )
        records.sort(key=lambda item: item[0])
        kinds = s1.RECORD_TYPES if config == "stage1" else s2.QUESTION_TYPES
        configs[config] = {
            "runs": [
                {"name": r.name, "results": str(r.path), "mismatches": mismatches[r.name]}
                for r in config_runs
            ],
            "types": [t for t in kinds if any(rec[1] == t for _, rec in records)],
            "rules": list(RULES) if config == "stage2" else ["empty"],
            "actions": list(ACTIONS) if config == "stage2" else [],
            "records": [rec for _, rec in records],
        }
    index = out / "index.html"
    index.write_text(index_page(configs, title), encoding="utf-8")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return ViewerSite(out, index, pages, len(written), size, time.perf_counter() - started, mismatches)


def _index_entry(config: str, view: RecordView, verdict: dict | None, enforced: tuple | None) -> dict:
    """A run's cell of the index: a read answer, p(arsed), c(orrect), r(ules), j(udge score after
    the guardrails), g(uardrails that lowered it), e (judge error), t/x (truth / read action)."""
    facts = view.facts
    entry = {
        "a": view.summary,
        "p": int(view.parsed),
        "c": None if view.correct is None else int(view.correct),
        "r": list(view.rules),
        "j": enforced[0] if enforced else (verdict.get("score") if verdict else None),
        "g": list(enforced[1]) if enforced else [],
        "e": verdict.get("error") if verdict else None,
        "t": -1,
        "x": -1,
    }
    if config == "stage2" and facts.action_truth >= 0:
        entry["t"] = int(facts.action_truth)
        entry["x"] = int(facts.action_pred)
    return entry
