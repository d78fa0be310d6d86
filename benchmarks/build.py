"""Benchmark `build_dataset`: keyframes per second at --workers 1 and 2, and peak memory vs frames.

    .venv/bin/python benchmarks/build.py [--frames 200 2000] [--workers 1 2] [--samples-per-scene 40]
        [--compare-opencv] [--stages N] [--reference COMMIT [--reference-paths PATH ...]]

For each frame count N a synthetic source of N keyframes is written once (`synth`), then for each
worker count the build runs in a fresh subprocess (template teacher, all N frames selected, so
stage 1 + stage 2 + frames are built for every keyframe). Reported per run: wall seconds, frames
per second, seconds per frame, and peak memory: the largest sum of RSS over the build process and
its workers (sampled every 50 ms with psutil), the largest sum of PSS (every 0.5 s: shared
copy-on-write pages split between the processes that share them), the largest single-process ru_maxrss
(resource.getrusage of the children), and the CPU seconds the build spent (user + system of the
build process and its workers), whose frames per CPU-second is what an idle machine would reach
per core. Timings on a shared machine are noisy: run it twice.
--stages N adds one in-process build of N frames with every pass and per-frame step timed in
CPU milliseconds per frame (where the time goes).
--compare-opencv runs every build a second time with the OpenCV PNG encoder used before (the
baseline), side by side.
--reference COMMIT runs every build a second time with the package of COMMIT (git archive, run
from that folder), side by side; with --reference-paths only those files are taken from COMMIT
and the rest from HEAD, so the rows differ by exactly those files. Both folders' files are
compared byte for byte (column `same`).
Targets: >= 60 frames/s with 2 workers; peak memory < 1 GB and flat in N.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
from _reference import reference_tree  # benchmarks/, this script's folder

_CHILD = r"""
import json, sys, time
from moral_bench.builders.build import build_dataset
dataroot, version, out, frames, workers, encoder = sys.argv[1:7]
if encoder == "opencv":  # the encoder before zlib-ng; forked workers inherit the patch
    import cv2
    from moral_bench import render

    def opencv_png(image):
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        return cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])[1].tobytes()

    render.encode_png = opencv_png
t0 = time.perf_counter()
report = build_dataset(dataroot, version, out, frames=int(frames), workers=int(workers), progress=False)
import moral_bench
print(json.dumps({"seconds": time.perf_counter() - t0, "package": moral_bench.__file__, "frames": sum(report.frames.values()),
                  "rows": {c: sum(v.values()) for c, v in report.rows.items()}, "rejected": report.rejected}))
"""


def _tree_rss(proc: psutil.Process) -> int:
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        with contextlib.suppress(psutil.Error):
            total += p.memory_info().rss
    return total


def _tree_pss(proc: psutil.Process) -> int:
    """Proportional set size of the tree: forked workers share the devkit tables copy-on-write,
    which RSS counts once per process and PSS splits between them (the memory really used)."""
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        with contextlib.suppress(psutil.Error, AttributeError):
            total += p.memory_full_info().pss
    return total


def same_files(a: Path, b: Path) -> bool:
    """The two dataset folders hold the same files with the same bytes."""
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return files_a == files_b and all((a / f).read_bytes() == (b / f).read_bytes() for f in files_a)


def run_build(
    dataroot: Path,
    version: str,
    out: Path,
    frames: int,
    workers: int,
    encoder: str = "zlib-ng",
    tree: Path | None = None,
) -> dict:
    """One build in a subprocess (the package of `tree` when given, else the installed one);
    returns its report, wall time and peak memory figures."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    before, cpu_before = usage.ru_maxrss, usage.ru_utime + usage.ru_stime
    start = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(dataroot), version, str(out), str(frames), str(workers), encoder],
        cwd=tree,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc = psutil.Process(child.pid)
    peak = peak_pss = 0
    samples = 0
    while child.poll() is None:
        with contextlib.suppress(psutil.Error):
            peak = max(peak, _tree_rss(proc))
            if samples % 10 == 0:  # reading smaps costs more: every 0.5 s
                peak_pss = max(peak_pss, _tree_pss(proc))
        samples += 1
        time.sleep(0.05)
    stdout, stderr = child.communicate()
    wall = time.perf_counter() - start
    if child.returncode != 0:
        raise SystemExit(f"build failed (workers={workers}, frames={frames}):\n{stderr[-4000:]}")
    result = json.loads(stdout.strip().splitlines()[-1])
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    after = usage.ru_maxrss
    result.update(
        wall_s=wall,
        # the build process and its (waited-for) workers, start-up imports included
        cpu_s=usage.ru_utime + usage.ru_stime - cpu_before,
        peak_tree_rss_mb=peak / 2**20,
        peak_tree_pss_mb=peak_pss / 2**20,
        # ru_maxrss of the children is a running max in KiB; it only says something when it grew
        max_single_rss_mb=max(before, after) / 1024,
    )
    return result


