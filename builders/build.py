"""`build_dataset`: a nuScenes-format dataroot becomes the versioned dataset folder (SPEC 5, 8).

Passes over the keyframes (each in worker processes when workers > 1, chunks of 8 frames;
every worker opens the Source once):

1. score (only when K < keyframes): extract -> drawn_wedges -> quality score; keep the top K.
2. process: extract -> drawn_wedges -> render_bev -> encode_png -> zone_truth -> detections
   -> stage-1 records -> stage-2 questions. Each frame's heavy results (BEV PNG, camera JPEG
   bytes, rows, questions) go to one temporary spill file, so memory stays flat in the
   number of frames; only question keys (id, type, truth action) come back for stratification.
3. answer: stage-2 questions are chosen per split (main process: `stage2.stratify` in train,
   `stage2.balance` with n per question type in validation and test), then the teacher
   answers each chunk's kept questions in one call, the 11 rejection criteria check every
   answer, accepted ones become rows in the spill file.
4. write (main process): frames, stage-1 and stage-2 rows stream into parquet shards.

Determinism: every output is ordered by stable keys (split, scene, keyframe index, record
order), workers only change who computes a frame, and no file holds a timestamp or a path of
this machine, so reruns and any --workers give byte-identical folders. The folder appears
atomically: it is built in a hidden sibling directory and renamed when complete.
"""

from __future__ import annotations

import functools
import hashlib
import multiprocessing
import os
import pickle
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from tqdm import tqdm

from moral_bench import __version__, detections, render, spec, truth
from moral_bench.builders import card, extract, folder, select, stage1, stage2
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.builders.verify import file_entries
from moral_bench.errors import BadInput, DatasetError
from moral_bench.records import Frame

MANIFEST_SCHEMA = "moral-bench/manifest/v1"
SYNTH_VERSION = "v1.0-synth"
CHUNK_FRAMES = 8  # keyframes per worker task; the teacher answers one task's questions in one call
_SECRET_OPTION_WORDS = ("key", "token", "secret", "password")


@dataclass(frozen=True)
class BuildReport:
    """What a build wrote. `rows[config][split]`, `frames[split]` count what is in the folder."""

    out: Path
    dataset_version: str
    candidates: int
    frames: dict[str, int]
    rows: dict[str, dict[str, int]]
    rejected: int
    rejections: dict[str, int]
    files: int
    elapsed_s: float
    manifest_sha256: str

    def summary(self) -> str:
        per = ", ".join(f"{c} {sum(self.rows[c].values())}" for c in folder.CONFIGS)
        return (
            f"built {self.out} (dataset {self.dataset_version}): {sum(self.frames.values())} of "
            f"{self.candidates} keyframes ({', '.join(f'{s} {n}' for s, n in self.frames.items())}); "
            f"rows: {per}; {self.rejected} teacher outputs rejected; {self.files} files; "
            f"{self.elapsed_s:.1f} s"
        )


# --- per-frame work (runs in worker processes) --------------------------------------------------


@dataclass(frozen=True)
class FrameResult:
    """The small part of a processed frame that goes back to the main process."""

    sample_token: str
    scene: str
    k: int
    bev_sha256: str
    spill: str  # path of the spilled heavy part
    # QuestionKeys of the frame's stage-2 questions, in stage2_questions order
    questions: list = field(default_factory=list)

    @property
    def frame_id(self) -> str:
        return select.frame_id(self.scene, self.k)


@dataclass(frozen=True)
class AnswerTask:
    """Answer the kept questions of one frame: their ids, in stage2_questions order."""

    spill: str
    kept: tuple[str, ...]


def _read_cameras(frame: Frame) -> dict[str, bytes]:
    cams = {}
    for channel in spec.CAMERA_CHANNELS:
        path = frame.cameras.get(channel)
        if path is None:
            raise DatasetError(
                f"sample {frame.sample_token}: no {channel} image in the dataroot; every keyframe needs all six cameras"
            )
        try:
            cams[channel] = Path(path).read_bytes()
        except OSError as exc:
            raise DatasetError(
                f"sample {frame.sample_token}: cannot read {channel} image {path} ({exc})"
            ) from exc
    return cams


