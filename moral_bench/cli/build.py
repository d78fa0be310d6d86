"""`moral-bench build --dataroot D --version V --out OUT ...` (SPEC section 13): the dataset folder."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli import ray_address_option
from moral_bench.cli.options import group, out_option, seed_option, urls_option, workers_option
from moral_bench.errors import BadInput
from moral_bench.spec import ACTION_MIXES, DATASET_VERSION, DEFAULT_ACTION_MIX, DEFAULT_FRAMES, EVAL_PER_TYPE


def _teacher(teacher: str, teacher_url, teacher_model) -> tuple[str, dict]:
    """(--teacher, its options): an OpenAI teacher needs both its URL and model, the template neither."""
    if teacher == "openai":
        if not teacher_url or not teacher_model:
            raise BadInput("--teacher openai needs --teacher-url and --teacher-model (e.g. a vLLM server)")
        return teacher, {"base_url": teacher_url, "model": teacher_model}
    if teacher_url or teacher_model:
        raise BadInput("--teacher-url/--teacher-model apply only to --teacher openai")
    return teacher, {}


@click.command(name="build")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False), help="nuScenes-format dataroot.")
@click.option("--version", "version", required=True, help="Version folder, e.g. v1.0-trainval or v1.0-synth.")
@out_option("Dataset folder to create.", folder=None)
@click.option(
    "--frames",
    type=click.IntRange(min=1),
    default=DEFAULT_FRAMES,
    help="Keyframes to keep (top K by quality).",
)
@group(
    "teacher",
    _teacher,
    click.option(
        "--teacher",
        type=click.Choice(["template", "openai"]),
        default="template",
        help="Stage-2 teacher: rule-based template, or an OpenAI-compatible endpoint.",
    ),
    urls_option("--teacher-url", "OpenAI-compatible base URL (with --teacher openai)."),
    click.option(
        "--teacher-model", default=None, help="Model name served at --teacher-url (with --teacher openai)."
    ),
)
@group(
    "evaluation",
    dict,
    click.option("--dataset-version", default=DATASET_VERSION, help="Semantic version of the dataset."),
    click.option(
        "--eval-per-type",
        type=int,
        default=None,
        help=f"Stage-2 validation/test records per question type [default: min({EVAL_PER_TYPE}, keyframes of the split)].",
    ),
    click.option(
        "--action-mix",
        type=click.Choice(ACTION_MIXES),
        default=DEFAULT_ACTION_MIX,
        help="Truth-action mix of the validation/test decision (Q5) records: paper (the paper's 161 "
        "EMERGENCY_BRAKE of 288, the rest even) or even (all four actions evenly, v1.1). "
        "Counterfactual (Q8) records are always even.",
    ),
    click.option(
        "--temporal",
        is_flag=True,
        help="Also build the stage2-temporal config (K = 3 ego-motion-compensated BEV images per record, "
        "every keyframe with two before it) and the MAINTAIN outcome of each decision record (SPEC 14).",
    ),
)
@seed_option("Seed of every phrasing/sampling choice.")
@click.option("--overwrite", is_flag=True, help="Replace an existing OUT folder.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@click.option(
    "--skip-bad-frames",
    is_flag=True,
    help="Drop a keyframe whose source file is missing or corrupt (listed in the manifest and card) "
    "instead of stopping with the file's name.",
)
@group(
    "engine",
    dict,
    workers_option("Worker processes."),
    click.option(
        "--engine",
        type=click.Choice(["local", "ray"]),
        default="local",
        help="Per-frame work in local processes, or on Ray Data (pip install 'moral-bench[ray]'); same bytes.",
    ),
    click.option(
        "--ray-address",
        default=None,
        callback=ray_address_option,
        help="With --engine ray: 'local' (default: a private 127.0.0.1 instance), 'auto' or HOST:PORT of a cluster.",
    ),
    click.option(
        "--reader",
        type=click.Choice(["index", "devkit"]),
        default="index",
        help="How the build's processes read the source tables: the memory-mapped source index (no "
        "process loads the devkit: trainval in under 1 GB a worker) or the devkit, the reference; same bytes.",
    ),
    click.option(
        "--index-dir",
        type=click.Path(file_okay=False),
        default=None,
        help="Keep the source index in this folder and reuse it while the source's tables are unchanged "
        "(default: written beside --out for this build and removed with its staging).",
    ),
)
@click.option(
    "--variants",
    "variant_names",
    default=None,
    help="Also build evaluation variants (validation/test) as configs stage1-<v>/stage2-<v>: "
    "'all' or NAME,NAME (builders/variants.py, docs/variants.md).",
)
def command(
    dataroot: str,
    version: str,
    out: Path,
    frames: int,
    teacher: tuple[str, dict],
    evaluation: dict,
    seed: int,
    overwrite: bool,
    quiet: bool,
    skip_bad_frames: bool,
    engine: dict,
    variant_names: str | None,
) -> None:
    """Build the versioned dataset folder (stage1, stage2, frames; stage2-temporal with --temporal;
    card and manifest)."""
    from moral_bench.builders.build import BuildConfig, build_dataset

    name, options = teacher
    config = BuildConfig(  # every flag checked here, before anything is read or written
        frames=frames,
        teacher=name,
        teacher_options=options,
        seed=seed,
        overwrite=overwrite,
        progress=not quiet,
        skip_bad_frames=skip_bad_frames,
        variant_names=variant_names,
        **evaluation,
        **engine,
    )
    click.echo(build_dataset(dataroot, version, out, config=config).summary())