_STAGES_CHILD = r"""
import functools, json, sys, time
from collections import defaultdict
import cv2
cv2.setNumThreads(1)
t_import = time.process_time()
from moral_bench import detections, render, truth
from moral_bench.builders import build, extract, folder, stage1, stage2, worker
from moral_bench.builders.teachers import rejection, template
t_import = time.process_time() - t_import
cpu = defaultdict(float)
calls = defaultdict(int)

def timed(owner, name, label):
    fn = getattr(owner, name)
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        start = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            cpu[label] += time.process_time() - start
            calls[label] += 1
    setattr(owner, name, wrapper)

# passes (inclusive), then the steps inside them
for owner, name, label in [
    (extract, "open_source", "open source (devkit import + tables)"),
    (worker.Worker, "score", "pass 1 score"),
    (worker.Worker, "process", "pass 2 process"),
    (worker.Worker, "answer_rows", "pass 3 answer"),
    (build, "_write_frame", "pass 4 write parquet (streamed with pass 3)"),
    (build, "_finish", "finish (card, manifest, file hashes)"),
    (extract.Source, "frame", "  2 extract (Source.frame)"),
    (render, "drawn_wedges", "  2 drawn_wedges"),
    (render, "render_bev", "  2 render_bev"),
    (render, "encode_png", "  2 encode_png"),
    (truth, "zone_truth", "  2 zone_truth"),
    (detections, "detections", "  2 detections"),
    (stage2, "stage2_questions", "  2 stage2_questions"),
    (folder, "frames_row", "  2 frames_row"),
    (stage1, "stage1_records", "  2 stage1_records"),
    (worker, "_read_cameras", "  2/3 read cameras"),
    (worker, "dump_spill", "  2/3 spill dump (pickle)"),
    (worker, "load_spill", "  3/4 spill load (pickle)"),
    (template.TemplateTeacher, "generate", "  3 template teacher"),
    (rejection, "check", "  3 rejection checks"),
    (stage2, "to_row", "  3 stage2 to_row"),
]:
    timed(owner, name, label)
dataroot, version, out, frames = sys.argv[1:5]
wall, start = time.perf_counter(), time.process_time()
report = build.build_dataset(dataroot, version, out, frames=int(frames), workers=1, progress=False)
total = time.process_time() - start
print(json.dumps({"import_s": t_import, "total_s": total, "wall_s": time.perf_counter() - wall,
                  "frames": sum(report.frames.values()), "cpu": cpu, "calls": calls}))
"""


