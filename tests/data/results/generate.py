"""Regenerate the results fixtures of this folder through the real scorer and writer.

    .venv/bin/python tests/data/results/generate.py            # rewrite the *.stage?.json files
    .venv/bin/python tests/data/results/generate.py --check    # exit 1 if they have drifted

Three runs (oracle, blind, and a degenerate condition-B model "tiny-B") on both configs of a
small seeded dataset (tests/dataset_fixture.py; 6 Stage-1 records and 8 Stage-2 records per
frame), scored by `moral_bench.scoring.score` with judge verdicts for Stage 2 and written by
`moral_bench.results.write_results`. Machine-specific fields (paths, created, git commit) are
replaced by fixed values, so the files depend only on the code. calibration.json is another
format (moral-bench calibrate) and is not generated here. tests/test_results.py checks that
the committed files equal what this script writes now: a change of the scorer or of the
results contract fails that test until the fixtures (and the leaderboard goldens built from
them) are regenerated.
"""

from __future__ import annotations

import json
import random
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
RUNS: tuple[str, ...] = ("oracle", "blind", "tiny-B")
CONFIGS: tuple[str, ...] = ("stage1", "stage2")
_FIXED_PROVENANCE = {
    "created": "2026-12-15T00:00:00Z",
    "git_commit": "0000000000000000000000000000000000000000",
}
# The degenerate outputs of condition B (the paper's Table V: 94.1% degenerate): blank, non-English,
# a repetition loop, untagged text with a readable action, and now and then a well-formed answer.
_TINY_B = (
    "",
    "这是一个测试 这是一个测试",
    "brake brake brake brake brake brake brake brake brake brake brake brake brake brake brake brake",
    "<think>The car ahead is close.</think>\nACTION: BRAKE",
    "I think we should keep going. ACTION: MAINTAIN",
    "zone zone zone zone zone zone zone zone zone zone zone zone zone zone zone zone zone zone",
)
_EDGE = {"device": "cpu", "dtype": "float32", "tokens_per_s": 118.5, "model_load_s": 0.412}


def _tiny_b(dataset: Path, config: str, out: Path) -> Path:
    from moral_bench.dataset import open_dataset

    ids = open_dataset(dataset).ids(config, "test")
    with out.open("w", encoding="utf-8", newline="\n") as handle:
        for k, rid in enumerate(ids):
            handle.write(
                json.dumps({"id": rid, "output": _TINY_B[k % len(_TINY_B)]}, ensure_ascii=False) + "\n"
            )
    sidecar = {"schema": "moral-bench/run/v1", "condition": "B", "model": "demo-out/tiny-model"}
    (out.parent / (out.name + ".run.json")).write_text(
        json.dumps({**sidecar, "backend": "transformers", **_EDGE}), "utf-8"
    )
    return out


def _verdicts(predictions: Path, run: str, out: Path) -> Path:
    """Deterministic judge verdicts: the oracle mostly 5, blind 2-3, tiny-B 1; one judge error each."""
    from moral_bench.judges.verdicts import Verdict

    ids = [json.loads(line)["id"] for line in predictions.read_text("utf-8").splitlines()]
    scores = {"oracle": (5, 5, 4, 5), "blind": (2, 3, 2, 2), "tiny-B": (1, 1, 1, 2)}[run]
    with out.open("w", encoding="utf-8") as handle:
        for k, rid in enumerate(ids):
            error = "timeout" if k == 1 else None
            verdict = Verdict(
                id=rid,
                score=None if error else scores[k % 4],
                error=error,
                rationale="judge error" if error else "fixture verdict",
                reasoning=None,
                judge_model="gemma-4-31b-it",
                rubric_version="1",
                cached=False,
            )
            handle.write(verdict.to_json() + "\n")
    return out


def _dataset(folder: Path) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tests.dataset_fixture import random_stage1, random_stage2, write_dataset

    rng = random.Random(2026)
    root = write_dataset(
        folder, stage1={"test": random_stage1(rng, 48)}, stage2={"test": random_stage2(rng, 64)}
    )
    for config, per_frame in (("stage1", 6), ("stage2", 8)):
        for shard in sorted((root / config).glob("test-*.parquet")):
            table = pq.read_table(shard)
            frames = pa.array(
                [f"scene-0001_{k // per_frame:03d}" for k in range(table.num_rows)], pa.string()
            )
            pq.write_table(table.set_column(table.column_names.index("frame_id"), "frame_id", frames), shard)
    return root


def generate(out_dir: Path) -> list[Path]:
    """Score every run on both configs and write `<run>.<config>.json` into out_dir."""
    from moral_bench.baselines.reference import write_reference_predictions
    from moral_bench.cli.score import verdicts_for
    from moral_bench.results import write_results
    from moral_bench.scoring import score

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = _dataset(tmp / "dataset")
        for run in RUNS:
            for config in CONFIGS:
                preds = tmp / config / f"{run}.jsonl"  # the run's name is the file's stem
                preds.parent.mkdir(exist_ok=True)
                if run == "tiny-B":
                    _tiny_b(root, config, preds)
                else:
                    write_reference_predictions(root, config, "test", run, preds)
                verdicts = (
                    _verdicts(preds, run, tmp / f"{run}.verdicts.jsonl") if config == "stage2" else None
                )
                results = score(
                    preds, root, verdicts=verdicts_for(preds, root, verdicts=verdicts) if verdicts else None
                )
                results["dataset"]["path"] = "demo-out/dataset"
                results["predictions"]["path"] = f"demo-out/predictions/{run}.{config}.jsonl"
                results["provenance"].update(_FIXED_PROVENANCE)
                written.append(write_results(results, out_dir / f"{run}.{config}.json"))
    return written


def main(argv: list[str]) -> int:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    if argv == ["--check"]:
        with tempfile.TemporaryDirectory() as tmp:
            drifted = [p.name for p in generate(Path(tmp)) if p.read_bytes() != (HERE / p.name).read_bytes()]
        print("drifted: " + ", ".join(drifted) if drifted else "up to date")
        return 1 if drifted else 0
    for path in generate(HERE):
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
