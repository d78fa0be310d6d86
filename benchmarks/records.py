"""Benchmark the record builders: per-frame cost of Stage-1 records, Stage-2 questions, the
template teacher and the 11 rejection criteria (each criterion timed separately).

    PYTHONPATH=. .venv/bin/python benchmarks/records.py [--frames 200] [--seed 1]

Frames are the seeded random hand-made frames of tests/handmade_frames.py (0-14 objects each),
with zone truth and detections from moral_bench.truth, so only the builders are timed. Timings on
a shared machine are noisy: run it twice and compare the per-stage shares, not the absolutes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from moral_bench import detections, truth
from moral_bench.builders import stage1, stage2
from moral_bench.builders.teachers import rejection
from moral_bench.builders.teachers.template import TemplateTeacher
from tests import handmade_frames as hf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    frames = [hf.random_frame(rng, f"bench-{i}") for i in range(args.frames)]
    inputs = [(f, truth.zone_truth(f), detections.detections(f)) for f in frames]
    teacher = TemplateTeacher()
    clock = dict.fromkeys(("stage1", "stage2_questions", "template", "rejection"), 0.0)
    per_criterion = dict.fromkeys(rejection.CRITERIA, 0.0)
    n_records = n_questions = 0
    for i, (f, zones, dets) in enumerate(inputs):
        t0 = time.perf_counter()
        n_records += len(stage1.stage1_records(f, f"b_{i:03d}", zones, args.seed))
        t1 = time.perf_counter()
        questions = stage2.stage2_questions(f, f"b_{i:03d}", zones, dets, args.seed)
        t2 = time.perf_counter()
        outputs = teacher.generate(questions)
        t3 = time.perf_counter()
        for q, o in zip(questions, outputs, strict=True):
            for name in rejection.CRITERIA:
                a = time.perf_counter()
                rejection.CHECKS[name](q, o)
                per_criterion[name] += time.perf_counter() - a
        t4 = time.perf_counter()
        n_questions += len(questions)
        for key, dt in zip(clock, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            clock[key] += dt
    total = sum(clock.values())
    print(f"{args.frames} frames, {n_records} stage-1 records, {n_questions} stage-2 questions")
    for key, seconds in clock.items():
        print(f"  {key:17s} {seconds / args.frames * 1e3:8.2f} ms/frame  {seconds / total:6.1%}")
    print(
        f"  {'total':17s} {total / args.frames * 1e3:8.2f} ms/frame  -> {args.frames / total:.1f} frames/s on one core"
    )
    print("rejection criteria, microseconds per output:")
    for name, seconds in per_criterion.items():
        print(f"  {name:18s} {seconds / n_questions * 1e6:8.1f}")


if __name__ == "__main__":
    main()
