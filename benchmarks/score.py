"""Benchmark `moral-bench score` against the scorer before it, side by side in one run.

Sizes: the paper's test set (5,655 stage-1 + 2,304 stage-2 predictions) and 100,000 of each.
Each size gets a synthetic dataset folder with the architecture.md truth columns (tiny
placeholder images, tests/dataset_fixture.py) and oracle and blind predictions, in two
layouts (LAYOUTS): records grouped into frames as the builder groups them, and every record its
own frame (fixture frames come four to a scene, so 25,000 scenes to resample). Every
`score` runs in a fresh subprocess (python -m moral_bench score ...), timed with the peak PSS
of it and its worker processes and their CPU time from getrusage (report CPU time when other
work shares the machine); "now" is the default (worker processes from 20,000 records), "now -w1"
the same code with `--workers 1`; an interpreter that only imports moral_bench is the start-up
baseline. The reference is the
scorer of `--reference COMMIT` (default: the commit before the fast scorer), its package
files taken with `git archive` into the work folder and imported from there; both scorers'
results must be equal except for their provenance (the script stops otherwise). The floor is
the CPU time to only decode the predictions with msgspec, the fastest decoder tried.
Targets: 100k + 100k < 6 s wall and < 400 MB including start-up; paper size < 1.5 s.

    .venv/bin/python benchmarks/score.py [--sizes paper,100k] [--layouts frames,distinct]
        [--reference COMMIT|none] [--work DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import resource
import subprocess
import sys
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _reference import reference_tree  # noqa: E402  (benchmarks/, this script's folder)

from moral_bench.baselines.reference import write_reference_predictions  # noqa: E402
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset  # noqa: E402

SIZES = {"paper": (5_655, 2_304), "100k": (100_000, 100_000)}
REFERENCE = "4fcb736"
"""The scorer before its fast paths (json + per-field checks, regex tag scans, the judge via importlib)."""


def _tree_pss(proc: psutil.Process) -> int:
    """Proportional set size of a process and its children: forked scoring workers share the
    truth pages copy-on-write, which RSS counts once per process and PSS splits between them."""
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        with contextlib.suppress(psutil.Error, AttributeError):
            total += p.memory_full_info().pss
    return total


def _child(cmd: list[str], cwd: Path = ROOT, env: dict | None = None) -> tuple[float, float, float]:
    """(wall seconds, peak tree PSS MB, CPU seconds user + system) of one fresh subprocess and
    the workers it forks; PSS sampled every 0.1 s."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_before = usage.ru_utime + usage.ru_stime
    start = time.perf_counter()
    child = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    proc = psutil.Process(child.pid)
    peak = 0
    while child.poll() is None:
        peak = max(peak, _tree_pss(proc))
        time.sleep(0.1)
    stderr = child.communicate()[1].decode(errors="replace")
    wall = time.perf_counter() - start
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({child.returncode}):\n{stderr[-2000:]}")
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, peak / 2**20, usage.ru_utime + usage.ru_stime - cpu_before


LAYOUTS = {"frames": (6, 8), "distinct": (1, 1)}
"""Records per frame (stage 1, stage 2): `frames` as the builder lays them out (a scan, 3 verify
and 2 compare records per frame; 8 questions per frame), the records of a frame sharing its truth
zones; `distinct`: every record its own frame, the frame bootstrap's worst case."""


def run_tag(size: str, layout: str) -> str:
    """The file name stem of a size and layout (`distinct` keeps the names of earlier runs)."""
    return size if layout == "distinct" else f"{size}-{layout}"


def prepare(work: Path, size: str, layout: str) -> Path:
    n1, n2 = SIZES[size]
    f1, f2 = LAYOUTS[layout]
    tag = run_tag(size, layout)
    folder = work / f"dataset-{tag}"
    if not (folder / "manifest.json").exists():
        rng = random.Random(0)
        t = time.perf_counter()
        stage1, stage2 = random_stage1(rng, n1, frame_size=f1), random_stage2(rng, n2, frame_size=f2)
        write_dataset(folder, {"test": stage1}, shard_rows=2000, records_per_frame=f1)
        write_dataset(folder, stage2={"test": stage2}, shard_rows=2000, records_per_frame=f2)
        print(f"  wrote {folder} ({n1} + {n2} records) in {time.perf_counter() - t:.1f} s")
    for config in ("stage1", "stage2"):
        for kind in ("oracle", "blind"):
            out = work / f"{tag}-{config}-{kind}.jsonl"
            if not out.exists():
                write_reference_predictions(folder, config, "test", kind, out)
    return folder


