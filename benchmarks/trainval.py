"""The build at nuScenes v1.0-trainval's size: memory, start-up and time per keyframe of every pass.

    nice .venv/bin/python benchmarks/trainval.py --dataroot /work/scratch/trainval \
        [--scenes 850] [--frames 10000] [--runs local:1 local:2 ray:2] [--no-devkit]

Writes the trainval-sized source once at --dataroot (builders/synth_trainval.py: 850 scenes of 40
keyframes, sweeps at LiDAR 20 Hz / radar 13 Hz / cameras 12 Hz, about 1.17M annotations; kept for
later runs), then measures, each in a fresh interpreter:

- the source index: build time, size on disk, peak PSS of its process tree (the build's child);
- a worker's start: seconds from a fresh interpreter to `init_worker` done (imports included)
  and to its first Frame, and the same for `open_index` alone;
- the devkit path beside it: `extract.open_source` load time and peak PSS (skip: --no-devkit);
- one build per --runs entry `engine:workers[:frames]` (template teacher, K = --frames unless
  given): wall seconds, the seconds of each pass (score: the selection over every candidate;
  process; answer + write), the peak PSS of the whole process tree (sampled every 0.5 s: the
  driver, its forked workers or the Ray processes and actors) and of the largest worker or Ray
  actor, and the manifest's sha256 (the same for every build of one K: the bytes do not depend
  on the engine or the workers). The builds reuse the index measured above (--index-dir), so a
  build's time is its passes; a build without it writes its own first (the index line's time).

From the 1-worker local build and the Ray build it takes each pass's core-seconds per keyframe
(pass seconds x workers / keyframes: what spreads over cores) and the driver's shard writer,
timed apart (what does not), and prints docs/scale.md's model for 34,149 candidates and K:
T(N nodes x c cores) = fixed + F x score / (N c) + K x (process + answer) / (N c) + K x writer.
Timings on this shared 2-core machine are noisy: read them as orders of magnitude.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import psutil

VERSION = "v1.0-trainval"
TRAINVAL_KEYFRAMES = 34_149

_BUILD = r"""
import hashlib, json, sys, time
t0 = time.perf_counter()
from moral_bench.builders import build, worker
dataroot, version, out, frames, workers, engine, index_dir = sys.argv[1:8]
passes = {}
def timed(cls):
    inner = cls.imap
    def imap(self, method, items, desc):
        start, before = time.perf_counter(), passes.get(method, 0.0)
        for item in inner(self, method, items, desc):  # until the consumer took the last item
            yield item
            passes[method] = before + time.perf_counter() - start
    cls.imap = imap
timed(worker.LocalRunner)
write = build._write_frame
def write_frame(*args):  # the driver's shard writer: the part of a frame that stays serial
    start = time.perf_counter()
    write(*args)
    passes["write"] = passes.get("write", 0.0) + time.perf_counter() - start
build._write_frame = write_frame
if engine == "ray":
    from moral_bench.builders import engine_ray
    timed(engine_ray.RayRunner)
report = build.build_dataset(dataroot, version, out, frames=int(frames), workers=int(workers), engine=engine,
                             progress=False, index_dir=index_dir or None)
print(json.dumps({"seconds": time.perf_counter() - t0, "passes": passes, "frames": sum(report.frames.values()),
                  "candidates": report.candidates, "manifest_sha256": report.manifest_sha256}))
