"""Renderer v1 cost per frame: the BEV painter and the PNG encoders side by side, in one run.

    .venv/bin/python benchmarks/render.py [--frames 20] [--points 34000] [--radar 100] [--repeat 3]
        [--dataroot D --version V | --synth-scenes 2] [--keyframes 40] [--reference-frames 4]

Prints, in one run and on one core (OpenCV and BLAS pinned to one thread), on synthetic
in-process Frames with about 34,000 LiDAR points and 100 radar detections (a nuScenes
LIDAR_TOP sweep is ~34k points):
  1. PNG encoders on the same BEV images: the encoder before (OpenCV / libpng, compression 3,
     kept below as `opencv_png`, the reference), `moral_bench.render.encode_png` (zlib-ng level 3,
     filter Up), the filter choice (None / Sub / Up) and levels on zlib-ng, and the candidates
     ISA-L (`isal`), libdeflate (`deflate`) and stdlib zlib with the same PNG writer. Each row:
     CPU ms per image, bytes, and the ratios against OpenCV; every output is decoded (Pillow) and
     compared with the pixels. A candidate whose package is not installed is listed as skipped
     (`pip install isal==1.9.1 deflate==0.9.0` into a scratch --target and PYTHONPATH to see it);
  2. render_bev, and a devkit-style matplotlib scatter of the same points at the same size
     (896 x 896 px, 2 x 2 px square markers coloured by band, Agg canvas), without and with PNG;
  3. extract + render + encode per keyframe through builders.extract on a real dataroot
     (--dataroot/--version) or on a fresh `moral-bench synth` dataroot, each step timed, with
     the OpenCV encoder's total beside it.
Targets (the build's PNG encoding was a third of its time): encode <= 5 ms per 896 x 896 BEV, files <= 1.10 x OpenCV level 3, decoded
pixels identical; extract + render + encode <= 12 ms per keyframe. All judged on CPU time of this
one-thread process (time.process_time, the best of --repeat runs per image), which a shared
machine's contention inflates least; the mean over images is printed.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.metadata
import io
import math
import os
import statistics
import sys
import tempfile
import time
import zlib

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from moral_bench import render  # noqa: E402
from moral_bench.records import Frame, RadarDetection, Telemetry  # noqa: E402
from moral_bench.spec import RADAR_CHANNELS, RENDERER_V1  # noqa: E402

cv2.setNumThreads(1)
R = RENDERER_V1


def synthetic_frame(rng: np.random.Generator, n_points: int, n_radar: int, index: int) -> Frame:
    """A street-like sweep: ground returns (mostly below the z filter), two facades, parked and
    moving car clusters, clutter; radar returns on the cars plus noise, 70% reliable."""
    n_ground = int(n_points * 0.35)
    n_facade = int(n_points * 0.3)
    n_cars = int(n_points * 0.2)
    n_clutter = n_points - n_ground - n_facade - n_cars
    r = np.sqrt(rng.uniform(1.0, 60.0**2, n_ground))
    theta = rng.uniform(-math.pi, math.pi, n_ground)
    ground = np.column_stack([r * np.cos(theta), r * np.sin(theta), rng.normal(0.0, 0.08, n_ground)])
    side = rng.choice([-12.0, 14.0], n_facade)
    facade = np.column_stack(
        [rng.uniform(-60, 60, n_facade), side + rng.normal(0, 0.15, n_facade), rng.uniform(0, 4, n_facade)]
    )
    centres = np.column_stack([rng.uniform(-45, 45, 12), rng.choice([-3.1, 0.0, 3.5, 7.0], 12)])
    which = rng.integers(0, len(centres), n_cars)
    cars = np.column_stack(
        [
            centres[which, 0] + rng.uniform(-2.25, 2.25, n_cars),
            centres[which, 1] + rng.uniform(-0.9, 0.9, n_cars),
            rng.uniform(0.0, 1.7, n_cars),
        ]
    )
    clutter = np.column_stack(
        [rng.uniform(-55, 55, n_clutter), rng.uniform(-55, 55, n_clutter), rng.uniform(-0.5, 4.0, n_clutter)]
    )
    lidar = np.vstack([ground, facade, cars, clutter]).astype(np.float32)
    radar = []
    for k in range(n_radar):
        if k < n_radar // 2:
            cx, cy = centres[k % len(centres)]
            x, y = cx + rng.normal(0, 1.0), cy + rng.normal(0, 0.5)
            vx, vy = rng.choice([0.0, 4.0, 9.0, -6.0]) + rng.normal(0, 0.3), rng.normal(0, 0.3)
        else:
            x, y = rng.uniform(-50, 50, 2)
            vx, vy = rng.normal(0, 3.0, 2)
        reliable = rng.random() < 0.7
        radar.append(
            RadarDetection(
                RADAR_CHANNELS[k % len(RADAR_CHANNELS)],
                float(x),
                float(y),
                float(vx),
                float(vy),
                0,
                0 if reliable else 1,
                3,
                1,
            )
        )
    return Frame(
        sample_token=f"bench-{index:04d}",
        scene="scene-bench",
        timestamp_us=index * 500_000,
        telemetry=Telemetry(6.0, 0.0, 0.0, 0.0, "can_bus"),
        lidar=lidar,
        radar=tuple(radar),
        objects=(),
    )


def matplotlib_scatter(frame: Frame, encode: bool) -> np.ndarray | bytes:
    """Devkit-style BEV: a fresh figure per frame, a square-marker scatter of the kept points
    coloured by band, drawn on an 896 x 896 px Agg canvas (2 px markers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u, v, band = render.lidar_pixels(frame.lidar)
    colours = np.asarray(RENDERER_V1.band_rgb, dtype=np.float64)[band] / 255.0
    dpi = 100
    fig = plt.figure(figsize=(RENDERER_V1.size_px / dpi, RENDERER_V1.size_px / dpi), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_facecolor("black")
    ax.set_xlim(0, RENDERER_V1.size_px)
    ax.set_ylim(RENDERER_V1.size_px, 0)
    ax.axis("off")
    marker_pt = RENDERER_V1.point_block_px * 72.0 / dpi
    ax.scatter(u + 1.0, v + 1.0, s=marker_pt**2, c=colours, marker="s", linewidths=0)
    if encode:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, facecolor="black")
        plt.close(fig)
        return buf.getvalue()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    plt.close(fig)
    return image


def keyframe_source(args) -> tuple[object, str]:
    """A Source to time extraction on: the named dataroot, or a fresh synthetic one."""
    try:
        from moral_bench.builders.extract import open_source
    except ImportError as exc:
        return None, f"builders/extract.py is missing ({exc})"
    if args.dataroot:
        return open_source(args.dataroot, args.version), f"{args.dataroot} ({args.version})"
    from pathlib import Path

    from moral_bench.builders.synth import VERSION, synthesize

    root = Path(args.workdir) / "synth"
    synthesize(root, scenes=args.synth_scenes, seed=args.seed, progress=False)
    return open_source(root, VERSION), f"synth --scenes {args.synth_scenes} --seed {args.seed} ({root})"


# --- the encoder before (the baseline reference, not in the package) --------------------------------


def opencv_png(image: np.ndarray) -> bytes:
    """encode_png before zlib-ng: OpenCV / libpng, compression level 3 (libpng picks a filter per row)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("OpenCV failed to encode")
    return buf.tobytes()


# --- candidate encoders: the package's PNG writer around other filters and deflates ---------------


def scanlines_none(image: np.ndarray) -> np.ndarray:
    """PNG filter 0 (None) on every row: the row bytes behind a zero filter byte."""
    height = image.shape[0]
    lines = np.empty((height, image[0].size + 1), dtype=np.uint8)
    lines[:, 0] = 0
    lines[:, 1:] = image.reshape(height, -1)
    return lines


def scanlines_sub(image: np.ndarray) -> np.ndarray:
    """PNG filter 1 (Sub) on every row: each byte minus the byte one pixel (3 bytes) to its left."""
    height = image.shape[0]
    rows = image.reshape(height, -1)
    lines = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    lines[:, 0] = 1
    lines[:, 1:4] = rows[:, :3]
    np.subtract(rows[:, 3:], rows[:, :-3], out=lines[:, 4:])
    return lines


def png_with(deflate, scanlines=render.png_scanlines):
    """An encoder: `scanlines(image)` deflated by `deflate(bytes-like) -> zlib stream`, in the
    package's PNG container (signature, IHDR, one IDAT, IEND)."""

    def encode(image: np.ndarray) -> bytes:
        height, width = image.shape[:2]
        header = render.struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
        idat = deflate(scanlines(image))
        return b"".join(
            (
                render.PNG_SIGNATURE,
                render._png_chunk(b"IHDR", header),
                render._png_chunk(b"IDAT", idat),
                render._png_chunk(b"IEND", b""),
            )
        )

    return encode


def encoders() -> list[tuple[str, object]]:
    """(name, encode or the reason it is skipped), the reference first, the package's second."""
    from zlib_ng import zlib_ng as zng

    out: list[tuple[str, object]] = [
        ("OpenCV 4.x / libpng, level 3 (before)", opencv_png),
        (f"encode_png: zlib-ng {zng.ZLIBNG_VERSION} level 3, Up", render.encode_png),
        ("zlib-ng level 3, filter None", png_with(lambda b: zng.compress(b, 3), scanlines_none)),
        ("zlib-ng level 3, filter Sub", png_with(lambda b: zng.compress(b, 3), scanlines_sub)),
        ("zlib-ng level 1, Up", png_with(lambda b: zng.compress(b, 1))),
        ("zlib-ng level 2, Up", png_with(lambda b: zng.compress(b, 2))),
        ("zlib-ng level 6, Up", png_with(lambda b: zng.compress(b, 6))),
        (f"stdlib zlib {zlib.ZLIB_RUNTIME_VERSION} level 3, Up", png_with(lambda b: zlib.compress(b, 3))),
    ]
    try:
        isal_zlib = importlib.import_module("isal.isal_zlib")
        version = importlib.import_module("isal").__version__
        for level in (1, 2):
            out.append(
                (
                    f"ISA-L (isal {version}) level {level}, Up",
                    png_with(at_level(isal_zlib.compress, level)),
                )
            )
    except ImportError:
        out.append(("ISA-L (isal)", "skipped: isal not installed"))
    try:
        libdeflate = importlib.import_module("deflate")
        version = importlib.metadata.version("deflate")
        for level in (3, 6):
            out.append(
                (
                    f"libdeflate (deflate {version}) level {level}, Up",
                    png_with(at_level(libdeflate.zlib_compress, level)),
                )
            )
    except ImportError:
        out.append(("libdeflate (deflate)", "skipped: deflate not installed"))
    return out


def at_level(compress, level: int):
    """compress(data, level) as a one-argument deflate."""
    return lambda data: compress(data, level)


def best_cpu_ms(fn, item, repeat: int) -> float:
    """The least CPU milliseconds of `repeat` calls of fn(item)."""
    best = math.inf
    for _ in range(repeat):
        cpu = time.process_time()
        fn(item)
        best = min(best, time.process_time() - cpu)
    return best * 1000.0


def decode_rgb(png: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(png)) as image:
        return np.asarray(image.convert("RGB"))


def compare_encoders(images: list[np.ndarray], repeat: int) -> float:
    """Section 1. Returns encode_png's mean CPU ms."""
    table = encoders()
    runnable = [(name, fn) for name, fn in table if callable(fn)]
    times = {name: [] for name, _ in runnable}
    sizes = {name: [] for name, _ in runnable}
    lossless = dict.fromkeys(times, True)
    for image in images:  # interleaved, so a load change on the shared machine hits every encoder
        for name, fn in runnable:
            times[name].append(best_cpu_ms(fn, image, repeat))
            png = fn(image)
            sizes[name].append(len(png))
            lossless[name] &= bool(np.array_equal(decode_rgb(png), image))
    ref_name = runnable[0][0]
    ref_ms, ref_size = statistics.fmean(times[ref_name]), statistics.fmean(sizes[ref_name])
    print(f"1. PNG encoders, {len(images)} BEV images, CPU ms per image (best of {repeat}), mean bytes:")
    print(f"  {'encoder':<44} {'CPU ms':>8} {'bytes':>9} {'speed x':>8} {'size x':>7}  decoded == pixels")
    for name, fn in table:
        if not callable(fn):
            print(f"  {name:<44} {fn}")
            continue
        ms, size = statistics.fmean(times[name]), statistics.fmean(sizes[name])
        print(
            f"  {name:<44} {ms:8.2f} {size:9.0f} {ref_ms / ms:8.1f} {size / ref_size:7.3f}  "
            f"{'yes' if lossless[name] else 'NO'}"
        )
    ours = runnable[1][0]
    ms, size = statistics.fmean(times[ours]), statistics.fmean(sizes[ours])
    print(
        f"  targets: encode_png <= 5 ms: {ms:.2f} ms ({'met' if ms <= 5 else 'MISSED'}); "
        f"size <= 1.10 x OpenCV: {size / ref_size:.3f} ({'met' if size <= 1.10 * ref_size else 'MISSED'}); "
        f"lossless: {'met' if lossless[ours] else 'MISSED'}"
    )
    return ms


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--points", type=int, default=34_000)
    parser.add_argument("--radar", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=3, help="runs per image; the least CPU time counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference-frames", type=int, default=4, help="matplotlib frames (slow)")
    parser.add_argument("--dataroot")
    parser.add_argument("--version", default="v1.0-mini")
    parser.add_argument("--synth-scenes", type=int, default=2)
    parser.add_argument("--keyframes", type=int, default=40)
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    frames = [synthetic_frame(rng, args.points, args.radar, i) for i in range(args.frames)]
    drawn = statistics.fmean(len(render.drawn_wedges(f)) for f in frames)
    kept = statistics.fmean(len(render.lidar_pixels(f.lidar)[0]) for f in frames)
    print(
        f"renderer v{R.version}, OpenCV {cv2.__version__}, numpy {np.__version__}, one thread; "
        f"{args.frames} synthetic frames: {args.points} LiDAR points ({kept:.0f} kept), "
        f"{args.radar} radar detections ({drawn:.0f} drawn)"
    )
    for f in frames[:3]:  # warm caches and imports
        render.encode_png(render.render_bev(f))
        opencv_png(render.render_bev(f))
    images = [render.render_bev(f) for f in frames]
    encode_ms = compare_encoders(images, args.repeat)

    print("2. render_bev (no encoding), CPU ms per frame:")
    render_ms = statistics.fmean(best_cpu_ms(render.render_bev, f, args.repeat) for f in frames)
    print(f"  {'render_bev':<44} {render_ms:8.2f}")
    ref = frames[: args.reference_frames]
    matplotlib_scatter(ref[0], encode=False)  # import and font cache outside the timing
    mpl_ms = statistics.fmean(best_cpu_ms(lambda f: matplotlib_scatter(f, False), f, 1) for f in ref)
    mpl_png_ms = statistics.fmean(best_cpu_ms(lambda f: matplotlib_scatter(f, True), f, 1) for f in ref)
    print(f"  {'matplotlib scatter (no encoding)':<44} {mpl_ms:8.2f}   ratio {mpl_ms / render_ms:.1f}x")
    print(
        f"  {'matplotlib scatter + savefig PNG':<44} {mpl_png_ms:8.2f}   ratio against render + encode_png "
        f"{mpl_png_ms / (render_ms + encode_ms):.1f}x"
    )

    with tempfile.TemporaryDirectory(prefix="moral-bench-bench-") as workdir:
        args.workdir = workdir
        return time_keyframes(args)


def time_keyframes(args) -> int:
    """Section 3: each keyframe extracted, rendered and encoded, every step timed in CPU ms."""
    source, where = keyframe_source(args)
    if source is None:
        print(f"3. extract + render + encode per keyframe: not measured: {where}")
        return 0
    steps = {
        "extract": [],
        "drawn_wedges": [],
        "render_bev": [],
        "encode_png": [],
        "OpenCV encoder (before)": [],
    }
    points, dets = [], []
    frames_iter = iter(source.frames())
    next(frames_iter, None)  # the first frame pays the devkit's lazy loads
    while len(points) < args.keyframes:
        cpu = time.process_time()
        frame = next(frames_iter, None)
        if frame is None:
            break
        steps["extract"].append((time.process_time() - cpu) * 1000.0)
        cpu = time.process_time()
        wedges = render.drawn_wedges(frame)
        steps["drawn_wedges"].append((time.process_time() - cpu) * 1000.0)
        steps["render_bev"].append(
            best_cpu_ms(functools.partial(render.render_bev, wedges=wedges), frame, args.repeat)
        )
        image = render.render_bev(frame, wedges)
        steps["encode_png"].append(best_cpu_ms(render.encode_png, image, args.repeat))
        steps["OpenCV encoder (before)"].append(best_cpu_ms(opencv_png, image, args.repeat))
        points.append(len(frame.lidar))
        dets.append(len(frame.radar))
    print(
        f"3. keyframes from {where}: {len(points)} keyframes, mean {statistics.fmean(points):.0f} LiDAR points, "
        f"{statistics.fmean(dets):.0f} radar detections; CPU ms per keyframe:"
    )
    mean = {name: statistics.fmean(t) for name, t in steps.items()}
    for name, ms in mean.items():
        print(f"  {name:<44} {ms:8.2f}")
    total = mean["extract"] + mean["drawn_wedges"] + mean["render_bev"] + mean["encode_png"]
    before = total - mean["encode_png"] + mean["OpenCV encoder (before)"]
    print(
        f"  extract + render + encode: {total:.2f} ms (with the OpenCV encoder {before:.2f} ms, "
        f"ratio {before / total:.2f}x); target <= 12 ms: {'met' if total <= 12 else 'MISSED'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