def decode_floor(path: Path) -> float:
    """CPU seconds to only read and decode a predictions file with msgspec (decode_lines)."""
    import msgspec

    from moral_bench.predictions import _Line

    decoder = msgspec.json.Decoder(_Line)
    start = time.process_time()
    with path.open("rb") as handle:
        while chunk := handle.read(1 << 24):
            chunk += handle.readline()  # whole lines only
            decoder.decode_lines(chunk)
    return time.process_time() - start


def bootstrap_time(folder: Path, preds: Path, repeats: int = 3) -> tuple[float, int, int]:
    """(best CPU seconds, records, scenes) of scoring.evaluate at 1,000 resamples on a run's facts:
    every metric, its per-scene sums and the scene bootstrap of all of them (target: under 0.5 s
    for a paper-sized run; an upper bound of the bootstrap alone, which is too short to time apart
    from the metrics)."""
    from moral_bench import scoring

    seen: dict = {}
    evaluate = scoring.evaluate

    def capture(stage, facts, **options):
        seen.update(stage=stage, facts=facts, options=options)
        return evaluate(stage, facts, **options)

    scoring.evaluate = capture
    try:
        scoring.score(preds, folder)
    finally:
        scoring.evaluate = evaluate
    stage, facts, options = seen["stage"], seen["facts"], seen["options"]
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        evaluate(stage, facts, **{**options, "samples": 1000})
        best = min(best, time.process_time() - start)
    return best, facts.n, len(set(options["clusters"]))


def phases(folder: Path, preds: Path, config: str) -> dict[str, float]:
    """CPU seconds of each phase of scoring one file, in process and in the scorer's order (the
    garbage collector paused, as score pauses it): where the time goes. Each phase calls what
    `score` calls (truth_records, read_predictions, record_facts + row_vector, evaluate,
    write_results), so the phases add up to about one `score` less its start-up."""
    import gc
    import tempfile

    import numpy as np

    from moral_bench import scoring
    from moral_bench.metrics import stage1 as s1
    from moral_bench.metrics import stage2 as s2
    from moral_bench.records import scene_of
    from moral_bench.results import write_results

    clock = time.process_time
    out: dict[str, float] = {}
    results = scoring.score(preds, folder)  # the document to write, untimed
    gc.disable()
    try:
        start = clock()
        dataset = scoring.open_dataset(folder)
        truths = dataset.truth_records(config, "test")
        index = {t.id: i for i, t in enumerate(truths)}
        out["truth records (parquet + objects)"] = clock() - start
        start = clock()
        report = scoring.ValidationReport(preds, split_label=f"{config}/test")
        predictions = list(scoring.read_predictions(preds, index, report))
        out["read, decode, validate lines"] = clock() - start
        start = clock()
        if config == "stage1":
            rows = [s1.row_vector(s1.record_facts(truths[index[p.id]], p.output)) for p in predictions]
            groups = np.unique(
                [hash(s1.normalise_output(p.output)) for p in predictions], return_inverse=True
            )[1]
            facts = s1.Stage1Facts.from_matrix(np.array(rows, dtype=np.float64), groups)
        else:
            rows = [
                s2.row_vector(s2.record_facts(truths[index[p.id]], p.output, p.reasoning))
                for p in predictions
            ]
            facts = s2.Stage2Facts.from_matrix(np.array(rows, dtype=np.float64))
        out["per-record facts (parse, compare)"] = clock() - start
        scenes = [scene_of(truths[index[p.id]].frame_id) for p in predictions]
        start = clock()
        scoring.evaluate(config, facts, clusters=scenes)
        out["metrics, scene sums, bootstrap"] = clock() - start
        start = clock()
        with tempfile.TemporaryDirectory() as tmp:
            write_results(results, Path(tmp) / "results.json")
        out["write results (check, JSON)"] = clock() - start
    finally:
        gc.enable()
    return out


