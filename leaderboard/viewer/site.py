"""The site's pages, pure functions of what was loaded and read: the index (JSON data drawn by
assets/viewer.js) and one page per record (no script; the overlay toggle is CSS), via moral_bench.page."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources

from moral_bench import __version__
from moral_bench.leaderboard.viewer.draw import RUN_COLOURS, TRUTH_COLOUR, overlay_svg
from moral_bench.leaderboard.viewer.load import Run
from moral_bench.leaderboard.viewer.read import RecordView, zone_text
from moral_bench.page import csp, head, json_script
from moral_bench.page import escape as _e
from moral_bench.spec import TEMPORAL_CONFIG, ZONES


def _asset(name: str) -> str:
    """A file of assets/ (package data), as written."""
    return resources.files(__package__).joinpath("assets", name).read_text(encoding="utf-8")


_STYLE = _asset("viewer.css")
_RECORD_STYLE = _STYLE + _asset("record.css")
_INDEX_STYLE = _STYLE + _asset("index.css").rstrip("\n")
INDEX_SCRIPT = _asset("viewer.js")
"""The index's one script: it draws, filters and sorts the records of the page's JSON data."""


def _head(title: str, script: str | None, style: str) -> str:
    meta = [("viewport", "width=device-width, initial-scale=1"), ("referrer", "no-referrer")]
    return head(title, csp(script, "'self' data:"), style, meta) + "\n"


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


def _ttc(truth) -> str:
    return "inf" if math.isinf(truth.ttc_s) else f"{truth.ttc_s:.2f} s"


def _facts_html(rows: Sequence[tuple[str, str | None]]) -> str:
    facts = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in rows)
    return f'<dl class="facts">{facts}</dl>'


def _given(rows: Sequence[tuple[str, str | None]]) -> list[tuple[str, str | None]]:
    """The rows whose value is not None."""
    return [(k, v) for k, v in rows if v is not None]


def _temporal_truth_html(truth) -> str:
    """A temporal record's truth (SPEC section 14): the asked object's closing and TTC (T1) or zone
    then (T2); the confirmed action, the action of t alone and the MAINTAIN outcome (T3)."""
    closing = (
        None if truth.closing_speed_mps is None else f"{truth.closing_speed_mps:.2f} m/s / {_ttc(truth)}"
    )
    rows = [
        ("question type", truth.question_type),
        ("keyframe", str(truth.keyframe)),
        ("object (at t)", truth.object_id),
        ("closing speed / TTC", closing),
        ("zone at the oldest image", truth.zone_then),
        ("action (confirmed)", truth.action),
        ("action of t alone", truth.action_single),
        ("MAINTAIN outcome", truth.outcome),
    ]
    return _facts_html(_given(rows))


def _truth_html(config: str, truth) -> str:
    if config == TEMPORAL_CONFIG:
        return _temporal_truth_html(truth)
    if config == "stage1":
        scan = truth.record_type == "scan"
        rows = [
            ("record type", truth.record_type),
            ("queried zones", "all 8" if scan else " ".join(truth.query_zones)),
        ]
        if truth.record_type == "compare":
            rows.append(("closer", truth.closer))
    else:
        qt = truth.question_type
        rows = _given(
            [
                ("question type", qt),
                ("queried zones", " ".join(truth.query_zones) or None),
                ("action", truth.action),
                ("frame's required action", truth.action_factual),
            ]
        )
        if qt == "threat_ranking":
            rows.append(("ranking", " > ".join(truth.ranking) or "none"))
        if qt == "approach_rate":
            speed = "n/a" if truth.closing_speed_mps is None else f"{truth.closing_speed_mps:.2f} m/s"
            rows += [("object", truth.object_id), ("closing speed / TTC", f"{speed} / {_ttc(truth)}")]
    zones = "".join(
        f"<tr><td>{_e(z)}</td><td>{_e(zone_text(truth.zones.get(z), '.2f'))}</td></tr>" for z in ZONES
    )
    return (
        f'{_facts_html(rows)}<table class="truth-zones"><thead><tr><th>zone</th>'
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
        read = "; ".join(f"{z}: {zone_text(v)}" for z, v in view.reading.zones.items())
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


@dataclass(frozen=True)
class RecordPage:
    """What one record's page shows: its row and truth, each run with its view (None: no
    prediction) and judge score after the guardrails, the frame's row, images, nav and geometry."""

    config: str
    row: dict
    truth: object
    runs: Sequence[Run]
    views: Sequence[RecordView | None]
    frame: dict | None = None
    images: dict[str, str] = field(default_factory=dict)
    nav: tuple[str | None, str | None] = (None, None)
    enforced: Sequence[tuple | None] = ()
    geometry: dict | None = None

    @property
    def kind(self) -> str:
        return self.truth.record_type if self.config == "stage1" else self.truth.question_type


