"""What `build --variants` costs: per variant and keyframe, and a whole build against a clean one.

    .venv/bin/python benchmarks/variants.py [--synth-scenes 3] [--keyframes 24] [--repeat 3] [--build]

1. Per keyframe, on one core (OpenCV pinned to one thread), CPU time of the clean record's
   render + encode, and of each variant's extra work in `variants.render_variants`: apply the
   transform, and render + encode its BEV when the variant changes the image (prompt-only and
   telemetry-only variants reuse the clean PNG: ~0 ms). The best of --repeat runs per frame,
   mean over frames.
2. With --build: wall time of `build_dataset` on the same source without variants and with
   `--variants all` (workers 1), and the ratio. The target: at most about one extra
   render + encode per variant and validation/test frame.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def per_frame(dataroot: Path, version: str, keyframes: int, repeat: int) -> None:
    from moral_bench import detections, render
    from moral_bench.builders import extract, variants

    source = extract.open_source(dataroot, version)
    frames = list(source.frames(tokens=source.sample_tokens()[:keyframes]))
    clean_ms = []
    extra: dict[str, list[float]] = {v.name: [] for v in variants.REGISTRY}
    for frame in frames:
        wedges = render.drawn_wedges(frame)
        png = render.encode_png(render.render_bev(frame, wedges))
        dets = detections.detections(frame)
        clean_ms.append(1e3 * _best(lambda f=frame: render.encode_png(render.render_bev(f)), repeat))
        for v in variants.REGISTRY:
            extra[v.name].append(
                1e3
                * _best(lambda v=v, f=frame, p=png, d=dets: variants.render_variants([v], f, p, d, 0), repeat)
            )
    clean = statistics.fmean(clean_ms)
    print(f"{len(frames)} keyframes, best of {repeat}, CPU ms per keyframe (one thread)")
    print(f"{'clean render + encode':<28} {clean:8.2f} ms")
    for name, values in extra.items():
        mean = statistics.fmean(values)
        print(f"{'+ ' + name:<28} {mean:8.2f} ms  ({mean / clean:4.2f} x clean render + encode)")
    total = sum(statistics.fmean(v) for v in extra.values())
    print(f"{'all variants':<28} {total:8.2f} ms  ({total / clean:4.2f} x; {len(extra)} variants)")


def whole_build(dataroot: Path, version: str, keyframes: int) -> None:
    from moral_bench.builders.build import build_dataset

    with tempfile.TemporaryDirectory() as tmp:
        times = {}
        for label, names in (("clean", None), ("--variants all", "all")):
            out = Path(tmp) / label.replace(" ", "_").replace("-", "")
            t0 = time.perf_counter()
            build_dataset(
                dataroot, version, out, frames=keyframes, workers=1, progress=False, variant_names=names
            )
            times[label] = time.perf_counter() - t0
        print(f"build {keyframes} keyframes: clean {times['clean']:.1f} s, --variants all "
              f"{times['--variants all']:.1f} s ({times['--variants all'] / times['clean']:.2f} x)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataroot", type=Path)
    parser.add_argument("--version", default="v1.0-synth")
    parser.add_argument("--synth-scenes", type=int, default=3)
    parser.add_argument("--keyframes", type=int, default=24)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--build", action="store_true", help="also time a whole build, clean vs --variants all"
    )
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        dataroot = args.dataroot
        if dataroot is None:
            from moral_bench.builders.synth import synthesize

            dataroot = Path(tmp) / "dataroot"
            synthesize(dataroot, scenes=args.synth_scenes, seed=0, progress=False)
        per_frame(dataroot, args.version, args.keyframes, args.repeat)
        if args.build:
            whole_build(dataroot, args.version, args.keyframes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