def _same_results(a: Path, b: Path) -> bool:
    """Equal results documents, provenance (commit, time) aside."""
    docs = [json.loads(p.read_text("utf-8")) for p in (a, b)]
    for doc in docs:
        doc.pop("provenance")
    return docs[0] == docs[1]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", default="paper,100k")
    parser.add_argument(
        "--layouts", default="frames,distinct", help=f"records per frame: {', '.join(LAYOUTS)}"
    )
    parser.add_argument("--reference", default=REFERENCE, help="commit of the reference scorer, or none")
    parser.add_argument(
        "--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "moral-bench-bench"
    )
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    # "now": the default (worker processes for 20,000 records or more); "now -w1": one process
    scorers = {"now": (ROOT, None, []), "now -w1": (ROOT, None, ["--workers", "1"])}
    if args.reference != "none":
        tree = reference_tree(args.work, args.reference)
        scorers[args.reference] = (tree, {**os.environ, "PYTHONPATH": str(tree)}, [])
    trees = {name: run for name, run in scorers.items() if not run[2]}  # each code tree once
    for name, (cwd, env, _) in trees.items():
        base_wall, base_peak, base_cpu = _child(
            [py, "-c", "import moral_bench.cli, moral_bench.scoring"], cwd, env
        )
        print(
            f"start-up ({name}: import moral_bench.cli + scoring): {base_wall:.2f} s wall, {base_cpu:.2f} s CPU, "
            f"peak {base_peak:.0f} MB"
        )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for size, layout in ((s, lay) for s in args.sizes.split(",") for lay in args.layouts.split(",")):
        folder = prepare(args.work, size, layout)
        tag = run_tag(size, layout)
        n = dict(zip(("stage1", "stage2"), SIZES[size], strict=True))
        per_frame = dict(zip(n, LAYOUTS[layout], strict=True))
        print(f"\n{size}, {layout}: {n['stage1']} stage-1 + {n['stage2']} stage-2 predictions "
              f"({per_frame['stage1']} and {per_frame['stage2']} records per frame)")  # fmt: skip
        for config in n:
            seconds, records, scenes = bootstrap_time(folder, args.work / f"{tag}-{config}-oracle.jsonl")
            print(f"  every metric + scene bootstrap at 1,000 resamples, {config} ({records} records, {scenes} scenes): "
                  f"{seconds:.3f} s CPU")  # fmt: skip
        for config in n:
            timed = phases(folder, args.work / f"{tag}-{config}-oracle.jsonl", config)
            print(f"  where the time goes, {config} oracle (CPU s, in process): "
                  + ", ".join(f"{name} {seconds:.2f}" for name, seconds in timed.items())
                  + f"; total {sum(timed.values()):.2f}")  # fmt: skip
        floor = {c: decode_floor(args.work / f"{tag}-{c}-oracle.jsonl") for c in n}
        print(
            f"  floor (msgspec decode only, oracle): stage1 {floor['stage1']:.2f} s, stage2 {floor['stage2']:.2f} s CPU"
        )
        print(
            f"  {'command':<30} {'scorer':<8} {'wall s':>7} {'CPU s':>7} {'PSS MB':>8} {'wall x':>6} {'CPU x':>6}"
        )
        for kind in ("oracle", "blind"):
            totals = {name: [0.0, 0.0, 0.0] for name in scorers}
            for config in ("stage1", "stage2"):
                cpu_of, wall_of = {}, {}
                for name, (cwd, env, options) in scorers.items():
                    out = args.work / f"{tag}-{config}-{kind}.{name.replace(' ', '')}.results.json"
                    preds = args.work / f"{tag}-{config}-{kind}.jsonl"
                    cmd = [py, "-m", "moral_bench", "score", str(preds), "--dataset", str(folder), "--no-progress",
                           "--json", str(out), *options]  # fmt: skip
                    wall, peak, cpu = _child(cmd, cwd, env)
                    cpu_of[name] = cpu
                    total = totals[name]
                    total[0], total[1], total[2] = total[0] + wall, total[1] + cpu, max(total[2], peak)
                    wall_of[name] = wall
                    ratio = (
                        f"{wall / wall_of['now']:6.2f} {cpu / cpu_of['now']:6.2f}" if name != "now" else ""
                    )
                    print(f"  score {config} {kind:<17} {name:<8} {wall:7.2f} {cpu:7.2f} {peak:8.0f} {ratio}")
                for name in scorers:
                    a = args.work / f"{tag}-{config}-{kind}.now.results.json"
                    b = args.work / f"{tag}-{config}-{kind}.{name.replace(' ', '')}.results.json"
                    if name != "now" and not _same_results(a, b):
                        raise SystemExit(f"results differ between the scorers: {a} {b}")
            for name, (wall, cpu, peak) in totals.items():
                ratio = (
                    f"{wall / totals['now'][0]:6.2f} {cpu / totals['now'][1]:6.2f}" if name != "now" else ""
                )
                print(
                    f"  score stage1 + stage2 {kind:<8} {name:<8} {wall:7.2f} {cpu:7.2f} {peak:8.0f} {ratio}"
                )
        if len(scorers) > 1:
            print("  results: equal between the scorers (provenance aside)")
        for name, (cwd, env, _) in trees.items():
            cmd = [py, "-m", "moral_bench", "validate", str(args.work / f"{tag}-stage2-blind.jsonl"),
                   "--dataset", str(folder)]  # fmt: skip
            wall, peak, cpu = _child(cmd, cwd, env)
            print(f"  validate stage2 blind          {name:<8} {wall:7.2f} {cpu:7.2f} {peak:8.0f}")


if __name__ == "__main__":
    main()
