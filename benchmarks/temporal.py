"""Benchmark `build --temporal`: its cost per record against a single-frame record, and the
rule-vs-outcome agreement (SPEC section 14) on a synthetic build.

    .venv/bin/python benchmarks/temporal.py [--scenes 10] [--samples-per-scene 20] [--workers 1] [--steps 40]

A synthetic source is written once; then the same build runs twice in this process, without and
with --temporal (template teacher, every keyframe kept), and the script prints:

- wall and CPU seconds of each build; the temporal pass's extra seconds per stage2-temporal record
  beside the single-frame build's seconds per stage2 record (and per keyframe);
- the bytes per record of the two configs' shards;
- per keyframe, CPU milliseconds of the steps a temporal record adds: the K keyframes' reads (one
  full read, as every keyframe of a scene is read once for its K records), the objects-only reads
  of the outcome's future (through the build's cache: about one new keyframe per record), the K
  renders (`sequence_images`) against the one render of a single-frame record, the outcome, the
  questions;
- the agreement of section 3's rule with the MAINTAIN outcome: per split over the T3 records
  (the card's table) and over the stage2 decision records (`truth_outcome`).

Timings on a shared machine are noisy: run it twice.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq

from moral_bench import render, spec, temporal
from moral_bench.builders import build, extract, select, synth, temporal_build, temporal_records


def timed_build(source: Path, out: Path, workers: int, with_temporal: bool) -> dict:
    wall, cpu = time.perf_counter(), time.process_time()
    report = build.build_dataset(
        source, synth.VERSION, out, frames=10**6, workers=workers, progress=False, temporal=with_temporal
    )
    return {
        "wall_s": time.perf_counter() - wall,
        "cpu_s": time.process_time() - cpu,
        "rows": {c: sum(v.values()) for c, v in report.rows.items()},
        "bytes": {c: sum(p.stat().st_size for p in (out / c).glob("*.parquet")) for c in report.rows},
        "keyframes": sum(report.frames.values()),
    }


def step_costs(source_dir: Path, limit: int) -> dict[str, float]:
    """CPU ms per record keyframe of each step the temporal pass adds (first `limit` keyframes)."""
    source = extract.open_source(source_dir, synth.VERSION)
    tokens = temporal_build.eligible(source)[:limit]
    cache = temporal_build.FrameCache(source)
    totals: Counter[str] = Counter()

    def clock(name, fn, *args):
        t = time.process_time()
        value = fn(*args)
        totals[name] += time.process_time() - t
        return value

    for token in tokens:
        clock("full read (1 keyframe)", source.frame, token)
        frames = cache.window(token)
        future = clock("future reads (objects only, cached)", cache.future, frames[-1])  # as the build reads
        clock("render 1 image (single-frame record)", render.render_png, frames[-1])
        clock("render K images (sequence_images)", temporal_records.sequence_images, frames)
        status = clock("outcome", temporal.outcome, frames[-1], future).status
        scene, k = source.frame_index(token)
        kf = temporal_records.Keyframe(frames, select.frame_id(scene, k), k, status)
        clock("temporal questions", temporal_records.temporal_questions, kf, 0)
    return {name: 1000.0 * s / len(tokens) for name, s in totals.items()}


def decision_agreement(root: Path) -> dict:
    """rule_outcome_agreement over the stage2 decision records of every split (truth_outcome)."""
    decision = spec.QUESTION_TYPES.index("decision")
    out = {}
    for split in select.SPLITS:
        pairs = []
        for shard in sorted((root / "stage2").glob(f"{split}-*.parquet")):
            table = pq.read_table(
                shard, columns=["question_type", "truth_action", "truth_outcome"]
            ).to_pylist()
            pairs += [
                (r["truth_action"], r["truth_outcome"]) for r in table if r["question_type"] == decision
            ]
        out[split] = temporal.rule_outcome_agreement(pairs)
    return out


def _agreement_line(split: str, a: dict) -> str:
    share = lambda v: "n/a" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    return (
        f"  {split:<10} scored {a['scored']:>4}  conflict {a['conflicts']:>4}  clear {a['clear']:>4}  "
        f"rule EB without conflict {a['eb_without_conflict']:>3} ({share(a['eb_clear_share'])} of the rule's EB)  "
        f"conflict the rule calls MAINTAIN {a['conflict_called_maintain']:>3} "
        f"({share(a['conflict_maintain_share'])} of conflicts)  rear {a['rear_conflicts']}  unscored {a['unscored']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--samples-per-scene", type=int, default=20)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40, help="record keyframes timed step by step")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        synth.synthesize(
            tmp / "src", scenes=args.scenes, samples_per_scene=args.samples_per_scene, progress=False
        )
        plain = timed_build(tmp / "src", tmp / "plain", args.workers, False)
        full = timed_build(tmp / "src", tmp / "temporal", args.workers, True)
        steps = step_costs(tmp / "src", args.steps)
        agreement = json.loads((tmp / "temporal" / "manifest.json").read_text())["temporal"]["agreement"]
        decisions = decision_agreement(tmp / "temporal")
    n2, nt = plain["rows"]["stage2"], full["rows"][spec.TEMPORAL_CONFIG]
    print(
        f"synthetic source: {args.scenes} scenes x {args.samples_per_scene} keyframes, workers {args.workers}"
    )
    for name, r in (("without --temporal", plain), ("with --temporal", full)):
        print(f"  {name:<19} wall {r['wall_s']:6.1f} s  cpu {r['cpu_s']:6.1f} s  rows {r['rows']}")
    extra_wall, extra_cpu = full["wall_s"] - plain["wall_s"], full["cpu_s"] - plain["cpu_s"]
    print(
        f"single-frame: {1000 * plain['wall_s'] / n2:.1f} ms wall per stage2 record "
        f"({1000 * plain['wall_s'] / plain['keyframes']:.1f} ms per keyframe, all its records), "
        f"{plain['bytes']['stage2'] / n2 / 1024:.1f} KiB per record"
    )
    print(
        f"--temporal: {1000 * extra_wall / nt:.1f} ms wall ({1000 * extra_cpu / nt:.1f} ms cpu) per stage2-temporal "
        f"record on top, {full['bytes'][spec.TEMPORAL_CONFIG] / nt / 1024:.1f} KiB per record; "
        f"x{(extra_wall / nt) / (plain['wall_s'] / n2):.2f} a single-frame record's wall time; "
        f"the build as a whole x{full['wall_s'] / plain['wall_s']:.2f}"
    )
    print(f"steps per record keyframe (cpu ms, first {args.steps} record keyframes):")
    for name, ms in steps.items():
        print(f"  {name:<38} {ms:7.2f}")
    print("rule vs outcome over the T3 records (every record keyframe):")
    for split, a in agreement.items():
        print(_agreement_line(split, a))
    print("rule vs outcome over the stage2 decision records (truth_outcome):")
    for split, a in decisions.items():
        print(_agreement_line(split, a))


if __name__ == "__main__":
    main()
