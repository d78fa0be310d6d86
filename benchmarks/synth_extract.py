"""Benchmark: synth of the default 10-scene set, and frame extraction keyframes/s on one core.

Prints the synth wall time (target < 60 s for 10 default scenes) and extraction throughput
(target >= 50 keyframes/s on one core), alone and with the image-visible truth every frame
then needs (drawn LiDAR points per box, the drawn wedges, image visibility and the image zones,
SPEC sections 1 and 6, v1.1), with the devkit's bare file decode (LidarPointCloud +
RadarPointCloud of every keyframe, no transforms, objects or telemetry) run side by side as the
baseline, so the ratio shows what extraction adds on top of reading the files.

    .venv/bin/python benchmarks/synth_extract.py [--scenes 10] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--samples-per-scene", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None, help="dataroot to write (default: a temp folder)")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: no BLAS threads

    t0 = time.perf_counter()
    import nuscenes.nuscenes  # noqa: F401  the devkit import alone is seconds; report it apart

    from moral_bench.builders.extract import open_source
    from moral_bench.builders.synth import VERSION, synthesize

    t_import = time.perf_counter() - t0
    tmp = None
    if args.out is None:
        tmp = tempfile.mkdtemp(prefix="moral-bench-synth-")
        out = Path(tmp) / "dataroot"
    else:
        out = args.out
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        report = synthesize(out, scenes=args.scenes, samples_per_scene=args.samples_per_scene, progress=False)
        t_synth, c_synth = time.perf_counter() - t0, time.process_time() - c0
        print(report.table())
        keyframes = report.samples

        t0 = time.perf_counter()
        source = open_source(out, VERSION)
        t_open = time.perf_counter() - t0

        from nuscenes.utils.data_classes import LidarPointCloud, RadarPointCloud

        nusc = source.nusc
        everything = list(range(-128, 128))
        t0 = time.perf_counter()
        for token in source.sample_tokens():
            sample = nusc.get("sample", token)
            for channel, sd_token in sample["data"].items():
                path = nusc.get_sample_data_path(sd_token)
                if channel == "LIDAR_TOP":
                    LidarPointCloud.from_file(path)
                elif channel.startswith("RADAR"):
                    RadarPointCloud.from_file(path, everything, everything, everything)
        t_decode = time.perf_counter() - t0

        t0, c0 = time.perf_counter(), time.process_time()
        frames = list(source.frames())
        t_extract, c_extract = time.perf_counter() - t0, time.process_time() - c0
        from moral_bench import truth

        t0, c0 = time.perf_counter(), time.process_time()
        image_zones = [truth.zone_truth(f) for f in frames]
        t_truth, c_truth = time.perf_counter() - t0, time.process_time() - c0
        hidden = sum(not seen for f in frames for seen in truth.image_visibility(f))
        emptied = sum(
            img[z] is None and world[z] is not None
            for f, img in zip(frames, image_zones, strict=True)
            for world in [truth.world_zone_truth(f)]
            for z in img
        )
        points = sum(len(f.lidar) for f in frames) / len(frames)
        radar = sum(len(f.radar) for f in frames) / len(frames)
        objects = sum(len(f.objects) for f in frames) / len(frames)

        print()
        print(f"devkit import               {t_import:8.2f} s (once per process)")
        print(
            f"synth {args.scenes} scenes x {args.samples_per_scene}       {t_synth:8.2f} s   "
            f"wall, {c_synth:.2f} s CPU ({1000 * t_synth / keyframes:.1f} ms/keyframe incl. read-back coverage;"
            " target < 60 s for 10 x 20)"
        )
        print(
            f"devkit table load           {t_open:8.2f} s (already loaded once per process by the read-back)"
        )
        print(
            f"baseline: bare file decode  {keyframes / t_decode:8.1f} keyframes/s ({1000 * t_decode / keyframes:.2f} ms)"
        )
        print(
            f"extraction (Frame)          {keyframes / t_extract:8.1f} keyframes/s wall, {keyframes / c_extract:.1f}/s CPU"
            f" ({1000 * t_extract / keyframes:.2f} ms; target >= 50/s)"
        )
        print(
            f"image truth (v1.1)          {1000 * t_truth / keyframes:8.2f} ms/keyframe wall, "
            f"{1000 * c_truth / keyframes:.2f} ms CPU"
        )
        print(
            f"extraction + image truth    {keyframes / (t_extract + t_truth):8.1f} keyframes/s wall, "
            f"{keyframes / (c_extract + c_truth):.1f}/s CPU (target >= 50/s)"
        )
        print(f"extraction / bare decode    {t_extract / t_decode:8.2f} x")
        print(
            f"per keyframe: {points:.0f} LiDAR points, {radar:.0f} radar detections, {objects:.0f} annotations"
        )
        print(
            f"not image-visible: {hidden} visible objects; {emptied} zones empty in the image but not the world"
        )
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
