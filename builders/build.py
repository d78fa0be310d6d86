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

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from tqdm import tqdm

from moral_bench import __version__, render, spec
from moral_bench.builders import card, extract, folder, select, stage2, variants, worker
from moral_bench.builders.teachers import get_teacher, rejection
from moral_bench.builders.verify import file_entries
from moral_bench.builders.worker import (
    AnswerTask,
    BadFrame,
    FrameResult,
    LocalRunner,
    QuestionKey,
    Worker,
)
from moral_bench.errors import BadInput, DatasetError, TeacherError
from moral_bench.parallel import usable_cpus

SYNTH_VERSION = "v1.0-synth"
_SECRET_OPTION_WORDS = ("key", "token", "secret", "password")
# Hidden siblings of --out a build creates; <pid> names the build that owns one (see _remove_stale).
_STAGING_KINDS = ("partial", "spill", "old")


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


# --- orchestration ------------------------------------------------------------------------------


def _public_options(options: Mapping[str, object]) -> dict:
    """Teacher options that shape the output: credentials and display options are left out."""
    return {
        k: v
        for k, v in sorted(options.items())
        if k != "progress" and not any(word in k.lower() for word in _SECRET_OPTION_WORDS)
    }


ENGINES = ("local", "ray")


def _make_runner(engine: str, ray_address, workers: int, init: tuple, local, progress: bool):
    """The seam between the build and its engine: both runners offer map(method, items, desc)."""
    if engine == "ray":
        from moral_bench.builders.engine_ray import RayRunner

        return RayRunner(workers, init, progress, address=ray_address)
    return LocalRunner(workers, init, local, progress)


def check_out(out: Path, dataroot: Path, overwrite: bool) -> None:
    """Refuse, before anything is touched, an --out that would destroy data: one that equals,
    contains or lies inside the dataroot (symlinks resolved), an existing one without
    --overwrite, and with --overwrite one that is neither empty nor a moral-bench dataset folder
    (a manifest.json written by `moral-bench build`)."""
    out_real, root_real = out.resolve(), dataroot.resolve()
    if out_real == root_real or root_real in out_real.parents or out_real in root_real.parents:
        how = (
            "is the dataroot"
            if out_real == root_real
            else "is inside the dataroot"
            if root_real in out_real.parents
            else "contains the dataroot"
        )
        raise BadInput(
            f"--out {out} {how} {dataroot}; a build never writes into or over its source: "
            "choose an --out outside the dataroot"
        )
    if not out.exists():
        return
    if not overwrite:
        raise BadInput(f"{out} already exists; choose another --out or pass --overwrite to replace it")
    if not out.is_dir():
        raise BadInput(f"{out} exists and is not a folder; remove it or choose another --out")
    if any(out.iterdir()) and not _is_dataset_folder(out):
        raise BadInput(
            f"{out} is not a moral-bench dataset folder (no manifest.json written by `moral-bench build`) "
            "and not empty; --overwrite replaces only a dataset folder: choose another --out or empty it"
        )
    from moral_bench.outputs import check_replaceable

    check_replaceable(out)  # with --overwrite: a dataset folder holding only the files its manifest lists


