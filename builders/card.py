"""The dataset card (README.md) of a built folder: YAML front matter for `load_dataset` + prose.

The YAML declares the configs with their split globs and `dataset_info` features (so ClassLabel
and Image columns come back typed); the prose says what every column means, how the folder was
built and its limitations. The text is a pure function of the build's facts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import msgspec
import yaml

from moral_bench import render
from moral_bench.builders.card_columns import COLUMN_DOCS, OUTCOME_DOC
from moral_bench.builders.folder import DEFAULT_CONFIG, data_files_glob, features_of
from moral_bench.builders.stage2_select import STRATIFIED_TYPES, EvalSplitSummary
from moral_bench.manifest import Manifest
from moral_bench.spec import (
    ACTIONS,
    DEFAULT_ACTION_MIX,
    EVAL_PER_TYPE,
    PAPER_EB_RECORDS,
    PAPER_Q5_RECORDS,
    QUESTION_TYPES,
    SPLITS,
    TEMPORAL_CONFIG,
)
from moral_bench.spec import DATASET_CONFIGS as CONFIGS

LICENSE = "cc-by-nc-sa-4.0"

CITATION = """\
@misc{moral,
  title  = {MoRAL: Sensor-Grounded BEV Reasoning for Compact VLMs toward Edge-Oriented Autonomous Driving},
  note   = {moral-bench implements the benchmark of this paper}
}

@inproceedings{caesar2020nuscenes,
  title     = {nuScenes: A multimodal dataset for autonomous driving},
  author    = {Caesar, Holger and Bankiti, Varun and Lang, Alex H. and Vora, Sourabh and Liong, Venice Erin
               and Xu, Qiang and Krishnan, Anush and Pan, Yu and Baldan, Giancarlo and Beijbom, Oscar},
  booktitle = {CVPR},
  year      = {2020}
}"""


@dataclass(frozen=True)
class CardFacts:
    """What the card states about one build. `rows[config][split]` and `num_bytes[config][split]`
    hold only the non-empty splits; `download_size[config]` = bytes of the config's shards.
    `eval_per_type` is the --eval-per-type option (None = the default n), `eval_set` the
    summary of every non-empty evaluation split (stage2_select.eval_summary of its accepted records)."""

    dataset_version: str
    package_version: str
    source: str
    source_version: str
    seed: int
    teacher: str
    teacher_options: Mapping[str, object]  # as recorded in the manifest (no credentials)
    frames_requested: int
    candidates: int  # keyframes in the source
    frames: Mapping[str, int]  # split -> selected keyframes
    scenes: Mapping[str, int]  # split -> scenes (of the source)
    rows: Mapping[str, Mapping[str, int]]
    num_bytes: Mapping[str, Mapping[str, int]]
    download_size: Mapping[str, int]
    rejected: int
    versions: Mapping[str, str]
    eval_per_type: int | None = None
    eval_set: Mapping[str, EvalSplitSummary] = field(default_factory=dict)
    action_mix: str = DEFAULT_ACTION_MIX  # --action-mix: the mix of the decision records
    # keyframes dropped by --skip-bad-frames (manifest "skipped_frames": sample_token, file, problem)
    skipped_frames: Sequence[Mapping[str, str]] = ()
    # the evaluation variants built (builders/variants.py `Variant.as_dict`), none by default
    variants: Sequence[Mapping] = ()
    # build --temporal: the manifest's `temporal` block (K, offsets, agreement), else None
    temporal: Mapping | None = None


def card_facts(
    manifest: Manifest,
    num_bytes: Mapping[str, Mapping[str, int]],
    download_size: Mapping[str, int],
    eval_set: Mapping[str, EvalSplitSummary],
) -> CardFacts:
    """What the card states, read from the build's manifest, plus what only the card shows: the
    arrow bytes and shard bytes per config and the evaluation splits' summaries."""
    variants = manifest.variants or {}
    return CardFacts(
        dataset_version=manifest.dataset_version,
        package_version=manifest.package_version,
        source=manifest.source,
        source_version=manifest.source_version,
        seed=manifest.seed,
        teacher=manifest.teacher.name,
        teacher_options=manifest.teacher.options,
        frames_requested=manifest.frames_requested,
        candidates=manifest.candidates,
        frames={s: len(manifest.splits[s]) for s in SPLITS},
        scenes={s: sum(v == s for v in manifest.scenes.values()) for s in SPLITS},
        rows={**manifest.rows, **variants.get("rows", {})},
        num_bytes=num_bytes,
        download_size=download_size,
        rejected=manifest.rejections["rejected"],
        versions={
            "package": manifest.package_version,
            "spec": manifest.spec_version,
            "renderer": manifest.renderer_version,
            "png_encoder": render.PNG_ENCODER_LABEL,  # the BEV PNG bytes depend on it
            "schema": manifest.schema_version,
            "rubric": manifest.rubric_version,
        },
        eval_per_type=manifest.eval_per_type["requested"],
        eval_set=dict(eval_set),
        action_mix=manifest.action_mix,
        skipped_frames=tuple(manifest.skipped_frames),
        variants=tuple(variants.get("built", ())),
        temporal=msgspec.to_builtins(manifest.temporal) if manifest.temporal is not None else None,
    )


