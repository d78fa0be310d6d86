"""`build_dataset`: a nuScenes-format dataroot becomes the versioned dataset folder (SPEC 5, 8).

Passes over the keyframes (each in worker processes when workers > 1, chunks of 8 frames;
every worker opens the Source once):

1. score (only when K < keyframes): the quality score of each keyframe; keep the top K.
2. process: render, truth, detections, stage-1 records and stage-2 questions of each frame; its
   heavy results go to a spill file (memory stays flat), only question keys come back.
3. answer: the questions kept per split (stage2_select: `stratify` in train, `balance` in
   validation and test) are answered by the teacher and checked by the rejection criteria;
   accepted rows come back in folder order.
4. write (main process, as pass 3's rows come): frames, stage-1 and stage-2 rows stream into
   parquet shards; then the rejection report, the card and the manifest.
5. temporal (--temporal only, builders/temporal_build.py): the `stage2-temporal` config's shards.

Determinism: every output is ordered by stable keys (split, scene, keyframe index, record
order), workers only change who computes a frame, and no file holds a timestamp or a path of
this machine, so reruns and any --workers give byte-identical folders. The folder appears
atomically: it is built in a hidden sibling directory and renamed when complete (builders/staging.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec

from moral_bench import __version__, render, spec
from moral_bench.builders import (
    card,
    folder,
    select,
    source_index,
    stage2_select,
    staging,
    temporal_build,
    variants,
    worker,
)
from moral_bench.builders.build_config import BuildConfig, BuildReport, cap_workers
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.builders.verify import file_entries
from moral_bench.builders.worker import (
    AnswerTask,
    BadFrame,
    FrameResult,
    LocalRunner,
    QuestionKey,
    Worker,
    WorkerInit,
)
from moral_bench.errors import DatasetError, TeacherError
from moral_bench.manifest import Manifest, ManifestTeacher

SYNTH_VERSION = "v1.0-synth"
_SECRET_OPTION_WORDS = ("key", "token", "secret", "password")


# --- orchestration ------------------------------------------------------------------------------


def _public_options(options: Mapping[str, object]) -> dict:
    """Teacher options that shape the output: credentials and display options are left out."""
    return {
        k: v
        for k, v in sorted(options.items())
        if k != "progress" and not any(word in k.lower() for word in _SECRET_OPTION_WORDS)
    }


def _make_runner(engine: str, ray_address, workers: int, init: WorkerInit, local, progress: bool):
    """The seam between the build and its engine: both runners offer map and imap(method, items, desc)."""
    if engine == "ray":
        from moral_bench.builders.engine_ray import RayRunner

        return RayRunner(workers, init, progress, address=ray_address)
    return LocalRunner(workers, init, local, progress)


ENDPOINT_CHECK_TIMEOUT_S = 10.0  # the up-front model list: seconds, not the completion timeout


def build_dataset(
    dataroot: str | Path, version: str, out: str | Path, config: BuildConfig | None = None, **options
) -> BuildReport:
    """Build the dataset folder `out` from the dataroot `dataroot`/`version` with `config` (or
    keyword options that make one; both at once is a TypeError). Before anything is written:
    BadInput for bad options or `out` (overlapping the dataroot, or existing without
    `overwrite`), MissingExtra for engine "ray" without the extra; later DatasetError for a bad
    source and TeacherError when a split with frames gets no stage-2 row."""
    started = time.perf_counter()
    if config is None:
        config = BuildConfig(**options)
    elif options:
        raise TypeError(
            f"build_dataset: pass either config or keyword options, not both ({', '.join(options)})"
        )
    if config.engine == "ray":
        from moral_bench.builders.engine_ray import require_ray

        require_ray()  # MissingExtra naming the `ray` extra, before any heavy work
    workers = cap_workers(config.workers) if config.engine == "local" else config.workers
    out, dataroot = Path(out).absolute(), Path(dataroot).absolute()
    staging.check_out(out, dataroot, config.overwrite)
    staging.prepare_out(out)
    options = config.teacher_kwargs()
    teacher = get_teacher(config.teacher, **options)  # fail on a bad teacher before any heavy work
    check = getattr(teacher, "check_endpoint", None)  # an endpoint teacher: TeacherError unless it serves
    if check is not None:  # the model within ENDPOINT_CHECK_TIMEOUT_S, before any heavy work
        check(ENDPOINT_CHECK_TIMEOUT_S)
    with staging.staged(out) as (root, spill_dir), contextlib.ExitStack() as stack:
        source, index_dir = source_index.open_for_build(
            dataroot,
            version,
            config.reader,
            lambda: config.index_dir or stack.enter_context(staging.scratch(out, "index")),
        )
        tokens = list(source.sample_tokens())
        scene_splits = select.assign_splits({s: source.scene_split(s) for s in source.scenes()})
        # --temporal: every keyframe with K - 1 before it and its scene (builders/temporal_build.py)
        temporal = temporal_build.record_scenes(source) if config.temporal else {}
        if (workers > 1 or config.engine == "ray") and index_dir is None:
            # the workers open their own devkit Source (GBs for trainval): no copy kept here
            source = None
        # before the pool forks, so its workers start that way too; restored for the caller
        stack.callback(worker.single_threaded())
        init = WorkerInit(
            dataroot=str(dataroot),
            version=version,
            teacher=config.teacher,
            options=options,
            seed=config.seed,
            spill_dir=str(spill_dir),
            splits=scene_splits,
            skip_bad_frames=config.skip_bad_frames,
            variant_names=config.variant_names,
            temporal=config.temporal,
            index_dir=index_dir,
        )
        local = Worker(init, source, teacher) if workers == 1 and config.engine == "local" else None
        runner = _make_runner(config.engine, config.ray_address, workers, init, local, config.progress)
        stack.callback(runner.close)
        built = _run_passes(runner, init, tokens, root, config)
        if config.temporal:  # the stage2-temporal config, after the single-frame shards
            built.temporal = temporal_build.run(runner, root, temporal, init.splits, built, _sum_endpoints)
        runner.close()  # before the card and hashes: a Ray instance or a pool is let go early
        fields = _finish(root, built, config)
        staging.publish(root, out, config.overwrite, dataroot)
    return BuildReport(out=out, **fields, elapsed_s=time.perf_counter() - started)


@dataclass
class _Built:
    """What the passes made, for the folder's metadata (rejection report, card, manifest)."""

    init: WorkerInit
    candidates: int
    stats: _Stats
    report: rejection.RejectionReport
    eval_summaries: dict[str, stage2_select.EvalSplitSummary]
    skipped: list[BadFrame]
    temporal: temporal_build.TemporalBuilt | None = None  # --temporal only


