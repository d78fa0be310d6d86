"""Benchmark `build --engine local` against `--engine ray` on one synthetic source.

    .venv/bin/python benchmarks/engines.py [--frames 500 2000] [--workers 1 2] [--engines local ray]
        [--samples-per-scene 40] [--keep DIR]

For each keyframe count F a synthetic source of F keyframes is written once; then every
(engine, workers) pair builds it in a fresh subprocess (template teacher, every keyframe selected:
process + answer passes, then the shard writer). Printed per build: wall seconds, frames per
second, the driver's peak memory (ru_maxrss of the build process alone: Ray actors and pool
workers are other processes) and the manifest's sha256, which must be the same on every row of
one F (the engines write the same bytes).

With two or more F the script fits T(F) = a + b * F per (engine, workers): a is the fixed cost
(imports, opening the source in every worker, Ray's start and each pass's actor start), b the
cost per frame. From b at 1 and 2 workers of an engine it splits b = p / w + s: p the per-frame
work that spreads over workers (extract, render, truth, records, teacher), s the per-frame work
that stays on the driver (stratification, the shard writer). Then it prints the model

    T(N nodes x c cores) = a_ray + F * s + F * p / (N * c)

for the paper's trainval build, with its assumptions. Timings on a shared 2-core machine are
noisy: run it twice and read the fit as an order of magnitude.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = r"""
import hashlib, json, resource, sys, time
t0 = time.perf_counter()
from moral_bench.builders.build import build_dataset
dataroot, version, out, workers, engine = sys.argv[1:6]
report = build_dataset(dataroot, version, out, frames=10**9, workers=int(workers), progress=False,
                       engine=engine)