def front_matter(facts: CardFacts) -> dict:
    """The YAML header: each config (the variant configs last) with data_files for its non-empty
    splits and its dataset_info. A config without rows is not declared: globs that match nothing
    would make loading it fail obscurely."""
    configs, infos = [], []
    for config in [*CONFIGS, *(c for c in facts.rows if c not in CONFIGS)]:
        splits = [s for s in SPLITS if facts.rows[config].get(s, 0) > 0]
        if not splits:
            continue
        entry = {"config_name": config}
        if config == DEFAULT_CONFIG:
            entry["default"] = True
        entry["data_files"] = [{"split": s, "path": data_files_glob(config, s)} for s in splits]
        configs.append(entry)
        split_infos = [
            {"name": s, "num_bytes": facts.num_bytes[config][s], "num_examples": facts.rows[config][s]}
            for s in splits
        ]
        infos.append(
            {
                "config_name": config,
                "features": features_of(config, facts.temporal is not None)._to_yaml_list(),
                "splits": split_infos,
                "download_size": facts.download_size.get(config, 0),
                "dataset_size": sum(facts.num_bytes[config][s] for s in splits),
            }
        )
    return {
        "pretty_name": "moral-bench",
        "license": LICENSE,
        "language": ["en"],
        "task_categories": ["visual-question-answering", "image-text-to-text"],
        "tags": ["autonomous-driving", "nuscenes", "bev", "radar", "lidar", "chain-of-thought"],
        "configs": configs,
        "dataset_info": infos,
    }


def variants_section(facts: CardFacts) -> str:
    """The card's `## Variants` section (empty without variants)."""
    if not facts.variants:
        return ""

    def configs(v) -> list[str]:  # a --temporal build: every stage-2 variant has a temporal config too
        temporal = facts.temporal is not None and f"stage2-{v['name']}" in v["configs"]
        return [*v["configs"], *([f"{TEMPORAL_CONFIG}-{v['name']}"] if temporal else [])]

    rows = [[v["name"], v["version"], v["kind"], ", ".join(f"`{c}`" for c in configs(v)), v["description"]]
            for v in facts.variants]  # fmt: skip
    return (
        "\n## Variants\n\nEvaluation variants of the validation and test splits (docs/variants.md): each\n"
        "record keeps its clean record's id and truth columns; only the student inputs change, so a run\n"
        "on a variant config pairs record by record with the clean run (`moral-bench compare`).\n\n"
        + _table(["variant", "version", "kind", "configs", "what changes"], rows)
        + "\n"
    )


def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _shortfall(summary: EvalSplitSummary, qt: str) -> str:
    rejected = summary.chosen[qt] - summary.records[qt]
    return f"`{qt}` {summary.records[qt]}" + (f" ({rejected} rejected)" if rejected else "")


_MIX_TEXT = {
    "paper": "Decision records follow the `paper` action mix (`--action-mix paper`, the default): the\n"
    f"paper's share of EMERGENCY_BRAKE, {PAPER_EB_RECORDS} of {PAPER_Q5_RECORDS} (floor(n x {PAPER_EB_RECORDS} / "
    f"{PAPER_Q5_RECORDS} + 0.5) records), the rest split as\n"
    "evenly as possible over MAINTAIN, MONITOR and BRAKE (leftovers in that order). action_accuracy\n"
    "and severity depend on the mix (a constant EMERGENCY_BRAKE answer is right on every\n"
    "EMERGENCY_BRAKE record); EB recall, per-class recall and balanced_accuracy do not.",
    "even": "Decision records follow the `even` action mix (`--action-mix even`, as in v1.1): the four\n"
    "actions as evenly as the split allows.",
}


