"""The reference baselines on stage2-temporal (SPEC section 14): what each earns, and the pixel
reader's T1/T2 scores (the solvability check of the temporal truth), on a synthetic build.

    nice .venv/bin/python benchmarks/temporal_baselines.py [--scenes 10] [--out /tmp/temporal-bench]

Synthesises the source (--scenes x 20 keyframes), builds it with --temporal, writes every
reference baseline's predictions for the temporal test split, scores them with the project's
scorer and prints one row per baseline, plus the time the pixel reader took per record. Prints
figures only: it asserts nothing.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from moral_bench.baselines.pixel_reader import write_pixel_reader_predictions
from moral_bench.baselines.reference import KINDS, write_reference_predictions
from moral_bench.builders.build import BuildConfig, build_dataset
from moral_bench.builders.synth import synthesize
from moral_bench.dataset import open_dataset
from moral_bench.scoring import score
from moral_bench.spec import TEMPORAL_CONFIG

METRICS = (
    "closing_within_20pct", "ttc_within_20pct", "zone_history_accuracy", "zone_history_moved_accuracy",
    "balanced_accuracy",
    "action_accuracy", "action_flip_rate", "sequence_consistency", "outcome_conflict_recall",
    "outcome_false_alarm_rate", "outcome_unscored",
)  # fmt: skip


def _fmt(value) -> str:
    if value is None:
        return "-"
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--samples-per-scene", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("/tmp/temporal-bench"))
    parser.add_argument("--split", default="test")
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    dataroot, dataset = args.out / "dataroot", args.out / "dataset"
    synthesize(dataroot, args.scenes, args.samples_per_scene, 0, progress=False)
    config = BuildConfig(
        frames=args.scenes * args.samples_per_scene, workers=1, teacher="template", seed=0, progress=False,
        variant_names=(), temporal=True,
    )  # fmt: skip
    started = time.perf_counter()
    build_dataset(dataroot, "v1.0-synth", dataset, config=config)
    print(f"build --temporal: {time.perf_counter() - started:.1f} s")
    t2 = [t for t in open_dataset(dataset).truth_records(TEMPORAL_CONFIG, args.split) if t.zone_then]
    moved = sum(t.zone_now is not None and t.zone_now != t.zone_then for t in t2)
    print(f"T2 records of {args.split}: {len(t2)}, of which {moved} changed zone (zone then != zone at t)")
    print("| baseline | records | " + " | ".join(METRICS) + " |")
    print("|---|---:|" + "---:|" * len(METRICS))
    for kind in ("pixel-reader", *KINDS):
        out = args.out / f"{kind.replace(':', '-')}.jsonl"
        t0 = time.perf_counter()
        if kind == "pixel-reader":
            write_pixel_reader_predictions(dataset, TEMPORAL_CONFIG, args.split, out)
        else:
            write_reference_predictions(dataset, TEMPORAL_CONFIG, args.split, kind, out)
        seconds = time.perf_counter() - t0
        doc = score(out, dataset, TEMPORAL_CONFIG, args.split, progress=False)
        n = doc["predictions"]["records"]
        m = doc["metrics"]
        print(f"| {kind} | {n} | " + " | ".join(_fmt(m.get(k)) for k in METRICS) + " |")
        if kind == "pixel-reader":
            per_type = {q: v.get("records") for q, v in doc["per_question"].items()}
            print(
                f"<!-- pixel-reader: {seconds:.1f} s, {1000 * seconds / max(n, 1):.1f} ms/record; {per_type} -->"
            )


if __name__ == "__main__":
    main()
