"""Writing the site: `build_viewer` loads the runs, reads every output, re-derives the metrics,
then writes one page per record, the images once per frame and the index."""

from __future__ import annotations

import hashlib
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.baselines.conditions import offset_label
from moral_bench.dataset import SCORED_CONFIGS, DatasetFolder, open_dataset
from moral_bench.degeneration import RULES
from moral_bench.errors import BadInput
from moral_bench.leaderboard.viewer.load import (
    Run,
    camera_bytes,
    check_runs,
    image_bytes,
    load_geometry,
    load_run,
)
from moral_bench.leaderboard.viewer.read import RecordView, check_counts, enforced_scores, record_view
from moral_bench.leaderboard.viewer.site import RecordPage, index_page, record_page
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.spec import ACTIONS, TEMPORAL_CONFIG, TEMPORAL_QUESTION_TYPES

_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,120}$")
_RECORD_COLUMNS = ("id", "frame_id", "telemetry", "prompt", "target")
_ROW_COLUMNS = {
    "stage1": _RECORD_COLUMNS,
    "stage2": (*_RECORD_COLUMNS, "question"),
    # a temporal record's sequence is in its own column only
    TEMPORAL_CONFIG: (*_RECORD_COLUMNS, "question", "image_offsets_s", "bev_sequence"),
}
_KINDS = {"stage1": s1.RECORD_TYPES, "stage2": s2.QUESTION_TYPES, TEMPORAL_CONFIG: TEMPORAL_QUESTION_TYPES}
_FRAME_COLUMNS = ("frame_id", "bev", "CAM_FRONT", "detections", "physics")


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


def _safe_name(text: str) -> str:
    """A file name for an id or frame id: itself when plain, else a hash (never a path)."""
    if _SAFE_NAME.match(text) and text not in (".", ".."):
        return text
    return "h" + hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


@dataclass
class _Site:
    """The folder being written, with what every config's pages share (frames by id, image links)."""

    dataset: DatasetFolder
    split: str
    out: Path
    frames: dict[str, dict]
    geometry: dict[str, dict]
    written: dict[str, dict[str, str]] = field(default_factory=dict)
    sequences: dict[str, dict] = field(default_factory=dict)

    def _image(self, name: str, data: bytes) -> str:
        """Write img/<name>: its link from a record page."""
        (self.out / "img" / name).write_bytes(data)
        return f"../img/{name}"

    def _camera(self, frame_id: str, row: dict) -> dict[str, str]:
        """{"cam": link} of the frame's CAM_FRONT written at viewer size (from the frames config, else
        the record's column); {} without one."""
        frame = self.frames.get(frame_id) or {}
        cam = image_bytes(frame.get("CAM_FRONT")) or image_bytes(row.get("cam_front"))
        if not cam:
            return {}
        data, ext = camera_bytes(cam)
        return {"cam": self._image(f"{_safe_name(frame_id)}.{ext}", data)}

    def images_of(self, frame_id: str, row_images: dict) -> dict[str, str]:
        """The frame's image links, its images written on first sight."""
        if frame_id not in self.written:
            frame = self.frames.get(frame_id) or {}
            bev = image_bytes(frame.get("bev")) or image_bytes(row_images.get("bev"))
            links = {"bev": self._image(f"{_safe_name(frame_id)}.png", bev)} if bev else {}
            self.written[frame_id] = links | self._camera(frame_id, row_images)
        return self.written[frame_id]

    def sequence_of(self, frame_id: str, row: dict) -> dict:
        """A temporal record's image links: its K bird's-eye views (`img/<frame>.seq<i>.png`, oldest
        first, each with its time, from the record's own column: the frames config holds keyframe t
        only) and CAM_FRONT of t, written on first sight of the keyframe (its records share them)."""
        if frame_id not in self.sequences:
            base = _safe_name(frame_id)
            times = [offset_label(o) for o in row.get("image_offsets_s") or ()]
            sequence = [
                (times[i] if i < len(times) else f"image {i + 1}", self._image(f"{base}.seq{i}.png", data))
                for i, data in enumerate(map(image_bytes, row.get("bev_sequence") or ()))
                if data
            ]
            # CAM_FRONT of t: the stage-2 link when written, else its own
            known = self.written.get(frame_id)
            cam = (
                self._camera(frame_id, row)
                if known is None
                else {k: v for k, v in known.items() if k == "cam"}
            )
            self.sequences[frame_id] = {"sequence": sequence} | cam
        return self.sequences[frame_id]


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
    """Write the viewer site for results files of one dataset split (see the package docstring);
    `predictions[i]` / `verdicts[i]` belong to `results[i]`, `source` = (dataroot, version) adds the
    overlay's footprints and wedges. BadInput when the files do not belong together."""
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
    split = check_runs(runs, dataset)
    out = Path(out)
    (out / "r").mkdir(parents=True, exist_ok=True)
    (out / "img").mkdir(exist_ok=True)
    has_frames = split in dataset.splits("frames")
    frame_rows = dataset.rows("frames", split, _FRAME_COLUMNS, batch_size=64) if has_frames else ()
    frames = {row["frame_id"]: row for row in frame_rows}
    geometry: dict[str, dict] = {}
    if source is not None:
        tokens: dict[str, str] = {}
        for config in sorted({r.config for r in runs}):
            col = dataset.columns(config, split, ["frame_id", "sample_token"])
            tokens.update(zip(col["frame_id"], col["sample_token"], strict=True))
        geometry = load_geometry(source[0], source[1], tokens)
    site = _Site(dataset, split, out, frames, geometry)
    configs: dict[str, dict] = {}
    for config in SCORED_CONFIGS:
        config_runs = [r for r in runs if r.config == config]
        if config_runs:
            configs[config] = _write_config(site, config, config_runs)
    mismatches = {r["name"]: r["mismatches"] for section in configs.values() for r in section["runs"]}
    pages = sum(len(section["records"]) for section in configs.values())
    index = out / "index.html"
    index.write_text(index_page(configs, title), encoding="utf-8")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    frames_shown = len(set(site.written) | set(site.sequences))
    return ViewerSite(out, index, pages, frames_shown, size, time.perf_counter() - started, mismatches)