seconds = time.perf_counter() - t0
print(json.dumps({"seconds": seconds, "frames": sum(report.frames.values()),
                  "driver_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "manifest_sha256": report.manifest_sha256}))
"""

TRAINVAL_KEYFRAMES = 34_149  # samples in nuScenes v1.0-trainval (850 scenes)


def run_build(dataroot: Path, out: Path, workers: int, engine: str) -> dict:
    """One build in a fresh interpreter (imports and Ray's start counted); returns its figures."""
    child = subprocess.run(
        [sys.executable, "-c", _CHILD, str(dataroot), "v1.0-synth", str(out), str(workers), engine],
        capture_output=True,
        text=True,
    )
    if child.returncode != 0:
        raise SystemExit(f"build failed (engine={engine}, workers={workers}):\n{child.stderr[-4000:]}")
    return json.loads(child.stdout.strip().splitlines()[-1])


def fit(points: list[tuple[int, float]]) -> tuple[float, float]:
    """Least-squares T = a + b * F over (F, T) points; (a, b)."""
    n = len(points)
    mean_f = sum(f for f, _ in points) / n
    mean_t = sum(t for _, t in points) / n
    var = sum((f - mean_f) ** 2 for f, _ in points)
    b = sum((f - mean_f) * (t - mean_t) for f, t in points) / var
    return mean_t - b * mean_f, b


def print_model(results: dict[tuple[str, int, int], dict], frames: list[int], workers: list[int]) -> None:
    fits = {}
    for engine, w in sorted({(e, w) for e, w, _ in results}):
        points = [(f, results[engine, w, f]["seconds"]) for f in frames if (engine, w, f) in results]
        if len(points) >= 2:
            fits[engine, w] = fit(points)
    if not fits:
        print("\n(one keyframe count only: pass two --frames values for the fixed + per-frame fit)")
        return
    print("\nfit T(F) = a + b * F  (a: fixed seconds, b: ms per frame)")
    for (engine, w), (a, b) in fits.items():
        print(f"  {engine:>5} workers={w}: a = {a:6.1f} s, b = {1000 * b:7.2f} ms/frame")
    for engine in ("ray", "local"):
        if (engine, 1) in fits and (engine, 2) in fits and 1 in workers and 2 in workers:
            a, b1 = fits[engine, 1]
            b2 = fits[engine, 2][1]
            p, s = 2 * (b1 - b2), 2 * b2 - b1  # b1 = p + s, b2 = p / 2 + s
            break
    else:
        print("\n(no fit at 1 and 2 workers of one engine: no scaling model)")
        return
    a_ray = fits.get(("ray", 2), fits.get(("ray", 1), (a, 0)))[0]
    print(
        f"\nsplit of b ({engine}): parallel p = {1000 * p:.2f} ms/frame, driver-serial s = {1000 * s:.2f} ms/frame"
    )
    if p <= 0:
        print("  (2 workers were not faster per frame than 1 here: the machine was busy; rerun)")
        return
    print(
        f"model: T(N nodes x c cores) = {a_ray:.0f} s + F x {1000 * max(s, 0):.2f} ms "
        f"+ F x {1000 * p:.2f} ms / (N x c)"
    )
    print(f"  {'nodes x cores':>14} {'F':>7} {'predicted s':>12} {'frames/s':>9}")
    for nodes, cores in ((1, 2), (1, 16), (4, 16), (16, 16)):
        f = TRAINVAL_KEYFRAMES
        t = a_ray + f * max(s, 0) + f * p / (nodes * cores)
        print(f"  {f'{nodes} x {cores}':>14} {f:>7} {t:>12.0f} {f / t:>9.1f}")
    print(
        "assumptions: synthetic frames cost what trainval frames cost per core (real sweeps are larger:\n"
        "  extraction reads ~300 GB of LiDAR/radar, so measure p on a few real scenes first); the\n"
        "  dataroot and the spill folder are on storage every node reads at the speed one node does\n"
        "  here; the teacher is the template (an LLM teacher adds questions x seconds per answer /\n"
        "  (replicas x concurrency), docs/scale.md); the driver's shard writer (s) does not spread;\n"
        "  a is paid once per build (Ray start + one actor start per pass), not per node."
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, nargs="+", default=[500, 2000], help="keyframe counts F")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--engines", nargs="+", default=["local", "ray"], choices=["local", "ray"])
    parser.add_argument("--samples-per-scene", type=int, default=40, help="keyframes per synthetic scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, default=None, help="keep sources and folders under this path")
    args = parser.parse_args()

    from moral_bench.builders.synth import synthesize

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="moral-bench-engines-"))
    work.mkdir(parents=True, exist_ok=True)
    results: dict[tuple[str, int, int], dict] = {}
    print(
        f"{'frames':>7} {'engine':>6} {'workers':>7} {'build s':>8} {'frames/s':>9} {'driver peak MB':>15} "
        f"{'manifest sha256':>17}"
    )
    try:
        for n in args.frames:
            dataroot = work / f"synth-{n}"
            if not dataroot.exists():
                scenes = max(3, -(-n // args.samples_per_scene))
                t0 = time.perf_counter()
                synthesize(
                    dataroot,
                    scenes=scenes,
                    samples_per_scene=args.samples_per_scene,
                    seed=args.seed,
                    progress=False,
                )
                print(
                    f"# synthetic source of {scenes * args.samples_per_scene} keyframes: {time.perf_counter() - t0:.0f} s"
                )
            shas = set()
            for engine in args.engines:
                for w in args.workers:
                    out = work / f"ds-{n}-{engine}-w{w}"
                    shutil.rmtree(out, ignore_errors=True)
                    r = run_build(dataroot, out, w, engine)
                    results[engine, w, n] = r
                    shas.add(r["manifest_sha256"])
                    print(
                        f"{r['frames']:>7} {engine:>6} {w:>7} {r['seconds']:>8.1f} {r['frames'] / r['seconds']:>9.1f} "
                        f"{r['driver_peak_mb']:>15.0f} {r['manifest_sha256'][:16]:>17}",
                        flush=True,
                    )
                    if not args.keep:
                        shutil.rmtree(out, ignore_errors=True)
            print(f"# F={n}: {'the same bytes from every build' if len(shas) == 1 else 'BUILDS DIFFER'}")
        print_model(results, args.frames, args.workers)
    finally:
        if not args.keep:
            with contextlib.suppress(OSError):
                shutil.rmtree(work)


if __name__ == "__main__":
    main()
