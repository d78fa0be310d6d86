"""The build's per-frame work, shared by both engines (builders/build.py runs the passes).

`Worker` is one process's state and offers the per-frame passes over a chunk of keyframes. An
engine (`Runner`: `LocalRunner`, `engine_ray.RayRunner`) runs them in processes that all start
with `init_worker`, so a chunk is computed by the same code whichever engine runs it and the
folder's bytes do not depend on the engine. The heavy part of a frame goes to spill files; only
small keys, verdicts and the accepted stage-2 rows travel back to the main process.
"""

from __future__ import annotations

import ctypes
import functools
import gc
import hashlib
import itertools
import multiprocessing
import os
import pickle
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from tqdm import tqdm

from moral_bench import detections, endpoint, render, spec, truth
from moral_bench.builders import (
    extract,
    folder,
    select,
    source_checks,
    source_index,
    stage1,
    stage2,
    temporal_build,
    variants,
)
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.errors import DatasetError, TeacherError
from moral_bench.parallel import FORK
from moral_bench.records import Frame

CHUNK_FRAMES = 8  # keyframes per worker task; the teacher answers one task's questions in one call
IMAP_AHEAD = 4  # chunks per worker LocalRunner.imap computes ahead of its consumer
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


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
class BadFrame:
    """A keyframe dropped by --skip-bad-frames: the source file that failed its check and why."""

    sample_token: str
    scene: str
    k: int
    path: str
    problem: str

    def as_dict(self) -> dict:
        return {
            "sample_token": self.sample_token,
            "frame_id": select.frame_id(self.scene, self.k),
            "file": self.path,
            "problem": self.problem,
        }


@dataclass(frozen=True)
class AnswerTask:
    """Answer the kept questions of one frame: their ids, in stage2_questions order."""

    spill: str
    kept: tuple[str, ...]


def _read_cameras(frame: Frame) -> dict[str, bytes]:
    """The six camera JPEGs as stored, each decoded once first (source_checks.read_camera)."""
    cams = {}
    for channel in spec.CAMERA_CHANNELS:
        path = frame.cameras.get(channel)
        if path is None:
            raise DatasetError(
                f"sample {frame.sample_token}: no {channel} image in the dataroot; every keyframe needs all six cameras"
            )
        cams[channel] = source_checks.read_camera(path, frame.sample_token, channel)
    return cams


class QuestionKey(NamedTuple):
    """What stratification and the rejection report read of a stage-2 question: ~250 bytes instead
    of a full Question's ~17 kB, so the main process's memory stays flat in the number of frames."""

    id: str
    sample_token: str
    question_type: str
    truth_action: str | None


def question_key(question: stage2.Question) -> QuestionKey:
    return QuestionKey(question.id, question.sample_token, question.question_type, question.truth_action)


def load_spill(path: str) -> dict:
    with open(path, "rb") as fh:
        return pickle.load(fh)


def questions_spill(spill: str | Path) -> str:
    """The file beside a frame's spill with its stage-2 questions: pass 3 reads no more of a frame
    unless its teacher looks at the images."""
    return f"{spill}.questions"


def dump_spill(path: str | Path, obj: dict) -> None:
    # Write then rename: a worker killed mid-write (the ray engine retries its chunk), or a full
    # disk, never leaves a truncated spill file behind.
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass(frozen=True)
class WorkerInit:
    """The build's fixed inputs every worker starts from (sent once to each process or actor)."""

    dataroot: str
    version: str
    teacher: str
    options: Mapping[str, object]
    seed: int
    spill_dir: str
    splits: Mapping[str, str]
    skip_bad_frames: bool = False
    variant_names: Sequence[str] = ()
    temporal: bool = False  # build --temporal: the outcome of Q5 rows and the temporal pass
    index_dir: str | None = None  # the source index folder (builders/source_index.py); None = the devkit


