"""Benchmark `moral-bench view` at the paper's size: build time and site size.

The paper's test set: 2,304 Stage-2 records over 2,042 frames and 5,655 Stage-1 records. A
small synthetic source is built for real (synth + build), then its test split is replicated
to that size: Stage-2 record k is a copy of base record k mod n under a new id, on frame
k mod 2,042 (a copy of a base frame under a new frame id, so every frame's images are written
once, as on the real set); Stage-1 record k is on frame (k // 6) mod 2,042 (six records per
frame, as the paper's scan + 3 verify + 2 compare). The oracle and blind baselines of both
configs are scored and viewed together (4 runs, 2 side by side per record) in a fresh
subprocess, timed with its peak RSS. Targets: < 60 s on 2 cores, < 300 MB on disk.

Synthetic images are smaller than nuScenes' (BEV about 29 KB, CAM_FRONT 800 px about 27 KB
here; a real BEV PNG is larger and CAM_FRONT is scaled from 1600 px to 800 px by the viewer),
so the script also prints the bytes per frame and per record page, from which a real set's
size follows.

    .venv/bin/python benchmarks/view.py [--work /tmp/moral-bench-view]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from moral_bench.baselines.reference import write_reference_predictions  # noqa: E402
from moral_bench.integrity import sha256_file  # noqa: E402
from moral_bench.results import write_results  # noqa: E402
from moral_bench.scoring import score  # noqa: E402

STAGE2_RECORDS, STAGE1_RECORDS, FRAMES = 2_304, 5_655, 2_042
ROWS_PER_SHARD = {"stage1": 2000, "stage2": 1000, "frames": 250}


def _base(work: Path) -> Path:
    from moral_bench.builders.build import build_dataset
    from moral_bench.builders.synth import VERSION, synthesize

    base = work / "base"
    if not (base / "manifest.json").exists():
        root = work / "dataroot"
        if not root.exists():
            synthesize(root, scenes=6, samples_per_scene=10, seed=0, progress=False)
        build_dataset(root, VERSION, base, frames=60, workers=2, seed=0, progress=False)
    return base


def _read(base: Path, config: str) -> pa.Table:
    return pa.concat_tables(pq.read_table(p) for p in sorted((base / config).glob("test-*.parquet")))


def _write(table: pa.Table, folder: Path, config: str) -> None:
    (folder / config).mkdir(parents=True, exist_ok=True)
    step = ROWS_PER_SHARD[config]
    chunks = [table.slice(i, step) for i in range(0, table.num_rows, step)]
    for n, chunk in enumerate(chunks):
        pq.write_table(
            chunk, folder / config / f"test-{n:05d}-of-{len(chunks):05d}.parquet", row_group_size=100
        )


def _set(table: pa.Table, name: str, values: list[str]) -> pa.Table:
    return table.set_column(table.column_names.index(name), name, pa.array(values, pa.string()))


def replicate(base: Path, out: Path) -> Path:
    """A paper-sized test split made of copies of the base test split (see the module docstring)."""
    if (out / "manifest.json").exists():
        return out
    frames = _read(base, "frames")
    frame_ids = [
        f"{fid}~{k:04d}"
        for k, fid in enumerate(
            pc.take(frames.column("frame_id"), [k % frames.num_rows for k in range(FRAMES)]).to_pylist()
        )
    ]
    tiled = frames.take([k % frames.num_rows for k in range(FRAMES)])
    _write(_set(tiled, "frame_id", frame_ids), out, "frames")
    for config, n, frame_of in (
        ("stage2", STAGE2_RECORDS, lambda k: k % FRAMES),
        ("stage1", STAGE1_RECORDS, lambda k: (k // 6) % FRAMES),
    ):
        table = _read(base, config)
        rows = table.take([k % table.num_rows for k in range(n)])
        prefix = "s2-" if config == "stage2" else "s1-"
        ids = [f"{prefix}r{k:05d}{rid[2:]}" for k, rid in enumerate(rows.column("id").to_pylist())]
        rows = _set(_set(rows, "id", ids), "frame_id", [frame_ids[frame_of(k)] for k in range(n)])
        _write(rows, out, config)
    # the base manifest, its file list replaced by the replicated shards (readers check them)
    manifest = json.loads((base / "manifest.json").read_text())
    manifest["files"] = {
        p.relative_to(out).as_posix(): {"sha256": sha256_file(p), "bytes": p.stat().st_size}
        for p in sorted(out.glob("*/*.parquet"))
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return out


def _child(cmd: list[str]) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MB, stdout) of one fresh subprocess."""
    wrapper = [sys.executable, "-c", "import resource,subprocess,sys;"
               "r=subprocess.run(sys.argv[1:]).returncode;"
               "u=resource.getrusage(resource.RUSAGE_CHILDREN);"
               "print('PEAK_KB', u.ru_maxrss, file=sys.stderr);sys.exit(r)", *cmd]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.run(wrapper, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return wall, int(proc.stderr.rsplit("PEAK_KB", 1)[1].split()[0]) / 1024, proc.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/moral-bench-view"))
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    folder = replicate(_base(args.work), args.work / "paper")
    print(
        f"dataset {folder}: {STAGE2_RECORDS} + {STAGE1_RECORDS} records, {FRAMES} frames ({time.perf_counter() - t:.1f} s)"
    )
    results = []
    for config in ("stage2", "stage1"):
        for kind in ("oracle", "blind"):
            preds = write_reference_predictions(
                folder, config, "test", kind, args.work / f"{kind}.{config}.jsonl"
            )
            results.append(str(write_results(score(preds, folder), args.work / f"{kind}.{config}.json")))
    site = args.work / "site"
    shutil.rmtree(site, ignore_errors=True)
    wall, peak, out = _child(
        [sys.executable, "-m", "moral_bench", "view", *results, "--dataset", str(folder), "--out", str(site)]
    )
    files = [p for p in site.rglob("*") if p.is_file()]
    total = sum(p.stat().st_size for p in files)
    images = sum(p.stat().st_size for p in (site / "img").iterdir())
    pages = [p for p in (site / "r").iterdir()]
    page_bytes = sum(p.stat().st_size for p in pages)
    print(out.strip())
    report = {
        "records": len(pages),
        "frames": FRAMES,
        "runs": len(results),
        "wall_s": round(wall, 1),
        "peak_rss_mb": round(peak),
        "site_mb": round(total / 1e6, 1),
        "index_mb": round((site / "index.html").stat().st_size / 1e6, 2),
        "images_kb_per_frame": round(images / FRAMES / 1e3, 1),
        "page_kb_per_record": round(page_bytes / len(pages) / 1e3, 1),
    }
    print(json.dumps(report, indent=2))
    ok = wall < 60 and total < 300e6
    print(f"targets (< 60 s, < 300 MB): {'met' if ok else 'MISSED'}")


if __name__ == "__main__":
    main()