class QuestionKey(NamedTuple):
    """What stratification and the rejection report read of a stage-2 question (see the
    `stage2.stratify` docstring): ~250 bytes instead of the ~17 kB of a full Question. The main
    process holds the keys of every question of a split; full questions stay in the spill files,
    so memory stays flat in the number of frames."""

    id: str
    sample_token: str
    question_type: str
    truth_action: str | None


def question_key(question: stage2.Question) -> QuestionKey:
    return QuestionKey(question.id, question.sample_token, question.question_type, question.truth_action)


def _load(path: str) -> dict:
    with open(path, "rb") as fh:
        return pickle.load(fh)


def _dump(path: str | Path, obj: dict) -> None:
    # Write then rename: a worker killed mid-write (the ray engine retries its chunk) never
    # leaves a truncated spill file behind.
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


class _Worker:
    """Per-process state: the opened Source, the teacher and the build's fixed inputs."""

    def __init__(self, source, teacher, seed: int, spill_dir: str, splits: Mapping[str, str]):
        self.source = source
        self.teacher = teacher
        self.seed = seed
        self.spill_dir = Path(spill_dir)
        self.splits = splits

    def score(self, tokens: Sequence[str]) -> list[select.Candidate]:
        """Pass 1: the quality score of each keyframe (no rendering)."""
        out = []
        for frame in self.source.frames(tokens=list(tokens)):
            scene, k = self.source.frame_index(frame.sample_token)
            n_wedges = sum(d.drawn for d in frame.radar)  # the wedges the renderer would draw
            out.append(select.Candidate(frame.sample_token, scene, k, select.quality_score(frame, n_wedges)))
        return out

    def process(self, tokens: Sequence[str]) -> list[FrameResult]:
        """Pass 2: the full per-frame pipeline; heavy results spilled, small ones returned."""
        return [self._process_frame(frame) for frame in self.source.frames(tokens=list(tokens))]

    def _process_frame(self, frame: Frame) -> FrameResult:
        scene, k = self.source.frame_index(frame.sample_token)
        fid = select.frame_id(scene, k)
        wedges = render.drawn_wedges(frame)
        png = render.encode_png(render.render_bev(frame, wedges))
        zones = truth.zone_truth(frame, wedges)
        dets = detections.detections(frame, wedges)
        questions = stage2.stage2_questions(frame, fid, zones, dets, self.seed)
        spill = self.spill_dir / f"{fid}.pkl"
        _dump(
            spill,
            {
                "bev": png,
                "cameras": _read_cameras(frame),
                "frames_row": folder.frames_row(frame, fid, self.splits[scene], zones, dets),
                "stage1": stage1.stage1_records(frame, fid, zones, self.seed),
                "questions": questions,
            },
        )
        return FrameResult(
            sample_token=frame.sample_token,
            scene=scene,
            k=k,
            bev_sha256=hashlib.sha256(png).hexdigest(),
            spill=str(spill),
            questions=[question_key(q) for q in questions],
        )

    def answer(self, tasks: Sequence[AnswerTask]) -> list[list[list[str]]]:
        """Pass 3: the teacher answers the kept questions of some frames in one call; each answer
        is checked by the rejection criteria and accepted ones become stage2 rows (spilled).
        Returns, per task, the failed criteria of each kept question (in `kept` order)."""
        heavy = {t.spill: _load(t.spill) for t in tasks}
        pending = []  # (task, question)
        for t in tasks:
            by_id = {q.id: q for q in heavy[t.spill]["questions"]}
            pending.extend((t, by_id[qid]) for qid in t.kept)
        images = {
            q.id: {"bev": heavy[t.spill]["bev"], "cam_front": heavy[t.spill]["cameras"]["CAM_FRONT"]}
            for t, q in pending
        }
        outputs = self.teacher.generate([q for _, q in pending], lambda q: images[q.id]) if pending else []
        if len(outputs) != len(pending):
            raise RuntimeError(
                f"teacher {self.teacher.name} returned {len(outputs)} outputs for {len(pending)} questions"
            )
        failures: dict[str, list[list[str]]] = {t.spill: [] for t in tasks}
        rows: dict[str, list[dict]] = {t.spill: [] for t in tasks}
        for (t, q), output in zip(pending, outputs, strict=True):
            failed = rejection.check(q, output)
            failures[t.spill].append(failed)
            if not failed:
                rows[t.spill].append(stage2.to_row(q, output))
        for t in tasks:
            # "questions" stays: a retried chunk (ray engine) reads the spill file again.
            heavy[t.spill]["stage2"] = rows[t.spill]
            _dump(t.spill, heavy[t.spill])
        return [failures[t.spill] for t in tasks]