class Worker:
    """Per-process state: the opened Source, the teacher and the build's fixed inputs."""

    def __init__(self, init: WorkerInit, source, teacher):
        self.variants = variants.parse_variants(tuple(init.variant_names))
        self.source = source
        self.teacher = teacher
        self.seed = init.seed
        self.spill_dir = Path(init.spill_dir)
        self.splits = init.splits
        self.skip_bad_frames = init.skip_bad_frames
        # build --temporal: the keyframes the temporal pass and the Q5 outcomes read (cached)
        self.frames = temporal_build.FrameCache(source) if init.temporal else None

    def _each(self, tokens: Sequence[str], work) -> list:
        """work(frame) per keyframe; with skip_bad_frames one whose source fails a check: a BadFrame."""
        out = []
        for token in tokens:
            try:
                out.append(work(self.source.frame(token)))
            except source_checks.SourceFileError as exc:
                if not self.skip_bad_frames:
                    raise
                scene, k = self.source.frame_index(token)
                rel = source_checks.dataroot_relative(Path(exc.path).as_posix(), self.source.dataroot)
                out.append(BadFrame(token, scene, k, rel, exc.problem))
        return out

    def score(self, tokens: Sequence[str]) -> list[select.Candidate | BadFrame]:
        """Pass 1: the quality score of each keyframe (no rendering)."""

        def candidate(frame: Frame) -> select.Candidate:
            scene, k = self.source.frame_index(frame.sample_token)
            n_wedges = sum(d.drawn for d in frame.radar)  # the wedges the renderer would draw
            return select.Candidate(frame.sample_token, scene, k, select.quality_score(frame, n_wedges))

        return self._each(tokens, candidate)

    def process(self, tokens: Sequence[str]) -> list[FrameResult | BadFrame]:
        """Pass 2: the full per-frame pipeline; heavy results spilled, small ones returned."""
        return self._each(tokens, self._process_frame)

    def _process_frame(self, frame: Frame) -> FrameResult:
        scene, k = self.source.frame_index(frame.sample_token)
        fid = select.frame_id(scene, k)
        wedges = render.drawn_wedges(frame)
        png = render.encode_png(render.render_bev(frame, wedges))
        zones = truth.zone_truth(frame, wedges)
        dets = detections.detections(frame)
        questions = stage2.stage2_questions(frame, fid, zones, dets, self.seed)
        spill = self.spill_dir / f"{fid}.pkl"
        # the questions apart: pass 3 reads only them (and the images, for a teacher that looks);
        # with --temporal the keyframe's MAINTAIN outcome goes with them, for its decision row
        small = {"questions": questions}
        if self.frames is not None:
            small["outcome"] = temporal_build.frame_outcome(self.frames, frame)
        dump_spill(questions_spill(spill), small)
        dump_spill(
            spill,
            {
                "bev": png,
                "cameras": _read_cameras(frame),
                "frames_row": folder.frames_row(frame, fid, self.splits[scene], zones, dets, wedges),
                "stage1": stage1.stage1_records(frame, fid, zones, self.seed),
                # the variants' student inputs (validation / test frames only), builders/variants.py
                "variants": variants.render_variants(self.variants, frame, png, dets, self.seed)
                if self.splits[scene] in variants.VARIANT_SPLITS
                else {},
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

    def answer_rows(self, tasks: Sequence[AnswerTask]) -> list[tuple[list[list[str]], dict, list[dict]]]:
        """Pass 3: the teacher answers the kept questions of some frames in one call. Per task: the
        failed criteria of each kept question (in `kept` order), on the first task only what this
        call added to the teacher's endpoint counters, and the task's accepted stage2 rows."""
        before = endpoint_counts(self.teacher)
        pending = []  # (task index, question, the keyframe's outcome status: --temporal builds only)
        for i, t in enumerate(tasks):
            small = load_spill(questions_spill(t.spill))
            by_id = {q.id: q for q in small["questions"]}
            pending.extend((i, by_id[qid], small.get("outcome")) for qid in t.kept)
        spill_of = {q.id: tasks[i].spill for i, q, _ in pending}

        @functools.cache  # once per frame (an endpoint teacher asks from threads)
        def frame_images(spill: str) -> dict[str, bytes]:
            heavy = load_spill(spill)
            return {"bev": heavy["bev"], "cam_front": heavy["cameras"]["CAM_FRONT"]}

        # the images are read only when the teacher asks for them (the template teacher never does)
        outputs = (
            self.teacher.generate([q for _, q, _ in pending], lambda q: frame_images(spill_of[q.id]))
            if pending
            else []
        )
        if len(outputs) != len(pending):
            raise RuntimeError(
                f"teacher {self.teacher.name} returned {len(outputs)} outputs for {len(pending)} questions"
            )
        require_replies(self.teacher, outputs)
        results = [([], {}, []) for _ in tasks]
        for (i, q, outcome), output in zip(pending, outputs, strict=True):
            failed = rejection.check(q, output)
            results[i][0].append(failed)
            if not failed:
                row = stage2.to_row(q, output)
                if self.frames is not None:  # the column exists only in --temporal builds
                    row["truth_outcome"] = outcome if q.question_type == "decision" else None
                results[i][2].append(row)
        if results:
            results[0][1].update(count_delta(endpoint_counts(self.teacher), before))
        return results

    def temporal_rows(self, tokens: Sequence[str]) -> list[temporal_build.KeyframeResult]:
        """The temporal pass (build --temporal) over a chunk of record keyframes."""
        before = endpoint_counts(self.teacher)
        results = temporal_build.keyframe_rows(
            self, self.frames, tokens, lambda outputs: require_replies(self.teacher, outputs)
        )
        if results:  # what this call added to the teacher's endpoint counters, on the first only
            results[0].endpoints.update(count_delta(endpoint_counts(self.teacher), before))
        return results


def endpoint_counts(teacher) -> dict[str, dict[str, int]]:
    counted = getattr(teacher, "endpoints", None)  # endpoint teachers (openai_teacher) only
    return counted() if callable(counted) else {}


def count_delta(after: Mapping, before: Mapping) -> dict[str, dict[str, int]]:
    """after - before, endpoint by endpoint (an endpoint missing from before counts from 0)."""
    return {
        url: {k: n - before.get(url, {}).get(k, 0) for k, n in counts.items()}
        for url, counts in after.items()
    }


def require_replies(teacher, outputs: Sequence) -> None:
    """TeacherError when a request got no reply after the teacher's retries (finish_reason "error"):
    a transport failure names the endpoint and fails the build, rather than counting as an `empty`
    answer. The API key is redacted from the error text (a server may echo the request headers)."""
    failed = [o for o in outputs if o.finish_reason == "error"]
    if not failed:
        return
    detail = str(getattr(failed[0], "error", "") or "no reply")
    detail = endpoint.redact(detail, getattr(teacher, "api_key", None))
    where = getattr(teacher, "base_url", None)
    raise TeacherError(
        f"teacher {teacher.name}{f' at {where}' if where else ''}: {len(failed)} of {len(outputs)} "
        f"requests got no reply after every retry (last error: {detail[:300]}); check the endpoint, "
        "then rerun: answers already received are cached"
    )


START_METHOD = "fork" if FORK else "spawn"
_WORKER: Worker | None = None
_INIT_ERROR: Exception | None = None


def init_worker(init: WorkerInit) -> None:
    global _WORKER, _INIT_ERROR
    die_with_parent()
    single_threaded()  # a worker process: kept for its life
    # A failing Pool initializer makes the pool respawn workers forever; keep the error and
    # raise it from the first task instead, so it reaches the main process.
    try:
        # the memory-mapped source index when the build has one (no devkit tables in the process)
        if init.index_dir is not None:
            source = source_index.open_index(init.dataroot, init.version, init.index_dir)
        else:
            source = extract.open_source(init.dataroot, init.version)
        _WORKER = Worker(init, source, get_teacher(init.teacher, **init.options))
    except Exception as exc:
        _INIT_ERROR = exc


def single_threaded() -> Callable[[], None]:
    """Run OpenCV's calls and the BLAS behind numpy on the calling thread (returns the function that
    puts the thread counts back): for a frame's few small calls their pools' spinning helper threads
    cost 40% more CPU than the build itself. No value depends on it."""
    import cv2
    from threadpoolctl import threadpool_limits

    cv2_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    blas = threadpool_limits(limits=1, user_api="blas")

    def restore() -> None:
        cv2.setNumThreads(cv2_threads)
        blas.restore_original_limits()

    return restore


def die_with_parent() -> None:
    """Ask the kernel to SIGKILL this worker when its parent dies (Linux prctl PR_SET_PDEATHSIG),
    so a build killed with SIGKILL leaves no orphaned workers; elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # the parent died before prctl took effect
        os._exit(1)


def call(method: str, chunk: Sequence):
    if _INIT_ERROR is not None:
        raise _INIT_ERROR
    return getattr(_WORKER, method)(chunk)


def chunks_of(items: Sequence) -> list[list]:
    return [list(items[i : i + CHUNK_FRAMES]) for i in range(0, len(items), CHUNK_FRAMES)]


class Runner:
    """The seam both engines implement: `imap` yields a `Worker` method's results over
    `chunks_of(items)` in item order as they come; `close()` releases what it started."""

    def map(self, method: str, items: Sequence, desc: str) -> list:
        """`method` of the workers over `items` in chunks: the results in item order."""
        return list(self.imap(method, items, desc))


class LocalRunner(Runner):
    """Runs `Worker` methods in this process or in a process pool (workers > 1), which starts once
    and serves every pass; results come back in chunk order whichever process computed them."""

    def __init__(self, workers: int, init: WorkerInit, local: Worker | None, progress: bool):
        self.progress = progress
        self.local = local
        self.workers = workers
        self.pool = None
        if workers > 1:
            # fork on Linux: workers inherit the imported devkit (about 3 s of imports per
            # spawned interpreter, most of a small build) and share its pages copy-on-write;
            # spawn elsewhere, where fork is unsafe. Either way each worker opens the Source
            # once. An executor, not multiprocessing.Pool: a worker that dies (e.g. out of
            # memory) fails the build with BrokenProcessPool instead of being respawned forever.
            # Objects alive now (the devkit's tables above all) are moved out of the collector's
            # reach, so no collection in a forked worker writes their headers and copies their
            # pages: the workers keep sharing them (the gc docs' advice before a fork).
            gc.freeze()
            self.pool = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context(START_METHOD),
                initializer=init_worker,
                initargs=(init,),
            )

    def imap(self, method: str, items: Sequence, desc: str) -> Iterator:
        """A pool computes at most IMAP_AHEAD chunks per worker ahead of the consumer, so results
        not yet consumed stay bounded whatever the number of items."""
        chunks = chunks_of(items)
        with tqdm(total=len(items), desc=desc, unit="frame", disable=not self.progress) as bar:
            if self.pool is None:
                for chunk in chunks:
                    out = getattr(self.local, method)(chunk)
                    bar.update(len(chunk))
                    yield from out
                return
            todo = iter(chunks)
            running = deque(
                (chunk, self.pool.submit(call, method, chunk))
                for chunk in itertools.islice(todo, IMAP_AHEAD * self.workers)
            )
            while running:
                chunk, future = running.popleft()
                out = future.result()
                following = next(todo, None)
                if following is not None:
                    running.append((following, self.pool.submit(call, method, following)))
                bar.update(len(chunk))
                yield from out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
            gc.unfreeze()