def _mix_cell(summary: EvalSplitSummary, qt: str, action: str) -> str:
    """`3`, or `3 (2)`: the achieved records of an action and, where it differs, the target."""
    got = summary.actions[qt][action]
    target = summary.target_actions.get(qt, {}).get(action, got)
    return str(got) if got == target else f"{got} ({target})"


def _mix_shortfall(split: str, summary: EvalSplitSummary, qt: str) -> str:
    short = [a for a in ACTIONS if summary.actions[qt][a] < summary.target_actions[qt][a]]
    k = summary.shortfall[qt]
    return (
        f"- {split} `{qt}`: {k} record{'s' if k != 1 else ''} of the target could not be supplied at "
        f"{'their' if k != 1 else 'its'} action (too few keyframes of {', '.join(short) or 'an action'}); "
        "the other actions filled the shortfall where the split had more"
    )


def eval_set_section(facts: CardFacts) -> str:
    """The card's "Evaluation set" section (SPEC 7, v1.1, v1.2): per evaluation split n, the records
    per question type and the Q5/Q8 action mix beside its target, with any shortfall."""
    rule = (
        f"n = {facts.eval_per_type} (`--eval-per-type {facts.eval_per_type}`)"
        if facts.eval_per_type is not None
        else f"n = min({EVAL_PER_TYPE}, keyframes of the split)"
    )
    text = f"""Stage-2 `validation` and `test` hold the same number n of records for every question type, so a
composite over the eight types weighs them equally (as the paper's 2,304 = 8 x 288 records do):
{rule}.
Within a type every record comes from a different keyframe while keyframes last; decision and
counterfactual records are drawn first, stratified by their (counterfactual) required action,
then the other types from the least-used keyframes. `train` keeps several records per keyframe.
{_MIX_TEXT.get(facts.action_mix, f"Decision records follow the `{facts.action_mix}` action mix.")}
Counterfactual records are always drawn evenly by their counterfactual action. Where a split holds
too few keyframes of an action, all of them are taken and the shortfall is filled evenly from the
other actions."""
    if not facts.eval_set:
        return text + "\n\nThis build has no validation or test keyframes."
    summaries = [(s, facts.eval_set[s]) for s in SPLITS if s in facts.eval_set]
    records = _table(
        ["split", "n", "keyframes", "keyframes used", *(f"`{qt}`" for qt in QUESTION_TYPES)],
        [[s, e.n, e.frames, e.frames_used, *(e.records[qt] for qt in QUESTION_TYPES)] for s, e in summaries],
    )
    mix = _table(
        ["split", "question type", "mix", *ACTIONS, "shortfall"],
        [
            [s, f"`{qt}`", e.action_mix if qt == "decision" else "even",
             *(_mix_cell(e, qt, a) for a in ACTIONS), e.shortfall.get(qt, 0)]
            for s, e in summaries
            for qt in STRATIFIED_TYPES
        ],
    )  # fmt: skip
    mix_short = [
        _mix_shortfall(s, e, qt) for s, e in summaries for qt in STRATIFIED_TYPES if e.shortfall.get(qt, 0)
    ]
    mix_text = "\n\n" + "\n".join(mix_short) if mix_short else ""
    short = [
        f"- {s} (n = {e.n}): {', '.join(_shortfall(e, qt) for qt in e.short_types)}"
        for s, e in summaries
        if e.short_types
    ]
    if short:
        # say why: the split had no more such questions, or the teacher's checks rejected some
        short.insert(
            0,
            "Types built with fewer than n records (the split has no more such questions; "
            "`(k rejected)`: k answers failed the teacher's checks and were not replaced):\n",
        )
    short_text = "\n\n" + "\n".join(short) if short else ""
    return f"""{text}

Records built per question type:

{records}

Truth-action mix of the decision and counterfactual records (records per truth action, the mix's
target in brackets where the count differs from it; shortfall: records of the target the split's
keyframes could not supply at their action):

{mix}{mix_text}{short_text}"""


def _share(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.1f}%"