def _is_dataset_folder(path: Path) -> bool:
    try:
        manifest = json.loads((path / folder.MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("schema") == spec.MANIFEST_SCHEMA


def _prepare_out(out: Path) -> None:
    """Create --out's parent and remove stale staging folders of earlier killed builds."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"cannot create {out.parent} for --out ({exc.strerror or exc})") from exc
    if not os.access(out.parent, os.W_OK | os.X_OK):
        raise BadInput(f"{out.parent} is not writable; choose an --out in a writable folder")
    _remove_stale(out)


def _staging_dir(out: Path, kind: str) -> Path:
    """A new hidden sibling `.<out>.<kind>-<pid>-<random>` of --out."""
    try:
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.{kind}-{os.getpid()}-", dir=out.parent))
    except OSError as exc:
        raise BadInput(f"cannot write in {out.parent} ({exc.strerror or exc}); choose another --out") from exc


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale(out: Path) -> list[Path]:
    """Remove the staging folders a killed build of the same --out left (SIGKILL runs no
    cleanup); a folder whose owning build is still running is kept. Returns what was removed."""
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(?:{'|'.join(_STAGING_KINDS)})-(?:(\d+)-)?")
    removed = []
    for path in out.parent.iterdir():
        match = pattern.match(path.name)
        if not match or not path.is_dir():
            continue
        pid = int(match.group(1)) if match.group(1) else None
        if pid is not None and pid != os.getpid() and _alive(pid):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


ENDPOINT_CHECK_TIMEOUT_S = 10.0  # the up-front model list: seconds, not the completion timeout
ENDPOINT_CONNECT_TIMEOUT_S = 5.0


def check_teacher_endpoint(teacher) -> None:
    """For an endpoint teacher (one with a base_url), TeacherError (exit 2) unless the endpoint
    answers GET /models within seconds and serves the teacher's model: before any heavy work,
    as the judge checks its endpoint, so a server that is down or slow to accept is not found
    out minutes later as rejected answers. Messages carry no server text (it may echo the key)."""
    base_url = getattr(teacher, "base_url", None)
    if base_url is None:
        return
    urls = getattr(teacher, "base_urls", None) or [base_url]
    if len(urls) > 1:  # several endpoints (issue 15): each one checked, by the same rules
        for url in urls:
            check_teacher_endpoint(
                SimpleNamespace(base_url=url, api_key=teacher.api_key, model=teacher.model)
            )
        return
    import openai

    timeout = openai.Timeout(ENDPOINT_CHECK_TIMEOUT_S, connect=ENDPOINT_CONNECT_TIMEOUT_S)
    client = openai.OpenAI(base_url=base_url, api_key=teacher.api_key, timeout=timeout, max_retries=0)
    try:
        served = [m.id for m in client.models.list()]
    except openai.APIStatusError as exc:
        raise TeacherError(
            f"teacher endpoint {base_url}: GET /models answered HTTP {exc.status_code}; "
            "check --teacher-url and the API key"
        ) from None
    except openai.APIError as exc:
        what = (
            f"no answer to GET /models within {ENDPOINT_CHECK_TIMEOUT_S:g} s"
            if isinstance(exc, openai.APITimeoutError)
            else f"cannot connect for GET /models ({type(exc).__name__})"
        )
        raise TeacherError(
            f"teacher endpoint {base_url}: {what}; is the server running? (e.g. vllm serve MODEL --port ...)"
        ) from None
    finally:
        client.close()
    if teacher.model not in served:
        shown = ", ".join(served[:5]) + (", ..." if len(served) > 5 else "")
        raise TeacherError(
            f"teacher model {teacher.model!r} is not served at {base_url}; served: {shown or 'none'}"
        )


def cap_workers(workers: int) -> int:
    """--workers capped at the CPUs this process may use, with a warning on stderr: more
    processes than CPUs only add memory (each holds the devkit tables) and start-up time."""
    cpus = usable_cpus()
    if workers > cpus:
        print(f"warning: --workers {workers} capped at {cpus}, the CPUs available", file=sys.stderr)
        return cpus
    return workers


@dataclass(frozen=True)
class BuildConfig:
    """The options of one `moral-bench build`, validated once here (the CLI maps its flags onto
    it; every error is BadInput naming the flag), so a build never starts on a bad option.

    frames: K, the number of keyframes kept by quality score (all when the source has fewer).
    workers: processes (or Ray actors) for the per-frame work (1 = in this process); the output
    does not depend on it. teacher / teacher_options: `builders.teachers.get_teacher(teacher,
    **options)` (copied into a dict). dataset_version: semver recorded in the manifest and card
    (published as tag v<version>). eval_per_type: stage-2 records per question type in validation
    and test (SPEC section 7, v1.1); None = min(288, frames of the split); a type that cannot reach
    it keeps what exists. action_mix: the truth-action mix of the evaluation splits' decision
    records (SPEC section 7, v1.2): "paper" (the default: the paper's 161 EMERGENCY_BRAKE of 288)
    or "even" (v1.1); counterfactual records are always even. engine: "local" (this process or a
    process pool) or "ray" (Ray Data,
    builders/engine_ray.py; ray_address None/"local" starts a private instance, else the cluster to
    join); the output does not depend on it. skip_bad_frames: a keyframe whose source file fails
    its check (builders/source_checks.py) is dropped and listed in the manifest's `skipped_frames`
    and the card, instead of failing the build with the file's name. variant_names: "all", "A,B"
    or a sequence of names (builders/variants.py), kept as the tuple of names in registry order.
    """

    frames: int = spec.DEFAULT_FRAMES
    workers: int = 1
    teacher: str = "template"
    teacher_options: Mapping[str, object] = field(default_factory=dict)
    dataset_version: str = spec.DATASET_VERSION
    seed: int = 0
    overwrite: bool = False
    progress: bool = True
    eval_per_type: int | None = None
    action_mix: str = spec.DEFAULT_ACTION_MIX
    engine: str = "local"
    ray_address: str | None = None
    skip_bad_frames: bool = False
    variant_names: str | Sequence[str] | None = ()

    def __post_init__(self) -> None:
        folder.validate_semver(self.dataset_version)
        stage2.EvalSetConfig(self.eval_per_type, self.action_mix)  # BadInput naming the option
        # BadInput for an unknown name, up front; kept normalised so equal configs compare equal
        names = tuple(v.name for v in variants.parse_variants(self.variant_names))
        object.__setattr__(self, "variant_names", names)
        for flag, value, what in (
            ("frames", self.frames, "keyframes"),
            ("workers", self.workers, "processes"),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise BadInput(f"--{flag} must be a positive number of {what}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise BadInput(f"--seed must be an integer, got {self.seed!r}")
        if not isinstance(self.teacher, str) or not self.teacher:
            raise BadInput(f"--teacher must name a teacher, got {self.teacher!r}")
        if self.teacher_options is None:
            object.__setattr__(self, "teacher_options", {})
        elif not isinstance(self.teacher_options, Mapping):
            raise BadInput(
                f"teacher options must be a mapping of names to values, got {self.teacher_options!r}"
            )
        else:
            object.__setattr__(self, "teacher_options", dict(self.teacher_options))
        if self.engine not in ENGINES:
            raise BadInput(f"--engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.engine != "ray" and self.ray_address is not None:
            raise BadInput("--ray-address applies only to --engine ray")


def build_dataset(
    dataroot: str | Path,
    version: str,
    out: str | Path,
    config: BuildConfig | None = None,
    **options,
) -> BuildReport:
    """Build the dataset folder `out` from the nuScenes-format dataroot `dataroot`/`version`
    with the options of `config` (a BuildConfig). Keyword options instead of `config` are a
    convenience: they build the BuildConfig (the one validation path); both at once is a
    TypeError.

    Raises BadInput for bad options, an `out` that overlaps the dataroot, or an existing `out`
    without `overwrite` (with it, `out` must be empty or a dataset folder), all before anything
    is written; MissingExtra for engine "ray" without the `ray` extra; DatasetError for a bad
    dataroot or source file; TeacherError when a split with frames ends with no stage-2 row.
    Returns a BuildReport.
    """
    started = time.perf_counter()
    if config is None:
        config = BuildConfig(**options)
    elif options:
        raise TypeError(
            f"build_dataset: pass either config or keyword options, not both ({', '.join(options)})"
        )
    frames, teacher, seed, engine = config.frames, config.teacher, config.seed, config.engine
    dataset_version, eval_per_type, progress = config.dataset_version, config.eval_per_type, config.progress
    ray_address, skip_bad_frames, variant_names = (
        config.ray_address,
        config.skip_bad_frames,
        config.variant_names,
    )
    eval_set = stage2.EvalSetConfig(eval_per_type, config.action_mix)
    built_variants = variants.parse_variants(variant_names)
    if engine == "ray":
        from moral_bench.builders.engine_ray import require_ray

        require_ray()  # MissingExtra naming the `ray` extra, before any heavy work
    workers = cap_workers(config.workers) if engine == "local" else config.workers
    out = Path(out).absolute()
    check_out(out, Path(dataroot).absolute(), config.overwrite)
    _prepare_out(out)
    options = dict(config.teacher_options)
    if teacher == "template":
        options.setdefault("seed", seed)  # the build's seed also picks the template's phrasings
    elif teacher == "openai":
        options.setdefault("progress", False)  # one bar per worker would garble the build's own bar
    the_teacher = get_teacher(teacher, **options)  # fail on a bad teacher before any heavy work
    check_teacher_endpoint(the_teacher)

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

    staging = _staging_dir(out, "partial")
    spill_dir = _staging_dir(out, "spill")
    runner = None
    # before the pool forks, so its workers start that way too; restored for the caller
    restore_threads = worker.single_threaded()
    try:
        init = (
            dataroot, version, teacher, options, seed, str(spill_dir), scene_splits, skip_bad_frames, variant_names
        )  # fmt: skip
        local = (
            Worker(source, the_teacher, seed, str(spill_dir), scene_splits, skip_bad_frames, variant_names)
            if source is not None
            else None
        )
        runner = _make_runner(engine, ray_address, workers, init, local, progress)
        skipped: list[BadFrame] = []
        if frames < len(tokens):
            scored = _drop_bad(runner.map("score", tokens, "score keyframes"), skipped)
            chosen = {c.sample_token for c in select.select_top(scored, frames)}
            selected = [t for t in tokens if t in chosen]
        else:
            selected = tokens
        results = _drop_bad(runner.map("process", selected, "build keyframes"), skipped)
        if not results:
            raise DatasetError(
                f"{dataroot}/{version}: every keyframe was dropped by --skip-bad-frames "
                f"({len(skipped)}; first: {skipped[0].path}: {skipped[0].problem})"
            )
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
        answered: list[tuple[list[list[str]], dict]] = []
        if hasattr(runner, "imap"):
            # The answers stream into the shards as they come (each frame written once its
            # answers are in; the tasks are in the folder's order): the writing overlaps the
            # workers' answering, and no stage-2 row is spilled.
            def stage2_rows():
                for failed, counts, rows in runner.imap("answer_rows", tasks, f"teacher {teacher}"):
                    answered.append((failed, counts))
                    yield rows

            # one bar, the answer pass's: the writing keeps pace with it
            stats = _write_folder(staging, by_split, False, built_variants, stage2_rows())
        else:  # an engine without imap (ray): answer every frame, then write
            answered = runner.map("answer", tasks, f"teacher {teacher}")
            stats = _write_folder(staging, by_split, progress, built_variants)
        failures = [failed for failed, _ in answered]
        teacher_endpoints: dict[str, dict[str, int]] = {}  # summed over the workers' calls
        for _, counts in answered:
            for url, c in counts.items():
                total = teacher_endpoints.setdefault(url, dict.fromkeys(c, 0))
                for k, n in c.items():
                    total[k] = total.get(k, 0) + n
        accepted: dict[str, list[QuestionKey]] = {s: [] for s in by_split}
        for split, questions, failed in zip(task_splits, keys, failures, strict=True):
            for q, f in zip(questions, failed, strict=True):
                report.add(q, f)
                if not f:
                    accepted[split].append(q)
        _require_stage2_rows(accepted, by_split, report, teacher)
        eval_summaries = {
            s: stage2.eval_summary(
                accepted[s], eval_set.n(len(by_split[s])), len(by_split[s]), chosen[s], eval_set.action_mix
            )
            for s in stage2.EVAL_SPLITS
            if by_split[s]
        }
        runner.close()
        runner = None
        stats.teacher_endpoints = teacher_endpoints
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
            action_mix=eval_set.action_mix,
            eval_summaries=eval_summaries,
            skipped=skipped,
        )
        _publish_atomically(staging, out, config.overwrite, Path(dataroot))
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        _raise_write_error(exc, out)
        raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        if runner is not None:
            runner.close()
        shutil.rmtree(spill_dir, ignore_errors=True)
        restore_threads()
    return BuildReport(**fields, elapsed_s=time.perf_counter() - started)


_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})


def _raise_write_error(exc: OSError, out: Path) -> None:
    """BadInput naming the file for an OSError of the machine, not of the code: a full disk, a
    quota, a read-only or forbidden folder (pyarrow's errors carry no errno, only the text)."""
    if exc.errno in _WRITE_ERRNOS or "No space left on device" in str(exc):
        where = exc.filename or out.parent
        raise BadInput(
            f"{where}: {exc.strerror or exc}; the build left nothing behind: free space or "
            f"choose another --out than {out}"
        ) from exc


def _drop_bad(items: Sequence, skipped: list[BadFrame]) -> list:
    """The items that are not BadFrames; BadFrames are appended to `skipped` (once per token)."""
    seen = {b.sample_token for b in skipped}
    for item in items:
        if isinstance(item, BadFrame) and item.sample_token not in seen:
            skipped.append(item)
            seen.add(item.sample_token)
    return [item for item in items if not isinstance(item, BadFrame)]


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


def _choose_questions(
    split: str, split_frames: Sequence[FrameResult], eval_set: stage2.EvalSetConfig, seed: int
) -> list[QuestionKey]:
    """The stage-2 questions of one split sent to the teacher (SPEC section 7): `train` keeps
    several per frame, Q5/Q8 stratified by action; validation and test keep n per question type,
    Q5 drawn by the eval set's action mix."""
    questions = [q for r in split_frames for q in r.questions]
    if split in stage2.EVAL_SPLITS:
        return stage2.balance(questions, eval_set.n(len(split_frames)), seed, eval_set.action_mix)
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
    variants: dict | None = None  # the manifest's `variants` block (builders/variants.py)
    teacher_endpoints: dict | None = None  # URL -> requests/served/failures of an endpoint teacher


def _write_folder(
    root: Path,
    by_split: Mapping[str, list[FrameResult]],
    progress: bool,
    built_variants: Sequence = (),
    stage2_rows: Iterator[list[dict]] | None = None,
) -> _Stats:
    """Stream every row into parquet shards, split by split, frame by frame (spills deleted).
    `stage2_rows` gives each frame's stage-2 rows in this order (the answer pass streaming);
    without it they are read from each frame's stage-2 spill file."""
    rows = {c: {} for c in folder.CONFIGS}
    num_bytes = {c: {} for c in folder.CONFIGS}
    total = sum(len(v) for v in by_split.values())
    variant_writers: list = []
    with tqdm(total=total, desc="write shards", unit="frame", disable=not progress) as bar:
        for split, split_frames in by_split.items():
            writers = {c: folder.ShardWriter(root, c, split) for c in folder.CONFIGS}
            variant_writers.append(variants.VariantWriters(root, split, built_variants))
            for r in split_frames:
                stage2 = next(stage2_rows) if stage2_rows is not None else None
                _write_frame(writers, variant_writers[-1], r, stage2)
                bar.update(1)
            for config, writer in writers.items():
                writer.close()
                if writer.rows:
                    rows[config][split] = writer.rows
                    num_bytes[config][split] = writer.arrow_bytes
            variant_writers[-1].close(rows, num_bytes)
    variant_block = variants.manifest_block(built_variants, variant_writers) if built_variants else None
    return _Stats(rows=rows, num_bytes=num_bytes, frames=dict(by_split), variants=variant_block)


def _write_frame(writers: Mapping, variant_writer, r: FrameResult, stage2: list[dict] | None) -> None:
    """One frame's rows into the split's writers, from its spill files (then deleted); its
    stage-2 rows as given, or (None) from its stage-2 spill file."""
    heavy = worker.load_spill(r.spill)  # via the module: benchmarks/build.py times it
    if stage2 is None:
        stage2 = worker.load_spill(worker.stage2_spill(r.spill))["stage2"]
    heavy["stage2"] = stage2
    for path in worker.spill_files(r.spill):
        with contextlib.suppress(FileNotFoundError):  # no stage-2 spill when the rows came streamed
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
    action_mix: str = spec.DEFAULT_ACTION_MIX,
    skipped: Sequence[BadFrame] = (),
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
        c: sum((root / p).stat().st_size for p in (root / c).glob("*.parquet")) for c in stats.rows
    }  # stats.rows: the configs, then any variant configs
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
        action_mix=action_mix,
        eval_set=dict(eval_summaries),
        skipped_frames=tuple(b.as_dict() for b in skipped),
        variants=tuple(stats.variants["built"]) if stats.variants else (),
    )
    (root / folder.CARD).write_text(card.render_card(facts), encoding="utf-8")
    ordered = [r for s in select.SPLITS for r in stats.frames[s]]
    manifest = {
        "schema": spec.MANIFEST_SCHEMA,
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
        "teacher": {
            "name": teacher,
            "options": _public_options(options),
            # which endpoint served how many teacher requests (issue 15); only when there are
            # endpoints, so a template-teacher build's bytes do not change
            **({"endpoints": stats.teacher_endpoints} if stats.teacher_endpoints else {}),
        },
        "frames_requested": frames,
        "candidates": candidates,
        "configs": list(folder.CONFIGS),
        "default_config": folder.DEFAULT_CONFIG,
        "splits": {s: [r.sample_token for r in stats.frames[s]] for s in select.SPLITS},
        "frame_ids": {s: [r.frame_id for r in stats.frames[s]] for s in select.SPLITS},
        "scenes": dict(scene_splits),
        "rows": {c: {s: stats.rows[c].get(s, 0) for s in select.SPLITS} for c in folder.CONFIGS},
        # --action-mix: the truth-action mix the evaluation splits' decision records are drawn by
        "action_mix": action_mix,
        # the option (null = min(288, frames of the split)) and, per evaluation split, the n
        # aimed at and what was built (records per type, frames spanned, Q5/Q8 action mix, the
        # mix aimed at and the records of an action the split could not supply)
        "eval_per_type": {
            "requested": eval_per_type,
            **{s: summary.as_dict() for s, summary in eval_summaries.items()},
        },
        "rejections": {"rejected": rejected, "file": folder.REJECTION_REPORT},
        "bev_sha256": {r.frame_id: r.bev_sha256 for r in ordered},
        # keyframes dropped by --skip-bad-frames: sample token, frame id, the bad file, why
        "skipped_frames": [b.as_dict() for b in skipped],
        "files": file_entries(root),
    }
    if stats.variants is not None:  # issue 13: the variant configs, their rows and BEV digests
        names = [c for c in stats.rows if c not in folder.CONFIGS]
        stats.variants["configs"] = names
        stats.variants["rows"] = {c: {s: stats.rows[c].get(s, 0) for s in select.SPLITS} for c in names}
        manifest["variants"] = stats.variants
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


def _publish_atomically(
    staging: Path, out: Path, overwrite: bool = False, dataroot: Path | None = None
) -> None:
    """Move the finished folder into place with a rename that never replaces what is there
    (outputs.rename_noreplace), after checking `out` again: a link made meanwhile into the
    dataroot is refused, a folder that appeared at `out` while the build ran is refused without
    `overwrite` (nothing of it touched), and with it an existing `out` is replaced whole only
    while it is still a dataset folder holding just the files its manifest lists."""
    from moral_bench import outputs

    if dataroot is not None:
        outputs.check_output(out, "--out", dataroots=[dataroot], folder=True)
    appeared = (
        f"{out} appeared while this build ran (another build or another program made it); "
        "it was left as it is and this build was discarded: choose another --out"
    )
    if not os.path.lexists(out):
        try:
            outputs.rename_noreplace(staging, out)
        except FileExistsError as exc:
            raise BadInput(f"{appeared}, or pass --overwrite to replace a dataset folder") from exc
    elif not overwrite:
        raise BadInput(f"{appeared}, or pass --overwrite to replace a dataset folder")
    else:
        outputs.check_replaceable(out)
        trash = _staging_dir(out, "old")
        try:
            outputs.rename_noreplace(out, trash / out.name)
        except OSError:  # e.g. a read-only --out: the old folder stays, no trash is left
            shutil.rmtree(trash, ignore_errors=True)
            raise
        try:
            outputs.rename_noreplace(staging, out)
        except OSError as exc:
            try:
                outputs.rename_noreplace(trash / out.name, out)  # put the old dataset back
            except OSError:
                raise BadInput(
                    f"{appeared}; the dataset folder it replaced is kept at {trash / out.name}"
                ) from exc
            shutil.rmtree(trash, ignore_errors=True)
            if isinstance(exc, FileExistsError):
                raise BadInput(appeared) from exc
            raise
        shutil.rmtree(trash, ignore_errors=True)
    # mkdtemp creates 0700 folders; a dataset folder is meant to be shared like any other.
    os.chmod(out, 0o755)