def _write_config(site: _Site, config: str, runs: Sequence[Run]) -> dict:
    """Write the record pages of one config; its part of the index's data."""
    truths = {t.id: t for t in site.dataset.truth_records(config, site.split)}
    shown = [rid for rid in truths if any(rid in r.outputs for r in runs)]
    unknown = [rid for r in runs for rid in r.outputs if rid not in truths]
    if unknown:
        raise BadInput(
            f"predictions hold ids that are not records of {config}/{site.split}, e.g. {unknown[0]!r}"
        )
    views = {
        r.name: {rid: record_view(config, truths[rid], *r.outputs[rid]) for rid in shown if rid in r.outputs}
        for r in runs
    }
    mismatches = {r.name: check_counts(r, views[r.name], truths) for r in runs}
    judged = {r.name: enforced_scores(r, views[r.name]) for r in runs}
    names = {rid: _safe_name(rid) for rid in shown}
    order = {rid: k for k, rid in enumerate(shown)}
    image_columns = {"stage1": ("bev",), "stage2": ("bev", "cam_front")}.get(config, ("cam_front",))
    # Images come from the frames config, once per frame; from the records' own columns
    # only in a folder without one (a hand-written test folder).
    columns = _ROW_COLUMNS[config] + (() if site.frames else image_columns)
    records = []
    for row in site.dataset.rows(config, site.split, columns, batch_size=256):
        rid = row["id"]
        if rid not in order:
            continue
        frame_id = row.get("frame_id") or ""
        k = order[rid]
        page = RecordPage(
            config,
            row,
            truths[rid],
            runs,
            [views[r.name].get(rid) for r in runs],
            site.frames.get(frame_id),
            site.sequence_of(frame_id, row) if config == TEMPORAL_CONFIG else site.images_of(frame_id, row),
            (
                f"{names[shown[k - 1]]}.html" if k > 0 else None,
                f"{names[shown[k + 1]]}.html" if k + 1 < len(shown) else None,
            ),
            [judged[r.name].get(rid) for r in runs],
            site.geometry.get(frame_id),
        )
        (site.out / "r" / f"{names[rid]}.html").write_text(record_page(page), encoding="utf-8")
        entries = [
            _index_entry(config, v, r.verdicts.get(rid), e) if v is not None else None
            for r, v, e in zip(runs, page.views, page.enforced, strict=True)
        ]
        records.append((k, [rid, page.kind, frame_id, f"r/{names[rid]}.html", entries]))
    records.sort(key=lambda item: item[0])
    return {
        "runs": [{"name": r.name, "results": str(r.path), "mismatches": mismatches[r.name]} for r in runs],
        "types": [t for t in _KINDS[config] if any(rec[1] == t for _, rec in records)],
        "rules": list(RULES) if config != "stage1" else ["empty"],
        "actions": list(ACTIONS) if config != "stage1" else [],
        "records": [rec for _, rec in records],
    }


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
    if config != "stage1" and facts.action_truth >= 0:
        entry["t"] = int(facts.action_truth)
        entry["x"] = int(facts.action_pred)
    return entry