def temporal_section(facts: CardFacts) -> str:
    """The card's "Temporal config" section (build --temporal only): K pinned, the image times,
    the outcome check and the agreement of the section-3 rule with it, per split."""
    t = facts.temporal
    if t is None:
        return ""
    times = ", ".join("t" if o == 0 else f"t - {-o:.1f} s" for o in t["offsets_s"])
    rows = [
        [s, t["keyframes"].get(s, 0), a["scored"], a["conflicts"], a["clear"],
         f"{a['eb_without_conflict']} ({_share(a['eb_clear_share'])})",
         f"{a['conflict_called_maintain']} ({_share(a['conflict_maintain_share'])})",
         a["rear_conflicts"], a["unscored"]]
        for s in SPLITS if (a := t["agreement"].get(s)) is not None and t["keyframes"].get(s, 0)
    ]  # fmt: skip
    table = _table(
        ["split", "keyframes", "scored", "conflict", "clear", "rule EB, no conflict", "conflict, rule MAINTAIN",
         "rear conflict", "unscored"],
        rows,
    )  # fmt: skip
    return f"""
## Temporal config

`{t["config"]}` (SPEC section 14): K = {t["k"]} BEV images per record, at {times} (the nominal
times; `image_offsets_s` holds each record's from the keyframe timestamps), each drawn in the ego
frame of t, plus CAM_FRONT and the telemetry of t. Every keyframe with {t["k"] - 1} keyframes before
it in its scene is a record keyframe, whatever `--frames` kept: the test split holds every such
keyframe of the test scenes, so consecutive decisions are comparable and the action mix is the
natural one (balanced_accuracy is its headline). Questions: `track_closing` (closing speed and TTC
from the distances at the oldest image and at t), `zone_history` (the zone a moving object held at
the oldest image) and `decision_confirmed` (EMERGENCY_BRAKE only for a threat already one at the
previous keyframe).

Outcome check: the ego held at its speed and yaw rate of t for {t["outcome_horizon_s"]:g} s
(MAINTAIN); a conflict is an annotated box meeting its footprint (4.1 x 1.8 m, widened 0.5 m each
side: narrower than the section-3 corridor) ahead of the rear axle; from behind it is a rear
conflict, counted apart; a keyframe with less than that much scene after it is unscored. Real
drivers reacted, so a conflict means "had the ego not reacted". Agreement of the section-3 rule
(the single-frame required action at t) with the outcome, over the record keyframes:

{table}
"""


def render_card(facts: CardFacts) -> str:
    """The full README.md text."""
    yaml_text = yaml.safe_dump(front_matter(facts), sort_keys=False, allow_unicode=True, width=1000)
    return f"---\n{yaml_text}---\n\n" + _overview(facts) + _how_built(facts) + _limitations(facts)


def _overview(facts: CardFacts) -> str:
    """The card from its title to its columns: what the data is, its splits and counts."""
    configs = [*CONFIGS, *([TEMPORAL_CONFIG] if facts.temporal is not None else [])]
    counts = _table(["config", *SPLITS], [[c, *(facts.rows[c].get(s, 0) for s in SPLITS)] for c in configs])
    frames = _table(
        ["split", "scenes", "keyframes"],
        [[s, facts.scenes.get(s, 0), facts.frames.get(s, 0)] for s in SPLITS],
    )
    columns = []
    for config in configs:
        docs = dict(COLUMN_DOCS[config])
        if config == "stage2" and facts.temporal is not None:
            docs["truth_outcome"] = OUTCOME_DOC
        columns.append(f"### `{config}`\n")
        columns.append(_table(["column", "meaning"], [[f"`{c}`", d] for c, d in docs.items()]))
        columns.append("")
    source_line = (
        f"a **synthetic** nuScenes-format dataroot (`{facts.source_version}`, written by `moral-bench synth`); "
        "its numbers say nothing about real driving"
        if facts.source == "synth"
        else f"nuScenes `{facts.source_version}`"
    )
    return f"""# moral-bench {facts.dataset_version}

Sensor-grounded bird's-eye-view (BEV) reasoning data for compact vision-language models,
built by moral-bench {facts.package_version} from {source_line}.
Every keyframe becomes a deterministic 896 x 896 BEV image that encodes LiDAR points
coloured by distance band, radar returns as motion wedges and range rings; `stage1` teaches
reading the image (grounding), `stage2` asks eight kinds of physics questions with
chain-of-thought targets.

```python
from datasets import load_dataset
stage1 = load_dataset("path/to/this/folder")                  # default config: stage1
test = load_dataset("path/to/this/folder", "stage2", split="test")
```

## Splits

Splits are by scene and never mix scenes: `train` and `validation` come from the source's
train scenes (`validation` = a fixed 10% of them, at least one, chosen by the SHA-256 of the
scene name), `test` = the source's val scenes. `manifest.json` lists the split of every scene
and the sample tokens of every split.

{frames}

Rows per config and split:

{counts}

## Evaluation set

{eval_set_section(facts)}
{temporal_section(facts)}
## Columns

{chr(10).join(columns)}
"""