def profile_stages(dataroot: Path, version: str, out: Path, frames: int) -> None:
    """One in-process build (workers=1) with every pass and step timed in CPU seconds."""
    child = subprocess.run(
        [sys.executable, "-c", _STAGES_CHILD, str(dataroot), version, str(out), str(frames)],
        capture_output=True,
        text=True,
    )
    if child.returncode != 0:
        raise SystemExit(f"stage profile failed:\n{child.stderr[-4000:]}")
    r = json.loads(child.stdout.strip().splitlines()[-1])
    n = r["frames"]
    print(
        f"\nwhere the CPU time goes (one process, {n} frames, {r['total_s']:.2f} CPU s in build_dataset, "
        f"{r['wall_s']:.2f} s wall; package imports before it {r['import_s']:.2f} s):"
    )
    print(f"  {'step':<42} {'CPU ms/frame':>12} {'share':>7}")
    for label, seconds in r["cpu"].items():
        print(f"  {label:<42} {1000 * seconds / n:>12.2f} {100 * seconds / r['total_s']:>6.1f}%")
    passes = sum(s for label, s in r["cpu"].items() if not label.startswith("  "))
    print(f"  {'rest of build_dataset':<42} {1000 * (r['total_s'] - passes) / n:>12.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, nargs="+", default=[200, 2000], help="keyframe counts (N)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--samples-per-scene", type=int, default=40, help="keyframes per synthetic scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--compare-opencv",
        action="store_true",
        help="also run each build with the OpenCV PNG encoder used before (the baseline)",
    )
    parser.add_argument("--stages", type=int, default=0, help="also profile one in-process build of N frames")
    parser.add_argument("--reference", default=None, help="also build with the package of this commit")
    parser.add_argument(
        "--reference-paths", nargs="*", default=(), help="take only these files from --reference"
    )
    parser.add_argument(
        "--keep", type=Path, default=None, help="keep the sources and folders under this path"
    )
    args = parser.parse_args()

    from moral_bench.builders.synth import synthesize

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="moral-bench-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    ref = reference_tree(work, args.reference, args.reference_paths) if args.reference else None
    print(
        f"{'encoder':>8} {'code':>4} {'frames':>7} {'workers':>7} {'synth s':>8} {'build s':>8} {'frames/s':>9} {'ms/frame':>9} "
        f"{'peak tree MB':>13} {'tree PSS MB':>12} {'max proc MB':>12} {'stage1':>7} {'stage2':>7} {'CPU s':>7} {'frames/CPU s':>13} {'same':>5}"
    )
    try:
        for n in args.frames:
            scenes = max(3, -(-n // args.samples_per_scene))
            dataroot = work / f"synth-{n}"
            t0 = time.perf_counter()
            if not dataroot.exists():
                synthesize(dataroot, scenes=scenes, samples_per_scene=args.samples_per_scene, seed=args.seed)
            synth_s = time.perf_counter() - t0
            runs = [
                (w, e, t)
                for w in args.workers
                for e in ("zlib-ng", "opencv")[: 1 + args.compare_opencv]
                for t in ("head", "ref")[: 1 + (ref is not None)]
            ]
            for w, encoder, which in runs:
                out = work / f"ds-{n}-w{w}-{encoder}-{which}"
                shutil.rmtree(out, ignore_errors=True)
                r = run_build(dataroot, "v1.0-synth", out, n, w, encoder, ref if which == "ref" else None)
                same = ""
                if which == "ref":
                    head_out = work / f"ds-{n}-w{w}-{encoder}-head"
                    same = "yes" if same_files(head_out, out) else "NO"
                    if not args.keep:
                        shutil.rmtree(head_out, ignore_errors=True)
                fps = r["frames"] / r["seconds"]
                print(
                    f"{encoder:>8} {which:>4} {r['frames']:>7} {w:>7} {synth_s:>8.1f} {r['seconds']:>8.1f} {fps:>9.1f} "
                    f"{1000 / fps:>9.1f} {r['peak_tree_rss_mb']:>13.0f} {r['peak_tree_pss_mb']:>12.0f} {r['max_single_rss_mb']:>12.0f} "
                    f"{r['rows']['stage1']:>7} {r['rows']['stage2']:>7} {r['cpu_s']:>7.1f} "
                    f"{r['frames'] / r['cpu_s']:>13.1f} {same:>5}",
                    flush=True,
                )
                synth_s = 0.0
                if not args.keep and (which == "ref" or ref is None):
                    shutil.rmtree(out, ignore_errors=True)
        if args.stages:
            n = args.stages
            dataroot = work / f"synth-{n}"
            if not dataroot.exists():
                scenes = max(3, -(-n // args.samples_per_scene))
                synthesize(dataroot, scenes=scenes, samples_per_scene=args.samples_per_scene, seed=args.seed)
            out = work / f"ds-{n}-stages"
            shutil.rmtree(out, ignore_errors=True)
            profile_stages(dataroot, "v1.0-synth", out, n)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