"""

_INDEX = r"""
import json, sys, time
t0 = time.perf_counter()
from moral_bench.builders import source_index
dataroot, version, parent = sys.argv[1:4]
key_start = time.perf_counter()
key = source_index.source_key(dataroot, version)
key_s = time.perf_counter() - key_start
path = source_index.ensure_index(dataroot, version, parent)
size = sum(p.stat().st_size for p in path.iterdir())
print(json.dumps({"seconds": time.perf_counter() - t0, "key_s": key_s, "path": str(path), "bytes": size}))
"""

_READY = r"""
import json, sys, time
t0 = time.perf_counter()
from moral_bench.builders import worker
from moral_bench.builders import source_index
dataroot, version, index_dir = sys.argv[1:4]
imported = time.perf_counter()
source = source_index.open_index(dataroot, version, index_dir)
opened = time.perf_counter()
init = worker.WorkerInit(dataroot, version, "template", {"seed": 0}, 0, "/tmp", {}, index_dir=index_dir)
worker.init_worker(init)
ready = time.perf_counter()
frame = source.frame(source.sample_tokens()[len(source.sample_tokens()) // 2])
first = time.perf_counter()
print(json.dumps({"imports_s": imported - t0, "open_index_s": opened - imported, "ready_s": ready - t0,
                  "first_frame_s": first - ready, "objects": len(frame.objects)}))
"""

_DEVKIT = r"""
import json, sys, time
t0 = time.perf_counter()
from moral_bench.builders import extract
source = extract.open_source(sys.argv[1], sys.argv[2])
loaded = time.perf_counter()
frame = source.frame(source.sample_tokens()[len(source.sample_tokens()) // 2])
print(json.dumps({"load_s": loaded - t0, "first_frame_s": time.perf_counter() - loaded}))
"""


def _pss(p: psutil.Process) -> int:
    with contextlib.suppress(psutil.Error, AttributeError):
        return p.memory_full_info().pss
    return 0


def _is_actor(p: psutil.Process) -> bool:
    with contextlib.suppress(psutil.Error):
        line = " ".join(p.cmdline())
        return "MapWorker" in line or "_FrameActor" in line
    return False


def run(script: str, *args: str) -> dict:
    """`script` in a fresh interpreter, its process tree's PSS sampled every 0.5 s: its printed
    JSON plus wall_s, peak_tree_pss_mb, peak_process_pss_mb (the largest child: a forked worker
    or any Ray process) and peak_actor_pss_mb (the largest Ray Data actor; 0 without Ray)."""
    start = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, "-c", script, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    proc = psutil.Process(child.pid)
    tree = worker = actor = 0
    while child.poll() is None:
        with contextlib.suppress(psutil.Error):
            sizes = [(p, _pss(p)) for p in [proc, *proc.children(recursive=True)]]
            tree = max(tree, sum(s for _, s in sizes))
            worker = max([worker] + [s for p, s in sizes[1:]])
            actor = max([actor] + [s for p, s in sizes[1:] if _is_actor(p)])
        time.sleep(0.5)
    stdout, stderr = child.communicate()
    if child.returncode != 0:
        raise SystemExit(f"failed: {args}\n{stderr[-4000:]}")
    result = json.loads(stdout.strip().splitlines()[-1])
    mb = 2**20
    result.update(wall_s=time.perf_counter() - start, peak_tree_pss_mb=tree / mb,
                  peak_process_pss_mb=worker / mb, peak_actor_pss_mb=actor / mb)  # fmt: skip
    return result


def ensure_source(dataroot: Path, scenes: int) -> None:
    if (dataroot / VERSION / "scene.json").is_file():
        print(f"source: {dataroot} (kept from an earlier run)")
        return
    from moral_bench.builders.synth_trainval import TRAINVAL_ANNOTATIONS, TRAINVAL_SCENES, write_trainval

    annotations = round(TRAINVAL_ANNOTATIONS * scenes / TRAINVAL_SCENES)  # trainval's per keyframe
    report = write_trainval(dataroot, scenes=scenes, annotations=annotations, progress=False)
    disk = subprocess.run(["du", "-sb", str(dataroot)], capture_output=True, text=True).stdout.split()[0]
    print(
        f"source: {report.scenes} scenes, {report.keyframes} keyframes, {report.sample_data} sample_data "
        f"(and as many ego_pose), {report.annotations} annotations, {report.instances} instances, "
        f"{report.links} links; tables {report.table_bytes / 1e9:.2f} GB, on disk {int(disk) / 1e9:.2f} GB; "
        f"written in {report.seconds:.0f} s"
    )


def print_model(builds: dict[str, dict], index_s: float, frames: int) -> None:
    """docs/scale.md's model from the runs: per keyframe, the core-seconds of each pass (a local
    1-worker build, or a Ray build's actors: pass seconds x actors) spread over the cores; the
    driver's shard writer (timed apart) does not; the fixed part is the index and the start-up."""
    lines = []
    for name, b in builds.items():
        engine, workers = name.split(":")[:2]
        if not (engine == "ray" or workers == "1"):
            continue
        w = int(workers)
        per = {
            m: b["passes"].get(m, 0.0) * w / (b["candidates"] if m == "score" else b["frames"])
            for m in ("score", "process", "answer_rows")
        }
        s_write = b["passes"].get("write", 0.0) / b["frames"]
        per["answer_rows"] = max(0.0, per["answer_rows"] - s_write * w)
        fixed = index_s + max(0.0, b["seconds"] - sum(v for k, v in b["passes"].items() if k != "write"))
        lines.append((engine, per, s_write, fixed))
        print(f"\n{name}: core-ms per keyframe: score {1000 * per['score']:.2f}, process {1000 * per['process']:.2f}, "
              f"answer {1000 * per['answer_rows']:.2f}; driver's writer {1000 * s_write:.2f} ms a frame; "
              f"fixed {fixed:.0f} s (index {index_s:.0f} s + start-up and card)")  # fmt: skip
    print(f"\nprojection for {TRAINVAL_KEYFRAMES} candidates and K = {frames}: "
          "T = fixed + F x score / cores + K x (process + answer) / cores + K x writer")  # fmt: skip
    print(
        f"  {'engine':>6} {'nodes x cores':>14} {'score s':>8} {'process s':>10} {'answer+write s':>15} {'total s':>8}"
    )
    for engine, per, s_write, fixed in lines:
        for nodes, cores in ((1, 2), (1, 16)) if engine == "local" else ((1, 16), (4, 16)):
            n = nodes * cores
            score = TRAINVAL_KEYFRAMES * per["score"] / n
            process = frames * per["process"] / n
            answer = frames * (per["answer_rows"] / n + s_write)
            total = fixed + score + process + answer
            print(
                f"  {engine:>6} {f'{nodes} x {cores}':>14} {score:8.0f} {process:10.0f} {answer:15.0f} {total:8.0f}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataroot", type=Path, required=True)
    ap.add_argument("--scenes", type=int, default=850, help="a multiple of 10 up to 850 (synth_trainval)")
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--runs", nargs="+", default=["local:1", "local:2", "ray:2"])
    ap.add_argument(
        "--work", type=Path, default=None, help="folder for the index and builds (default: beside --dataroot)"
    )
    ap.add_argument("--no-devkit", action="store_true", help="skip the devkit load")
    args = ap.parse_args()
    ensure_source(args.dataroot, args.scenes)
    work = args.work or args.dataroot.parent / f"{args.dataroot.name}-bench"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    idx = run(_INDEX, str(args.dataroot), VERSION, str(work / "index"))
    print(f"index: {idx['seconds']:.1f} s (of it the key, sha256 of the tables: {idx['key_s']:.1f} s), "
          f"{idx['bytes'] / 1e6:.0f} MB, peak tree PSS {idx['peak_tree_pss_mb']:.0f} MB")  # fmt: skip
    ready = run(_READY, str(args.dataroot), VERSION, idx["path"])
    print(f"worker start (fresh interpreter): imports {ready['imports_s']:.2f} s, open_index {ready['open_index_s']:.3f} s, "
          f"ready (init_worker) {ready['ready_s']:.2f} s, first frame {ready['first_frame_s']:.3f} s, "
          f"peak PSS {ready['peak_tree_pss_mb']:.0f} MB")  # fmt: skip
    if not args.no_devkit:
        dev = run(_DEVKIT, str(args.dataroot), VERSION)
        print(f"devkit: load {dev['load_s']:.1f} s, first frame {dev['first_frame_s']:.3f} s, "
              f"peak PSS {dev['peak_tree_pss_mb']:.0f} MB (one process)")  # fmt: skip
    builds = {}
    print(f"\n{'run':>14} {'K':>6} {'wall s':>7} {'score':>7} {'process':>8} {'answer':>7} "
          f"{'tree PSS':>9} {'worker/actor':>13}  manifest")  # fmt: skip
    for spec in args.runs:
        engine, workers, *frames = spec.split(":")
        k = int(frames[0]) if frames else args.frames
        out = work / f"build-{engine}-{workers}-{k}"
        b = run(_BUILD, str(args.dataroot), VERSION, str(out), str(k), workers, engine, str(work / "index"))
        builds[spec] = b
        per = b["peak_actor_pss_mb"] if engine == "ray" else b["peak_process_pss_mb"]
        ps = b["passes"]
        print(f"{spec:>14} {b['frames']:>6} {b['seconds']:7.0f} {ps.get('score', 0):7.0f} {ps.get('process', 0):8.0f} "
              f"{ps.get('answer_rows', 0):7.0f} {b['peak_tree_pss_mb']:7.0f} MB {per:10.0f} MB  "
              f"{b['manifest_sha256'][:16]}")  # fmt: skip
        shutil.rmtree(out, ignore_errors=True)
    by_k: dict[int, set] = {}
    for b in builds.values():
        by_k.setdefault(b["frames"], set()).add(b["manifest_sha256"])
    print("same manifest for every build of one K:", all(len(v) == 1 for v in by_k.values()))
    print_model(builds, idx["seconds"], args.frames)


if __name__ == "__main__":
    main()