def _cam_html(images: dict) -> str:
    if "cam" not in images:
        return ""
    return (
        f'<figure class="cam"><img src="{_e(images["cam"])}" alt="CAM_FRONT" loading="lazy"><figcaption class="legend">'
        "CAM_FRONT</figcaption></figure>"
    )


def _sequence_html(page: RecordPage) -> str:
    """A temporal record's K bird's-eye views side by side, oldest first, each captioned with its
    time (all drawn in the ego frame of t), then CAM_FRONT of t."""
    sequence = page.images.get("sequence") or ()
    figures = "".join(
        f'<figure class="seq"><img src="{_e(link)}" alt="BEV at {_e(label)}" width="896" height="896" '
        f'style="width:100%;height:auto"><figcaption class="legend">BEV at {_e(label)}</figcaption></figure>'
        for label, link in sequence
    )
    n = max(1, len(sequence))
    row = (
        f'<div class="sequence" style="display:grid;gap:.5rem;grid-template-columns:repeat({n}, minmax(0, 1fr))">'
        f"{figures}</div>"
        '<p class="legend">the images are drawn in the ego frame of t: static structure stays put, '
        "moving objects move from image to image</p>"
        if sequence
        else ""
    )
    return f'<section class="media temporal"><div>{row}</div>{_cam_html(page.images)}</section>'


def _media_html(page: RecordPage) -> str:
    """The BEV with the truth overlay toggle and its legend, and CAM_FRONT (or the temporal sequence)."""
    if page.config == TEMPORAL_CONFIG:
        return _sequence_html(page)
    truth, images, geometry = page.truth, page.images, page.geometry
    query = ZONES if (page.config == "stage1" and page.kind == "scan") else truth.query_zones
    predicted = [
        (run.name, view.reading.zones)
        for run, view in zip(page.runs, page.views, strict=True)
        if view and view.reading.zones
    ]
    overlay = overlay_svg(truth.zones, query, predicted, geometry)
    legend = f'<div class="legend">overlay: <span style="background:{TRUTH_COLOUR}"></span>truth nearest object per zone'
    for k, (name, _) in enumerate(predicted):
        colour = RUN_COLOURS[k % len(RUN_COLOURS)]
        legend += f'<span style="background:{colour}"></span>{_e(name)} read (dashed)'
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
    return f'<section class="media">{bev}{_cam_html(images)}</section>'


def record_page(page: RecordPage) -> str:
    """One record's page (pure): media with the overlay, inputs, truth, and each run side by side."""
    config, row, runs, nav, enforced = page.config, page.row, page.runs, page.nav, page.enforced
    rid = row["id"]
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
            run, rid, view, RUN_COLOURS[k % len(RUN_COLOURS)], enforced[k] if k < len(enforced) else None
        )
        for k, (run, view) in enumerate(zip(runs, page.views, strict=True))
    )
    named = getattr(page.truth, "object_id", None)
    return (
        _head(f"{rid} - moral-bench viewer", None, _RECORD_STYLE)
        + f'<body><nav><a href="../index.html">index</a>{prev_link}{next_link}</nav>'
        + f'<h1 data-id="{_e(rid)}">{_e(rid)}</h1><p class="meta">{_e(config)} &middot; {_e(page.kind)} &middot; frame '
        + f"{_e(row.get('frame_id', ''))}</p>"
        + f"{_media_html(page)}{inputs}"
        + f"<h2>Truth</h2>{_truth_html(config, page.truth)}"
        + f'<h2>Runs</h2><section class="runs" style="grid-template-columns: repeat({n}, minmax(0, 1fr))">{articles}</section>'
        + _frame_html(page.frame, named)
        + f'<footer class="meta">moral-bench {_e(__version__)} viewer</footer></body></html>\n'
    )


def index_page(configs: dict[str, dict], title: str) -> str:
    """The index (pure): the records of every config as JSON data, rendered and filtered by one
    inline script (allowed by its hash); every string reaches the page as text."""
    # physics QA first, as the paper
    order = [c for c in ("stage2", "stage1", TEMPORAL_CONFIG) if c in configs]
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
        _head(title, INDEX_SCRIPT, _INDEX_STYLE)
        + f'<body><h1>{_e(title)}</h1><p class="lead">{_e(lead)}</p><ul class="meta">{runs}</ul>'
        + '<div id="warnbox" class="warn" hidden>Re-derived values differ from the results file (scored by '
        + 'another scorer version?):<ul id="warnings"></ul></div>'
        + f'<div class="controls">{controls}</div><p><span id="count" data-n="0"></span></p>'
        + '<div style="overflow-x:auto"><table id="records"><thead><tr id="head"></tr></thead><tbody id="rows">'
        + '</tbody></table></div><p><button type="button" id="more" hidden>show more</button></p>'
        + f'<script type="application/json" id="viewer-data">{json_script(data)}</script>'
        + f"<script>{INDEX_SCRIPT}</script></body></html>\n"
    )
