"""Loading what the viewer shows: runs (results, predictions SHA-256 checked, verdicts) of one
dataset split, the overlay's geometry from the source dataroot, and CAM_FRONT at viewer size."""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.dataset import SCORED_CONFIGS, DatasetFolder
from moral_bench.errors import BadInput
from moral_bench.predictions import ValidationReport, read_predictions
from moral_bench.results import file_sha256, read_results

VIEW_CAMERA_WIDTH_PX = 800
"""CAM_FRONT is shown at most this wide (nuScenes' 1600 px JPEGs would make a paper-sized site
exceed 300 MB); narrower images are copied byte for byte."""
VIEW_CAMERA_QUALITY = 85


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
    if config not in SCORED_CONFIGS:
        raise BadInput(
            f"{results_path}: dataset.config must be one of {', '.join(SCORED_CONFIGS)}, got {config!r}"
        )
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

        rows = {row["id"]: row for row in read_verdicts(verdicts, belonging_to=path)}  # these outputs only
    name = str(results["run"].get("name") or results_path.stem)
    return Run(name, results_path, results, config, outputs, rows)


def check_runs(runs: Sequence[Run], dataset: DatasetFolder) -> str:
    """The one dataset split of the runs; BadInput unless they are of one split, were scored on
    this dataset (its manifest SHA-256) and have distinct names."""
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


def frame_geometry(frame) -> dict:
    """The overlay's geometry of one Frame: every visible object's footprint (ego frame, m), id and
    image visibility, and every drawn wedge (pixel vertices, label) with the objects attributed to it."""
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
    """frame_id -> frame_geometry, re-extracted from the source dataroot (tokens: frame_id -> token)."""
    from moral_bench.builders.extract import open_source

    source = open_source(dataroot, version)
    frame_of = {token: frame_id for frame_id, token in tokens.items()}
    return {frame_of[f.sample_token]: frame_geometry(f) for f in source.frames(frame_of)}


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


def image_bytes(cell) -> bytes | None:
    return cell.get("bytes") if isinstance(cell, dict) else None
