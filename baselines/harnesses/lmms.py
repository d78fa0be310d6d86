"""The lmms-eval task folder of a dataset (`moral-bench lmms-task`, docs/harnesses.md).

    moral-bench lmms-task --dataset out/moral-bench --out tasks/ --config stage2 \\
        [--config stage2-temporal]
    lmms-eval --model openai_compatible --model_args model_version=nvidia/Cosmos-Reason2-2B \\
        --include_path tasks/ --tasks moral_bench_stage2_test_B --log_samples --output_path runs/

Each task is a YAML file (reading the split's parquet shards) and a utils module binding LmmsTask
to its dataset, config, split and condition, so the functions lmms-eval calls are the package's:
the ModelInput `moral-bench predict --condition` sends (the one prompt builder), the record's facts
(baselines/harnesses/facts.py), and aggregations that evaluate them as `moral-bench score` does (in
dataset order, whatever order lmms-eval hands them in). lmms-eval reports point estimates; the
intervals are `moral-bench score`'s of `moral-bench import-log` of the samples file.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from moral_bench.baselines.conditions import SYSTEM_PROMPT, ModelInput, check_condition
from moral_bench.baselines.harnesses.facts import RecordScorer, check_config, evaluate_records
from moral_bench.baselines.predict import DEFAULT_MAX_NEW_TOKENS, model_inputs
from moral_bench.dataset import base_config, open_dataset
from moral_bench.errors import BadInput
from moral_bench.integrity import atomic_write
from moral_bench.metrics.registry import metrics_for
from moral_bench.models import REPETITION_PENALTY
from moral_bench.spec import ACTIONS, BANDS, BOOTSTRAP_SAMPLES

HARNESS = "lmms-eval"
_PARTS = {"by_band": BANDS, "by_action": ACTIONS}


def metric_names(stage: str) -> list[str]:
    """The lmms-eval metrics of a stage: every SPEC section 10 metric in results order, a band or
    action map as one metric a part (`ring_accuracy.0-5m`); the confusion matrix is left to
    `moral-bench score` (lmms-eval's aggregations are numbers)."""
    out = []
    for m in metrics_for(stage):
        if m.kind == "matrix":
            continue
        if m.kind in _PARTS:
            out.extend(f"{m.name}.{part}" for part in _PARTS[m.kind])
        else:
            out.append(m.name)
    return out


@dataclass(frozen=True)
class LmmsSpec:
    """What one task folder's utils module is bound to."""

    dataset: str
    config: str
    split: str
    condition: str
    task: str
    bootstrap_samples: int = BOOTSTRAP_SAMPLES


class LmmsTask:
    """The functions an lmms-eval task calls, for one LmmsSpec (`bind` keeps one per spec, so every
    copy of the utils module lmms-eval loads shares the truth and the inputs)."""

    def __init__(self, spec: LmmsSpec):
        self.spec = spec
        self.stage = base_config(spec.config)
        self.records = RecordScorer(spec.dataset, spec.config, spec.split)
        self._inputs: dict[str, ModelInput] | None = None
        self._evaluated: dict[str, dict] = {}

    def model_input(self, doc: dict) -> ModelInput:
        """The ModelInput of a document's record (by its id), read from the dataset folder."""
        if self._inputs is None:
            spec = self.spec
            self._inputs = {
                m.id: m for m in model_inputs(spec.dataset, spec.config, spec.split, spec.condition)
            }
        record_id = str(doc["id"])
        if record_id not in self._inputs:
            raise BadInput(
                f"document id {record_id!r} is not a record of {self.spec.config}/{self.spec.split}"
            )
        return self._inputs[record_id]

    def doc_to_visual(self, doc: dict) -> list:
        return [image.pil() for image in self.model_input(doc).images]

    def doc_to_text(self, doc: dict, lmms_eval_specific_kwargs: dict | None = None) -> str:
        return self.model_input(doc).text

    def doc_to_target(self, doc: dict) -> str:
        return ""  # the truth is the scorer's (process_results), not a reference string

    def doc_to_messages(self, doc: dict, lmms_eval_specific_kwargs: dict | None = None) -> list[dict]:
        """The system prompt, then one user turn: the images first, then the text (conditions.py)."""
        item = self.model_input(doc)
        return item.messages([{"type": "image", "url": image.pil()} for image in item.images])

    def process_results(self, doc: dict, results: list[str]) -> dict[str, dict]:
        """The document's facts (with the output and what the task ran) under every metric name."""
        output = results[0] if results else ""
        spec = self.spec
        record = {
            "harness": HARNESS,
            "task": spec.task,
            "dataset": spec.dataset,
            "config": spec.config,
            "split": spec.split,
            "condition": spec.condition,
            "output": output,
            **self.records.facts(str(doc["id"]), output),
        }
        return dict.fromkeys(metric_names(self.stage), record)

    def evaluated(self, items: list[dict]) -> dict[str, float]:
        """The flat metrics of the documents' facts, computed once for the same documents."""
        key = hashlib.sha256(
            json.dumps([[r["id"], r["row"], r["output_key"]] for r in items]).encode()
        ).hexdigest()
        if key not in self._evaluated:
            self._evaluated[key] = evaluate_records(self.stage, items, samples=self.spec.bootstrap_samples)
        return self._evaluated[key]

    def aggregation(self, name: str):
        """lmms-eval's aggregation of one metric: its value over every document (None: undefined)."""

        def aggregate(items: list[dict]) -> float | None:
            return self.evaluated(items).get(name)

        aggregate.__name__ = f"aggregate_{name}"
        return aggregate


bind = cache(LmmsTask)


def task_name(config: str, split: str, condition: str) -> str:
    """moral_bench_<config>_<split>_<condition>, dashes as underscores (lmms-eval's --tasks name)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", f"moral_bench_{config}_{split}_{condition}")


def _utils_source(spec: LmmsSpec, stage: str) -> str:
    aggregations = "\n".join(
        f"{_python_name(name)} = _task.aggregation({name!r})" for name in metric_names(stage)
    )
    return f'''"""lmms-eval functions of the task {spec.task}, written by `moral-bench lmms-task`: regenerate, do
not edit (the functions are moral_bench.baselines.harnesses.lmms.LmmsTask's)."""

from moral_bench.baselines.harnesses.lmms import LmmsSpec, bind

_task = bind(
    LmmsSpec(
        dataset={spec.dataset!r},
        config={spec.config!r},
        split={spec.split!r},
        condition={spec.condition!r},
        task={spec.task!r},
        bootstrap_samples={spec.bootstrap_samples!r},
    )
)
doc_to_visual = _task.doc_to_visual
doc_to_text = _task.doc_to_text
doc_to_target = _task.doc_to_target
doc_to_messages = _task.doc_to_messages
process_results = _task.process_results
{aggregations}
'''


def _python_name(metric: str) -> str:
    return "aggregate_" + re.sub(r"[^A-Za-z0-9_]", "_", metric)


def _yaml_source(spec: LmmsSpec, stage: str, shards: list[str], max_new_tokens: int) -> str:
    """The task YAML; every string is written as a JSON string (a YAML double-quoted scalar)."""
    module = f"{spec.task}_utils"
    q = json.dumps
    lines = [
        f"# lmms-eval task {spec.task}, written by `moral-bench lmms-task`: regenerate, do not edit.",
        f"task: {q(spec.task)}",
        'dataset_path: "parquet"',
        "dataset_kwargs:",
        "  data_files:",
        f"    {q(spec.split)}:",
        *(f"      - {q(shard)}" for shard in shards),
        f"test_split: {q(spec.split)}",
        'output_type: "generate_until"',
        f"doc_to_messages: !function {module}.doc_to_messages",
        f"doc_to_visual: !function {module}.doc_to_visual",
        f"doc_to_text: !function {module}.doc_to_text",
        f"doc_to_target: !function {module}.doc_to_target",
        f"process_results: !function {module}.process_results",
        "generation_kwargs:",
        f"  max_new_tokens: {max_new_tokens}",
        "  temperature: 0",
        "  do_sample: false",
        f"  repetition_penalty: {REPETITION_PENALTY}",
        "  until: []",
        "metric_list:",
    ]
    direction = {m.name: m.direction for m in metrics_for(stage)}
    for name in metric_names(stage):
        lower = direction[name.split(".")[0]] == "lower"  # a band or action part: its metric's
        lines += [
            f"  - metric: {q(name)}",
            f"    aggregation: !function {module}.{_python_name(name)}",
            f"    higher_is_better: {'false' if lower else 'true'}",
        ]
    lines += [
        "metadata:",
        "  version: 1",
        f"  system_prompt: {q(SYSTEM_PROMPT)}",
        f"  dataset: {q(spec.dataset)}",
        f"  config: {q(spec.config)}",
        f"  condition: {q(spec.condition)}",
    ]
    return "\n".join(lines) + "\n"


def write_task_folder(
    dataset: str | Path, out: str | Path, configs: list[str], split: str = "test", condition: str = "B"
) -> list[Path]:
    """Write `<task>.yaml` and `<task>_utils.py` of each config into `out`; returns the YAML paths."""
    folder = open_dataset(dataset)
    condition = check_condition(condition)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for config in configs:
        check_config(folder.path, config)
        stage = base_config(config)
        check_condition(condition, stage)  # A cannot show a stage2-temporal record
        spec = LmmsSpec(
            str(folder.path.resolve()), config, split, condition, task_name(config, split, condition)
        )
        shards = [str(p.resolve()) for p in folder.shards(config, split)]
        for path, text in (
            (out / f"{spec.task}_utils.py", _utils_source(spec, stage)),
            (out / f"{spec.task}.yaml", _yaml_source(spec, stage, shards, DEFAULT_MAX_NEW_TOKENS[stage])),
        ):
            with atomic_write(path) as handle:
                handle.write(text)
        written.append(out / f"{spec.task}.yaml")
    return written