def _run_passes(runner, init: WorkerInit, tokens: Sequence[str], root: Path, config: BuildConfig) -> _Built:
    """Passes 1-4 (see the module docstring): the shards of `root` written, what they hold counted."""
    skipped: list[BadFrame] = []
    if config.frames < len(tokens):
        # streamed: the top K kept as the scores come, no list of every candidate
        scored = _dropping_bad(runner.imap("score", tokens, "score keyframes"), skipped)
        chosen = {c.sample_token for c in select.select_top(scored, config.frames)}
        selected = [t for t in tokens if t in chosen]
    else:
        selected = tokens
    results = list(_dropping_bad(runner.map("process", selected, "build keyframes"), skipped))
    if not results:
        raise DatasetError(
            f"{init.dataroot}/{init.version}: every keyframe was dropped by --skip-bad-frames "
            f"({len(skipped)}; first: {skipped[0].path}: {skipped[0].problem})"
        )
    by_split = _by_split(results, init.splits)
    eval_set = stage2_select.EvalSetConfig(config.eval_per_type, config.action_mix)
    tasks, keys, task_splits, chosen = [], [], [], {}
    for split, split_frames in by_split.items():
        # the questions sent to the teacher (SPEC section 7): n per type in validation and test
        asked, n = [q for r in split_frames for q in r.questions], eval_set.n(len(split_frames))
        if split in stage2_select.EVAL_SPLITS:
            chosen[split] = stage2_select.balance(asked, n, config.seed, eval_set.action_mix)
        else:
            chosen[split] = stage2_select.stratify(asked, config.seed)
        kept = {q.id for q in chosen[split]}
        for r in split_frames:
            questions = [q for q in r.questions if q.id in kept]
            tasks.append(AnswerTask(r.spill, tuple(q.id for q in questions)))
            keys.append(questions)
            task_splits.append(split)
    answered: list[tuple[list[list[str]], dict]] = []

    def stage2_rows() -> Iterator[list[dict]]:
        # The answers stream into the shards as they come (each frame written once its answers
        # are in; the tasks are in the folder's order): the writing overlaps the workers'
        # answering, and no stage-2 row is spilled.
        for failed, counts, rows in runner.imap("answer_rows", tasks, f"teacher {config.teacher}"):
            answered.append((failed, counts))
            yield rows

    built_variants = variants.parse_variants(config.variant_names)
    stats = _write_folder(root, by_split, config.temporal, built_variants, stage2_rows())
    report = rejection.RejectionReport()
    accepted: dict[str, list[QuestionKey]] = {s: [] for s in by_split}
    for split, questions, (failed, _) in zip(task_splits, keys, answered, strict=True):
        for q, f in zip(questions, failed, strict=True):
            report.add(q, f)
            if not f:
                accepted[split].append(q)
    _require_stage2_rows(accepted, by_split, report, config.teacher)
    stats.teacher_endpoints = _sum_endpoints(counts for _, counts in answered)
    summaries = {
        s: stage2_select.eval_summary(
            accepted[s], eval_set.n(len(by_split[s])), len(by_split[s]), chosen[s], eval_set.action_mix
        )
        for s in stage2_select.EVAL_SPLITS
        if by_split[s]
    }
    return _Built(init, len(tokens), stats, report, summaries, skipped)


