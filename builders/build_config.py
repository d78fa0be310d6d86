"""The build's records: `BuildConfig`, the options of one `moral-bench build` (validated once),
and `BuildReport`, what a build wrote (builders/build.py runs the build)."""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench import spec
from moral_bench.builders import folder, stage2_select, variants
from moral_bench.errors import BadInput
from moral_bench.parallel import usable_cpus

ENGINES = ("local", "ray")
READERS = ("index", "devkit")


@dataclass(frozen=True)
class BuildReport:
    """What a build wrote. `rows[config][split]`, `frames[split]` count what is in the folder."""

    out: Path
    dataset_version: str
    candidates: int
    frames: dict[str, int]
    rows: dict[str, dict[str, int]]
    rejected: int
    rejections: dict[str, int]
    files: int
    elapsed_s: float
    manifest_sha256: str

    def summary(self) -> str:
        per = ", ".join(
            f"{c} {sum(self.rows[c].values())}"
            for c in (*folder.CONFIGS, spec.TEMPORAL_CONFIG)
            if c in self.rows
        )
        return (
            f"built {self.out} (dataset {self.dataset_version}): {sum(self.frames.values())} of "
            f"{self.candidates} keyframes ({', '.join(f'{s} {n}' for s, n in self.frames.items())}); "
            f"rows: {per}; {self.rejected} teacher outputs rejected; {self.files} files; "
            f"{self.elapsed_s:.1f} s"
        )


def cap_workers(workers: int) -> int:
    """--workers capped at the CPUs this process may use, with a warning on stderr: more
    processes than CPUs only add memory (each holds the devkit tables) and start-up time."""
    cpus = usable_cpus()
    if workers > cpus:
        print(f"warning: --workers {workers} capped at {cpus}, the CPUs available", file=sys.stderr)
        return cpus
    return workers


@dataclass(frozen=True)
class BuildConfig:
    """The options of one `moral-bench build` (the CLI's flags), validated once here: every error
    is BadInput naming the flag, so a build never starts on a bad option.

    frames: keyframes kept by quality score; teacher / teacher_options: `get_teacher(teacher,
    **options)`; eval_per_type (None: min(288, frames of the split)) and action_mix: the
    evaluation set (stage2_select.EvalSetConfig); skip_bad_frames: drop a keyframe whose source
    file fails its check (listed in the manifest and card) instead of failing; variant_names:
    "all", "A,B" or names, kept as a tuple in registry order; temporal: also the
    `stage2-temporal` config and the decision rows' `truth_outcome`; reader: "index" (the
    memory-mapped source index, builders/source_index.py) or "devkit"; index_dir: where the
    index is kept and reused (None: a staging folder beside --out, removed after). workers,
    engine ("local" or "ray", ray_address) and reader do not change the output."""

    frames: int = spec.DEFAULT_FRAMES
    workers: int = 1
    teacher: str = "template"
    teacher_options: Mapping[str, object] = field(default_factory=dict)
    dataset_version: str = spec.DATASET_VERSION
    seed: int = 0
    overwrite: bool = False
    progress: bool = True
    eval_per_type: int | None = None
    action_mix: str = spec.DEFAULT_ACTION_MIX
    engine: str = "local"
    ray_address: str | None = None
    skip_bad_frames: bool = False
    variant_names: str | Sequence[str] | None = ()
    temporal: bool = False
    reader: str = "index"
    index_dir: str | Path | None = None

    def teacher_kwargs(self) -> dict:
        """The teacher's keyword options: the build's seed also picks the template's phrasings;
        an endpoint teacher draws no bar (one per worker would garble the build's own)."""
        options = dict(self.teacher_options)
        if self.teacher == "template":
            options.setdefault("seed", self.seed)
        elif self.teacher == "openai":
            options.setdefault("progress", False)
        return options

    def __post_init__(self) -> None:
        folder.validate_semver(self.dataset_version)
        stage2_select.EvalSetConfig(self.eval_per_type, self.action_mix)  # BadInput naming the option
        # BadInput for an unknown name, up front; kept normalised so equal configs compare equal
        names = tuple(v.name for v in variants.parse_variants(self.variant_names))
        object.__setattr__(self, "variant_names", names)
        for flag, value, what in (
            ("frames", self.frames, "keyframes"),
            ("workers", self.workers, "processes"),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise BadInput(f"--{flag} must be a positive number of {what}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise BadInput(f"--seed must be an integer, got {self.seed!r}")
        if not isinstance(self.teacher, str) or not self.teacher:
            raise BadInput(f"--teacher must name a teacher, got {self.teacher!r}")
        if self.teacher_options is not None and not isinstance(self.teacher_options, Mapping):
            raise BadInput(
                f"teacher options must be a mapping of names to values, got {self.teacher_options!r}"
            )
        object.__setattr__(self, "teacher_options", dict(self.teacher_options or {}))
        if not isinstance(self.temporal, bool):
            raise BadInput(f"--temporal is a flag (True or False), got {self.temporal!r}")
        if self.engine not in ENGINES:
            raise BadInput(f"--engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.reader not in READERS:
            raise BadInput(f"--reader must be one of {', '.join(READERS)}, got {self.reader!r}")
        if self.engine != "ray" and self.ray_address is not None:
            raise BadInput("--ray-address applies only to --engine ray")