_START_METHOD = "fork" if sys.platform == "linux" else "spawn"
_WORKER: _Worker | None = None
_INIT_ERROR: Exception | None = None


def _init_worker(
    dataroot: str,
    version: str,
    teacher: str,
    options: Mapping[str, object],
    seed: int,
    spill_dir: str,
    splits: Mapping[str, str],
) -> None:
    global _WORKER, _INIT_ERROR
    # A failing Pool initializer makes the pool respawn workers forever; keep the error and
    # raise it from the first task instead, so it reaches the main process.
    try:
        source = extract.open_source(dataroot, version)
        _WORKER = _Worker(source, get_teacher(teacher, **options), seed, spill_dir, splits)
    except Exception as exc:
        _INIT_ERROR = exc


def _call(method: str, chunk: Sequence):
    if _INIT_ERROR is not None:
        raise _INIT_ERROR
    return getattr(_WORKER, method)(chunk)


def _chunks(items: Sequence) -> list[list]:
    return [list(items[i : i + CHUNK_FRAMES]) for i in range(0, len(items), CHUNK_FRAMES)]


class _Runner:
    """Runs `_Worker` methods over chunks of frames, in this process or in a spawn pool.

    The pool (when workers > 1) starts once and serves every pass; results come back in
    chunk order, so the output never depends on which process computed what.
    """

    def __init__(self, workers: int, init: tuple, local: _Worker | None, progress: bool):
        self.progress = progress
        self.local = local
        self.pool = None
        if workers > 1:
            # fork on Linux: workers inherit the imported devkit (about 3 s of imports per
            # spawned interpreter, most of a small build) and share its pages copy-on-write;
            # spawn elsewhere, where fork is unsafe. Either way each worker opens the Source
            # once. An executor, not multiprocessing.Pool: a worker that dies (e.g. out of
            # memory) fails the build with BrokenProcessPool instead of being respawned forever.
            self.pool = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context(_START_METHOD),
                initializer=_init_worker,
                initargs=init,
            )

    def map(self, method: str, items: Sequence, desc: str) -> list:
        chunks = _chunks(items)
        results = []
        with tqdm(total=len(items), desc=desc, unit="frame", disable=not self.progress) as bar:
            if self.pool is None:
                stream = (getattr(self.local, method)(c) for c in chunks)
            else:
                stream = self.pool.map(functools.partial(_call, method), chunks)
            for chunk, out in zip(chunks, stream, strict=True):
                results.extend(out)
                bar.update(len(chunk))
        return results

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


# --- orchestration ------------------------------------------------------------------------------


def _public_options(options: Mapping[str, object]) -> dict:
    """Teacher options that shape the output: credentials and display options are left out."""
    return {
        k: v
        for k, v in sorted(options.items())
        if k != "progress" and not any(word in k.lower() for word in _SECRET_OPTION_WORDS)
    }


ENGINES = ("local", "ray")


def _check_engine(engine: str, ray_address: str | None) -> None:
    if engine not in ENGINES:
        raise BadInput(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "ray":
        from moral_bench.builders.engine_ray import require_ray

        require_ray()  # MissingExtra naming the `ray` extra, before any heavy work
    elif ray_address is not None:
        raise BadInput("--ray-address applies only to --engine ray")


def _make_runner(engine: str, ray_address, workers: int, init: tuple, local, progress: bool):
    """The seam between the build and its engine: both runners offer map(method, items, desc)."""
    if engine == "ray":
        from moral_bench.builders.engine_ray import RayRunner

        return RayRunner(workers, init, progress, address=ray_address)
    return _Runner(workers, init, local, progress)


def _prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not overwrite:
        raise BadInput(f"{out} already exists; choose another --out or pass --overwrite to replace it")
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out} exists and is not a folder; remove it or choose another --out")
    out.parent.mkdir(parents=True, exist_ok=True)