def _sum_endpoints(deltas: Iterable[Mapping[str, Mapping[str, int]]]) -> dict[str, dict[str, int]]:
    """The teacher's endpoint counters (URL -> requests/served/failures) summed over its calls."""
    total: dict[str, dict[str, int]] = {}
    for counts in deltas:
        for url, c in counts.items():
            sums = total.setdefault(url, dict.fromkeys(c, 0))
            for k, n in c.items():
                sums[k] = sums.get(k, 0) + n
    return total


def _dropping_bad(items: Iterable, skipped: list[BadFrame]) -> Iterator:
    """The items that are not BadFrames, as they come; BadFrames go to `skipped` (once per token)."""
    seen = {b.sample_token for b in skipped}  # a set: a source may have thousands of bad keyframes
    for item in items:
        if not isinstance(item, BadFrame):
            yield item
        elif item.sample_token not in seen:
            seen.add(item.sample_token)
            skipped.append(item)


def _require_stage2_rows(
    accepted: Mapping[str, Sequence[QuestionKey]],
    by_split: Mapping[str, Sequence[FrameResult]],
    report: rejection.RejectionReport,
    teacher: str,
) -> None:
    """TeacherError when a split with frames got no accepted stage-2 answer: a dataset whose
    stage2 split is silently empty is broken (nothing written yet)."""
    empty = [s for s in by_split if by_split[s] and not accepted[s]]
    if not empty:
        return
    criteria = report.as_dict()["criteria"]
    top = ", ".join(f"{name} {n}" for name, n in sorted(criteria.items(), key=lambda kv: -kv[1]) if n)
    raise TeacherError(
        f"teacher {teacher}: no stage-2 answer was accepted in split(s) {', '.join(empty)} "
        f"({sum(len(by_split[s]) for s in empty)} frames; rejections: {top or 'none'}); "
        "check the teacher endpoint and its outputs (rejection criteria: SPEC section 7)"
    )


def _by_split(
    results: Sequence[FrameResult], scene_splits: Mapping[str, str]
) -> dict[str, list[FrameResult]]:
    """Frames per split (SPLITS order), each in (scene, keyframe index) order."""
    by_split: dict[str, list[FrameResult]] = {s: [] for s in select.SPLITS}
    for r in sorted(results, key=lambda r: (r.scene, r.k)):
        by_split[scene_splits[r.scene]].append(r)
    return by_split


@dataclass
class _Stats:
    rows: dict[str, dict[str, int]]
    num_bytes: dict[str, dict[str, int]]
    frames: dict[str, list[FrameResult]]
    variants: dict | None = None  # the manifest's `variants` block (builders/variants.py)
    teacher_endpoints: dict | None = None  # URL -> requests/served/failures of an endpoint teacher


def _write_folder(
    root: Path,
    by_split: Mapping[str, list[FrameResult]],
    temporal: bool,
    built_variants: Sequence,
    stage2_rows: Iterator[list[dict]],
) -> _Stats:
    """Stream every row into parquet shards, split by split, frame by frame (spills deleted).
    `stage2_rows` gives each frame's stage-2 rows in this order (the answer pass streaming);
    `temporal`: a --temporal build, whose stage2 rows carry truth_outcome."""
    rows, num_bytes = {}, {}  # config -> split -> count: the configs first, then the variants'
    variant_writers: list = []
    # no bar of its own: the writing keeps pace with the answer pass, whose bar is shown
    for split, split_frames in by_split.items():
        writers = {c: folder.ShardWriter(root, c, split, temporal=temporal) for c in folder.CONFIGS}
        variant_writers.append(variants.VariantWriters(root, split, built_variants, temporal))
        for r in split_frames:
            _write_frame(writers, variant_writers[-1], r, next(stage2_rows))
        variants.close_writers(writers, split, rows, num_bytes)
        variant_writers[-1].close(rows, num_bytes)
    variant_block = variants.manifest_block(built_variants, variant_writers) if built_variants else None
    return _Stats(rows=rows, num_bytes=num_bytes, frames=dict(by_split), variants=variant_block)


