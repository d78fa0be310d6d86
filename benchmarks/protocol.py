"""The evaluation protocol of this tree against an older one, side by side on one synthetic source.

One synthetic dataroot (`moral-bench synth --scenes N`) is built into a dataset folder by each
package (the head, and `--reference COMMIT` laid out as installed beside it, benchmarks/_reference.py),
and each package predicts and scores its own folder: the judge-free baselines (oracle, blind,
pixel-reader) on stage1 and stage2 test, the head's constant baselines (constant:maintain,
constant:emergency_brake, constant:all_occupied, constant:ttc_inf; the reference scores the same
constant answers, written by the head for the reference folder's records), and the pixel-reader
on the `lidar_objects_only` diagnostic variant (head only). It prints, per run and metric, the
reference value, the head value and whether the metric is new; a metric that exists in only one
protocol shows a dash on the other side.

    .venv/bin/python benchmarks/protocol.py [--scenes 40] [--reference a503cce] [--work DIR]
        [--metrics zone_f1,within_20pct,...]

Every command runs in a subprocess (`python -m moral_bench ...`, from the reference tree for the
reference), so the two packages never share a process.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _reference import reference_tree  # noqa: E402  (benchmarks/, this script's folder)

BASELINES = ("oracle", "blind", "pixel-reader")
CONSTANTS = {
    "stage1": ("constant:all_occupied",),
    "stage2": ("constant:maintain", "constant:emergency_brake", "constant:all_occupied", "constant:ttc_inf"),
}
SHOWN = {
    "stage1": ("zone_precision", "zone_recall", "zone_f1", "zone_f1_frame", "zone_mcc", "within_20pct",
               "within_20pct_occupied", "class_accuracy", "clutter_rejection_rate", "verify_accuracy"),
    "stage2": ("action_accuracy", "action_accuracy_read", "balanced_accuracy", "action_read_rate", "eb_recall",
               "eb_precision", "severity_error", "severity_error_read", "under_reaction_rate", "ttc_within_20pct",
               "kendall_tau", "degeneration_rate"),
}  # fmt: skip


def _moral_bench(tree: Path | None, *args) -> None:
    """`python -m moral_bench ARGS` with the package of `tree` (cwd first on sys.path), else the head's."""
    cwd = tree if tree is not None else Path("/")
    subprocess.run([sys.executable, "-m", "moral_bench", *map(str, args)], cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip


def _side(tree: Path | None, dataroot: Path, out: Path, *, head: bool) -> dict:
    """Build, predict and score one side; {(run, config): metrics}."""
    dataset = out / "ds"
    if not dataset.exists():
        extra = ("--variants", "lidar_objects_only") if head else ()
        _moral_bench(tree, "build", "--dataroot", dataroot, "--version", "v1.0-synth", "--out", dataset,
                     "--workers", "2", "--quiet", *extra)  # fmt: skip
    results = {}
    for config in ("stage1", "stage2"):
        runs = [(b, config) for b in BASELINES] + [(c, config) for c in CONSTANTS[config]]
        if head:
            runs.append(("pixel-reader", f"{config}-lidar_objects_only"))
        for baseline, cfg in runs:
            name = f"{baseline.replace(':', '-')}.{cfg}"
            preds = out / f"{name}.jsonl"
            # the constants are the head's: written for either side's records by the head's package
            writer = None if baseline.startswith("constant:") else tree
            _moral_bench(writer, "predict", "--baseline", baseline, "--dataset", dataset, "--config", cfg,
                         "--split", "test", "--out", preds)  # fmt: skip
            _moral_bench(tree, "score", preds, "--dataset", dataset, "--config", cfg, "--split", "test",
                         "--json", out / f"{name}.json", "--no-progress")  # fmt: skip
            doc = json.loads((out / f"{name}.json").read_text())
            results[(baseline, cfg)] = doc["metrics"]
    return results


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    return "—" if value is None else str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--reference", default="a503cce", help="The commit of the older protocol.")
    parser.add_argument("--work", type=Path, default=Path("/tmp/moral-bench-protocol"))
    parser.add_argument("--dataroot", type=Path, help="An existing synthetic dataroot to use.")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    dataroot = args.dataroot or args.work / f"synth{args.scenes}"
    if not dataroot.exists():
        _moral_bench(None, "synth", dataroot, "--scenes", args.scenes, "--seed", "0")
    reference = reference_tree(args.work, args.reference)
    before = _side(reference, dataroot, args.work / "reference", head=False)
    after = _side(None, dataroot, args.work / "head", head=True)
    print(f"{args.scenes}-scene synthetic source; reference {args.reference} | head (test split)")
    for config in ("stage1", "stage2"):
        print(f"\n{config}: run, then per metric reference -> head")
        for key in sorted(set(before) | set(after), key=lambda k: (k[1], k[0])):
            if not key[1].startswith(config):
                continue
            old, new = before.get(key, {}), after.get(key, {})
            cells = [f"{m} {_fmt(old.get(m))} -> {_fmt(new.get(m))}" for m in SHOWN[config]]
            print(f"  {key[0]} ({key[1]}): " + "; ".join(cells))


if __name__ == "__main__":
    main()