def build_dataset(
    dataroot: str | Path,
    version: str,
    out: str | Path,
    frames: int = spec.DEFAULT_FRAMES,
    workers: int = 1,
    teacher: str = "template",
    teacher_options: Mapping[str, object] | None = None,
    dataset_version: str = spec.DATASET_VERSION,
    seed: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    eval_per_type: int | None = None,
    engine: str = "local",
    ray_address: str | None = None,
) -> BuildReport:
    """Build the dataset folder `out` from the nuScenes-format dataroot `dataroot`/`version`.

    frames: K, the number of keyframes kept by quality score (all when the source has fewer).
    workers: processes for the per-frame work (1 = in this process); the output does not
    depend on it. teacher / teacher_options: `builders.teachers.get_teacher(teacher, **options)`.
    dataset_version: semver recorded in the manifest and card (published as tag v<version>).
    eval_per_type: stage-2 records per question type in validation and test (SPEC section 7,
    v1.1); None = min(288, frames of the split). A type that cannot reach it keeps what exists.
    engine: "local" (this process or a process pool) or "ray" (Ray Data, builders/engine_ray.py,
    `workers` actors; ray_address None/"local" starts a private instance, else the cluster to join);
    the output does not depend on it.
    Raises BadInput for bad options or an existing `out` without `overwrite`, DatasetError for
    a bad dataroot. Returns a BuildReport.
    """
    started = time.perf_counter()
    folder.validate_semver(dataset_version)
    eval_set = stage2.EvalSetConfig(eval_per_type)
    if not isinstance(frames, int) or frames < 1:
        raise BadInput(f"--frames must be a positive number of keyframes, got {frames!r}")
    if not isinstance(workers, int) or workers < 1:
        raise BadInput(f"--workers must be a positive number of processes, got {workers!r}")
    _check_engine(engine, ray_address)
    out = Path(out).absolute()
    _prepare_out(out, overwrite)
    options = dict(teacher_options or {})
    if teacher == "template":
        options.setdefault("seed", seed)  # the build's seed also picks the template's phrasings
    elif teacher == "openai":
        options.setdefault("progress", False)  # one bar per worker would garble the build's own bar
    the_teacher = get_teacher(teacher, **options)  # fail on a bad teacher before any heavy work

    dataroot = str(Path(dataroot).absolute())
    source = extract.open_source(dataroot, version)
    tokens = list(source.sample_tokens())
    if not tokens:
        raise DatasetError(f"{dataroot}/{version}: the source has no keyframes")
    scene_splits = select.assign_splits({s: source.scene_split(s) for s in source.scenes()})
    if workers > 1 or engine == "ray":
        # The workers open their own Source; the devkit tables grow with the dataroot (GBs for
        # trainval), so the main process does not keep a copy it will not read.
        source = None

    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    spill_dir = Path(tempfile.mkdtemp(prefix=f".{out.name}.spill-", dir=out.parent))
    runner = None
    try:
        init = (dataroot, version, teacher, options, seed, str(spill_dir), scene_splits)
        local = _Worker(source, the_teacher, seed, str(spill_dir), scene_splits) if source is not None else None
        runner = _make_runner(engine, ray_address, workers, init, local, progress)
        if frames < len(tokens):
            scored = runner.map("score", tokens, "score keyframes")
            chosen = {c.sample_token for c in select.select_top(scored, frames)}
            selected = [t for t in tokens if t in chosen]
        else:
            selected = tokens
        results = runner.map("process", selected, "build keyframes")
        by_split = _by_split(results, scene_splits)
        report = rejection.RejectionReport()
        tasks, keys, task_splits, chosen = [], [], [], {}
        for split, split_frames in by_split.items():
            chosen[split] = _choose_questions(split, split_frames, eval_set, seed)
            kept = {q.id for q in chosen[split]}
            for r in split_frames:
                questions = [q for q in r.questions if q.id in kept]
                tasks.append(AnswerTask(r.spill, tuple(q.id for q in questions)))
                keys.append(questions)
                task_splits.append(split)
        failures = runner.map("answer", tasks, f"teacher {teacher}")
        accepted: dict[str, list[QuestionKey]] = {s: [] for s in by_split}
        for split, questions, failed in zip(task_splits, keys, failures, strict=True):
            for q, f in zip(questions, failed, strict=True):
                report.add(q, f)
                if not f:
                    accepted[split].append(q)
        eval_summaries = {
            s: stage2.eval_summary(accepted[s], eval_set.n(len(by_split[s])), len(by_split[s]), chosen[s])
            for s in stage2.EVAL_SPLITS
            if by_split[s]
        }
        runner.close()
        runner = None
        stats = _write_folder(staging, by_split, progress)
        fields = _finish(
            staging,
            stats,
            report,
            scene_splits,
            out=out,
            version=version,
            frames=frames,
            candidates=len(tokens),
            teacher=teacher,
            options=options,
            dataset_version=dataset_version,
            seed=seed,
            eval_per_type=eval_per_type,
            eval_summaries=eval_summaries,
        )
        _publish_atomically(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        if runner is not None:
            runner.close()
        shutil.rmtree(spill_dir, ignore_errors=True)
    return BuildReport(**fields, elapsed_s=time.perf_counter() - started)


def _choose_questions(
    split: str, split_frames: Sequence[FrameResult], eval_set: stage2.EvalSetConfig, seed: int
) -> list[QuestionKey]:
    """The stage-2 questions of one split sent to the teacher (SPEC section 7): `train` keeps
    several per frame, Q5/Q8 stratified by action; validation and test keep n per question type."""
    questions = [q for r in split_frames for q in r.questions]
    if split in stage2.EVAL_SPLITS:
        return stage2.balance(questions, eval_set.n(len(split_frames)), seed)
    return stage2.stratify(questions, seed)


def _by_split(
    results: Sequence[FrameResult], scene_splits: Mapping[str, str]
) -> dict[str, list[FrameResult]]:
    """Frames per split (SPLITS order), each in (scene, keyframe index) order."""
    by_split: dict[str, list[FrameResult]] = {s: [] for s in select.SPLITS}
    for r in results:
        by_split[scene_splits[r.scene]].append(r)
    for split_frames in by_split.values():
        split_frames.sort(key=lambda r: (r.scene, r.k))
    return by_split


@dataclass
class _Stats:
    rows: dict[str, dict[str, int]]
    num_bytes: dict[str, dict[str, int]]
    frames: dict[str, list[FrameResult]]


def _write_folder(root: Path, by_split: Mapping[str, list[FrameResult]], progress: bool) -> _Stats:
    """Stream every row into parquet shards, split by split, frame by frame (spills deleted)."""
    rows = {c: {} for c in folder.CONFIGS}
    num_bytes = {c: {} for c in folder.CONFIGS}
    total = sum(len(v) for v in by_split.values())
    with tqdm(total=total, desc="write shards", unit="frame", disable=not progress) as bar:
        for split, split_frames in by_split.items():
            writers = {c: folder.ShardWriter(root, c, split) for c in folder.CONFIGS}
            for r in split_frames:
                heavy = _load(r.spill)
                os.unlink(r.spill)
                bev = folder.image_cell(heavy["bev"])
                frame_row = dict(heavy["frames_row"], bev=bev)
                for channel in spec.CAMERA_CHANNELS:
                    frame_row[channel] = folder.image_cell(heavy["cameras"][channel])
                writers["frames"].write(frame_row)
                for row in heavy["stage1"]:
                    writers["stage1"].write(dict(row, bev=bev))
                cam_front = folder.image_cell(heavy["cameras"]["CAM_FRONT"])
                for row in heavy["stage2"]:
                    writers["stage2"].write(dict(row, bev=bev, cam_front=cam_front))
                bar.update(1)
            for config, writer in writers.items():
                writer.close()
                if writer.rows:
                    rows[config][split] = writer.rows
                    num_bytes[config][split] = writer.arrow_bytes
    return _Stats(rows=rows, num_bytes=num_bytes, frames=dict(by_split))


def _finish(
    root: Path,
    stats: _Stats,
    report,
    scene_splits: Mapping[str, str],
    *,
    out: Path,
    version: str,
    frames: int,
    candidates: int,
    teacher: str,
    options: Mapping[str, object],
    dataset_version: str,
    seed: int,
    eval_per_type: int | None,
    eval_summaries: Mapping[str, stage2.EvalSplitSummary],
) -> dict:
    """Write rejection_report.json, README.md and manifest.json; returns BuildReport fields."""
    rejections = report.as_dict()
    folder.write_json(root / folder.REJECTION_REPORT, rejections)
    versions = {
        "package": __version__,
        "spec": spec.SPEC_VERSION,
        "renderer": spec.RENDERER_VERSION,
        "png_encoder": render.PNG_ENCODER_LABEL,  # the BEV PNG bytes depend on it
        "schema": spec.SCHEMA_VERSION,
        "rubric": spec.RUBRIC_VERSION,
    }
    source_kind = "synth" if version == SYNTH_VERSION else "nuscenes"
    download_size = {
        c: sum((root / p).stat().st_size for p in (root / c).glob("*.parquet")) for c in folder.CONFIGS
    }
    frames_per_split = {s: len(fs) for s, fs in stats.frames.items()}
    scenes_per_split = {s: sum(v == s for v in scene_splits.values()) for s in select.SPLITS}
    rejected = int(rejections["rejected"])
    facts = card.CardFacts(
        dataset_version=dataset_version,
        package_version=__version__,
        source=source_kind,
        source_version=version,
        seed=seed,
        teacher=teacher,
        teacher_options=_public_options(options),
        frames_requested=frames,
        candidates=candidates,
        frames=frames_per_split,
        scenes=scenes_per_split,
        rows=stats.rows,
        num_bytes=stats.num_bytes,
        download_size=download_size,
        rejected=rejected,
        versions=versions,
        eval_per_type=eval_per_type,
        eval_set=dict(eval_summaries),
    )
    (root / folder.CARD).write_text(card.render_card(facts), encoding="utf-8")
    ordered = [r for s in select.SPLITS for r in stats.frames[s]]
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "dataset_version": dataset_version,
        "package_version": __version__,
        "source": source_kind,
        "source_version": version,
        "spec_version": spec.SPEC_VERSION,
        "renderer_version": spec.RENDERER_VERSION,
        "png_encoder": dict(render.PNG_ENCODER),  # the BEV PNG bytes depend on it
        "schema_version": spec.SCHEMA_VERSION,
        "rubric_version": spec.RUBRIC_VERSION,
        "seed": seed,
        "teacher": {"name": teacher, "options": _public_options(options)},
        "frames_requested": frames,
        "candidates": candidates,
        "configs": list(folder.CONFIGS),
        "default_config": folder.DEFAULT_CONFIG,
        "splits": {s: [r.sample_token for r in stats.frames[s]] for s in select.SPLITS},
        "frame_ids": {s: [r.frame_id for r in stats.frames[s]] for s in select.SPLITS},
        "scenes": dict(scene_splits),
        "rows": {c: {s: stats.rows[c].get(s, 0) for s in select.SPLITS} for c in folder.CONFIGS},
        # the option (null = min(288, frames of the split)) and, per evaluation split, the n
        # aimed at and what was built (records per type, frames spanned, Q5/Q8 action mix)
        "eval_per_type": {
            "requested": eval_per_type,
            **{s: summary.as_dict() for s, summary in eval_summaries.items()},
        },
        "rejections": {"rejected": rejected, "file": folder.REJECTION_REPORT},
        "bev_sha256": {r.frame_id: r.bev_sha256 for r in ordered},
        "files": file_entries(root),
    }
    folder.write_json(root / folder.MANIFEST, manifest)
    manifest_sha = hashlib.sha256((root / folder.MANIFEST).read_bytes()).hexdigest()
    return {
        "out": out,
        "dataset_version": dataset_version,
        "candidates": candidates,
        "frames": frames_per_split,
        "rows": manifest["rows"],
        "rejected": rejected,
        "rejections": dict(rejections["criteria"]),
        "files": len(manifest["files"]) + 1,
        "manifest_sha256": manifest_sha,
    }


def _publish_atomically(staging: Path, out: Path) -> None:
    """Move the finished folder into place; an existing `out` (overwrite) is replaced whole."""
    if out.exists():
        trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, trash / out.name)
        os.replace(staging, out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(staging, out)
    # mkdtemp creates 0700 folders; a dataset folder is meant to be shared like any other.
    os.chmod(out, 0o755)