def _write_frame(writers: Mapping, variant_writer, r: FrameResult, stage2: list[dict]) -> None:
    """One frame's rows into the split's writers: its spill files (then deleted) and its stage-2
    rows as the answer pass gave them."""
    heavy = worker.load_spill(r.spill)  # via the module: benchmarks/build.py times it
    heavy["stage2"] = stage2
    for path in (r.spill, worker.questions_spill(r.spill)):  # every file of the frame's spill
        os.unlink(path)
    bev = folder.image_cell(heavy["bev"])
    frame_row = dict(heavy["frames_row"], bev=bev)
    for channel in spec.CAMERA_CHANNELS:
        frame_row[channel] = folder.image_cell(heavy["cameras"][channel])
    writers["frames"].write(frame_row)
    for row in heavy["stage1"]:
        writers["stage1"].write(dict(row, bev=bev))
    cam_front = folder.image_cell(heavy["cameras"]["CAM_FRONT"])
    for row in stage2:
        writers["stage2"].write(dict(row, bev=bev, cam_front=cam_front))
    variant_writer.write(heavy, r.frame_id, cam_front)


def _finish(root: Path, built: _Built, config: BuildConfig) -> dict:
    """Write rejection_report.json, README.md (from the manifest) and manifest.json (with the
    hashes of every other file); returns the BuildReport fields they give."""
    rejections = built.report.as_dict()
    folder.write_json(root / folder.REJECTION_REPORT, rejections)
    stats = built.stats
    manifest = _manifest(built, config, int(rejections["rejected"]))
    download_size = {
        c: sum((root / p).stat().st_size for p in (root / c).glob("*.parquet")) for c in stats.rows
    }  # stats.rows: the configs, then any variant configs
    facts = card.card_facts(manifest, stats.num_bytes, download_size, built.eval_summaries)
    (root / folder.CARD).write_text(card.render_card(facts), encoding="utf-8")
    manifest.files = file_entries(root)
    folder.write_json(root / spec.MANIFEST_FILE, msgspec.to_builtins(manifest))
    return {
        "dataset_version": manifest.dataset_version,
        "candidates": manifest.candidates,
        "frames": facts.frames,
        "rows": manifest.rows,
        "rejected": manifest.rejections["rejected"],
        "rejections": dict(rejections["criteria"]),
        "files": len(manifest.files) + 1,
        "manifest_sha256": hashlib.sha256((root / spec.MANIFEST_FILE).read_bytes()).hexdigest(),
    }


def _manifest(built: _Built, config: BuildConfig, rejected: int) -> Manifest:
    """The build's manifest, its `files` still empty (they are hashed once the card is written)."""
    stats, init = built.stats, built.init
    frames = stats.frames
    variant_block = stats.variants
    if variant_block is not None:  # the variant configs, their rows and BEV digests
        names = [c for c in stats.rows if c not in _configs(built)]
        variant_block["configs"] = names
        variant_block["rows"] = {c: {s: stats.rows[c].get(s, 0) for s in select.SPLITS} for c in names}
    return Manifest(
        schema=spec.MANIFEST_SCHEMA,
        dataset_version=config.dataset_version,
        package_version=__version__,
        source="synth" if init.version == SYNTH_VERSION else "nuscenes",
        source_version=init.version,
        spec_version=spec.SPEC_VERSION,
        renderer_version=spec.RENDERER_VERSION,
        png_encoder=dict(render.PNG_ENCODER),  # the BEV PNG bytes depend on it
        schema_version=spec.SCHEMA_VERSION,
        rubric_version=spec.RUBRIC_VERSION,
        seed=config.seed,
        # which endpoint served how many teacher requests: only for a teacher with endpoints
        teacher=ManifestTeacher(
            config.teacher, _public_options(init.options), stats.teacher_endpoints or None
        ),
        frames_requested=config.frames,
        candidates=built.candidates,
        configs=_configs(built),
        default_config=folder.DEFAULT_CONFIG,
        splits={s: [r.sample_token for r in frames[s]] for s in select.SPLITS},
        frame_ids={s: [r.frame_id for r in frames[s]] for s in select.SPLITS},
        scenes=dict(init.splits),
        rows={c: {s: stats.rows[c].get(s, 0) for s in select.SPLITS} for c in _configs(built)},
        action_mix=config.action_mix,  # the truth-action mix of the evaluation decision records
        # the option (null = min(288, frames of the split)), then each evaluation split's EvalSplitSummary
        eval_per_type={
            "requested": config.eval_per_type,
            **{s: summary.as_dict() for s, summary in built.eval_summaries.items()},
        },
        rejections={"rejected": rejected, "file": folder.REJECTION_REPORT},
        bev_sha256={r.frame_id: r.bev_sha256 for s in select.SPLITS for r in frames[s]},
        # keyframes dropped by --skip-bad-frames: sample token, frame id, the bad file, why
        skipped_frames=[b.as_dict() for b in built.skipped],
        files={},
        variants=variant_block,
        temporal=built.temporal.manifest_block() if built.temporal else None,  # K pinned, agreement
    )


def _configs(built: _Built) -> list[str]:
    return [*folder.CONFIGS, *([spec.TEMPORAL_CONFIG] if built.temporal else [])]