def _how_built(facts: CardFacts) -> str:
    """The card's "How it was built" section, with its versions table."""
    if facts.frames_requested < facts.candidates:
        selection = (
            f"Each of the source's {facts.candidates} keyframes is scored (SPEC section 5: LiDAR band\n"
            "   diversity, class diversity, object count, ego motion, radar wedges, visibility) and the\n"
            f"   top {facts.frames_requested} are kept, ties by sample token."
        )
    else:
        selection = (
            f"All {facts.candidates} keyframes of the source are kept (--frames {facts.frames_requested})."
        )
    eval_option = "" if facts.eval_per_type is None else f" --eval-per-type {facts.eval_per_type}"
    eval_option += f" --action-mix {facts.action_mix}" + (" --temporal" if facts.temporal is not None else "")
    teacher = facts.teacher
    if facts.teacher_options:
        teacher += " (" + ", ".join(f"{k}={v}" for k, v in facts.teacher_options.items()) + ")"
    versions = _table(["component", "version"], [[k, v] for k, v in facts.versions.items()])
    return f"""## How it was built

```
moral-bench build --dataroot <dataroot> --version {facts.source_version} --out <folder> \\
    --frames {facts.frames_requested} --teacher {facts.teacher} --dataset-version {facts.dataset_version} --seed {facts.seed}{eval_option}
```

1. {selection}
2. Each kept keyframe is rendered (renderer v1) and its image truth, 15-field detections
   and physics are computed; stage-1 records (scan, verify, compare) and stage-2 questions
   are derived from them.
3. Stage-2 questions are chosen per split: in `train` the decision and counterfactual ones
   are stratified by required action; `validation` and `test` keep n per question type (see
   "Evaluation set"). The `{teacher}` teacher writes the chain of thought, and every output passes the 11
   hard rejection criteria; {facts.rejected} rejected outputs were dropped
   (`rejection_report.json` counts them per criterion).
4. Rows are written as parquet shards with embedded images; `manifest.json` records the
   SHA-256 of every file (`moral-bench verify <folder>` checks them).

Seed: {facts.seed}. The build is deterministic: the same source, options and package
version give byte-identical files, whatever the number of worker processes.

### Versions

{versions}

"""


def _limitations(facts: CardFacts) -> str:
    """The card's known limitations (with any empty split and dropped keyframe), variants,
    license and citation."""
    empty = [f"{c}/{s}" for c in CONFIGS for s in SPLITS if facts.rows[c].get(s, 0) == 0]
    empty_line = (
        f"- Splits without rows are not declared in `configs` and have no shard: {', '.join(empty)}.\n"
        if empty
        else ""
    )
    skipped = facts.skipped_frames
    skipped_line = "".join(
        [f"- {len(skipped)} keyframe(s) were dropped (--skip-bad-frames) for a bad source file:\n"]
        + [f"  `{b['sample_token']}`: `{b['file']}`: {b['problem']}\n" for b in skipped]
        if skipped
        else []
    )
    return f"""## Known limitations

- Truth is what the BEV image can show: objects without LiDAR or radar points, or beyond
  50 m, are not visible and appear in no record.
- Radar wedges show only reliable returns moving at >= 0.5 m/s; static hazards appear only
  as LiDAR points.
- The `template` teacher writes rule-based chains of thought: fluent variety is low, and its
  targets teach the format and the physics, not free-form reasoning.
- Stratification of decision/counterfactual questions is as even as the source allows; rare
  actions (EMERGENCY_BRAKE) remain rare in small builds.
- Evaluation records rejected by the teacher's checks are not replaced: a type then holds
  fewer than n records (the "Evaluation set" tables state what was built).
{empty_line}{skipped_line}{variants_section(facts)}
## License

{LICENSE}, inherited from nuScenes (non-commercial use, share alike).

## Citation

```bibtex
{CITATION}
```
"""
