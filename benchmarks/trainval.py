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

From the passes at 1 and 2 local workers it splits each pass's seconds per keyframe into what
spreads over workers (p) and what stays on the driver (s), b(w) = p / w + s, and prints
docs/scale.md's model T(N nodes x c cores) = a + sum over passes of F_pass x (s + p / (N x c)).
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


def _split(b1: float, b2: float) -> tuple[float, float]:
    """(p, s) from the seconds per keyframe at 1 and 2 workers: b(w) = p / w + s."""
    p, s = 2 * (b1 - b2), 2 * b2 - b1
    return max(p, 0.0), max(s, 0.0)


def print_model(builds: dict[str, dict], index_s: float) -> None:
    one = next((b for k, b in builds.items() if k.startswith("local:1")), None)
    two = next((b for k, b in builds.items() if k.startswith("local:2")), None)
    if one is None or two is None:
        print("\n(no model: the runs need local:1 and local:2)")
        return
    model = {}
    print("\nper keyframe (ms): pass, F, 1 worker, 2 workers -> p (spreads), s (driver)")
    for method in ("score", "process", "answer_rows"):
        counts = [b["candidates"] if method == "score" else b["frames"] for b in (one, two)]
        b1, b2 = (b["passes"].get(method, 0.0) / n for b, n in zip((one, two), counts, strict=True))
        p, s = _split(b1, b2)
        model[method] = (p, s)
        print(
            f"  {method:>11} {counts[1]:>7} {1000 * b1:8.2f} {1000 * b2:8.2f} -> p {1000 * p:7.2f}, s {1000 * s:6.2f}"
        )
    fixed = index_s + max(0.0, two["seconds"] - sum(two["passes"].values()))
    print(f"fixed a = index {index_s:.0f} s + start-up and card {fixed - index_s:.0f} s (the 2-worker build)")
    print(f"  {'nodes x cores':>14} {'score s':>9} {'process s':>10} {'answer s':>9} {'total s':>8}")
    for nodes, cores in ((1, 2), (1, 16), (4, 16)):
        parts = []
        for method, f in (("score", TRAINVAL_KEYFRAMES), ("process", 10_000), ("answer_rows", 10_000)):
            p, s = model[method]
            parts.append(f * (s + p / (nodes * cores)))
        print(
            f"  {f'{nodes} x {cores}':>14} {parts[0]:9.0f} {parts[1]:10.0f} {parts[2]:9.0f} {fixed + sum(parts):8.0f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataroot", type=Path, required=True)
    ap.add_argument("--scenes", type=int, default=850)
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
    print_model(builds, idx["seconds"])


if __name__ == "__main__":
    main()
