"""The inspect_ai tasks `moral_bench/stage1`, `moral_bench/stage2` and `moral_bench/stage2_temporal`
(docs/harnesses.md).

    inspect eval moral_bench/stage2 --model vllm/nvidia/Cosmos-Reason2-2B \\
        -T dataset=out/moral-bench -T split=test -T condition=B [-T config=stage2-no_lidar]
    inspect eval moral_bench/stage2_temporal --model ... -T dataset=out/moral-bench \\
        [-T config=stage2-temporal-no_lidar]

Registered through the package's `inspect_ai` entry point (pyproject.toml). A sample is one record,
its input exactly the ModelInput `moral-bench predict --condition` sends (the one prompt builder,
baselines/conditions.py), images as data URIs; `config` takes any config of the task's stage the
folder holds (a variant answers like its stage). Decoding is the paper's: temperature 0, the stage's
max_new_tokens, repetition penalty 1.3 in the body where the provider forwards it
(PENALTY_PROVIDERS); each sample's store records what was sent (`moral_bench:decoding`, read back
by `moral-bench import-log`). The scorer compares each output with its truth through the facts
`moral-bench score` uses (baselines/harnesses/facts.py); the one metric, `moral_bench`, reports
every SPEC section 10 / 14 metric as `score` computes it, with its scene-bootstrap interval.
"""

from __future__ import annotations

from inspect_ai import Task, task
from inspect_ai.dataset import MemoryDataset, Sample
from inspect_ai.model import (
    ChatMessageSystem,
    ChatMessageUser,
    ContentImage,
    ContentReasoning,
    ContentText,
    GenerateConfig,
    ModelName,
    ModelOutput,
    get_model,
)
from inspect_ai.scorer import Metric, SampleScore, Score, Target, metric, scorer
from inspect_ai.solver import Generate, TaskState, solver

from moral_bench.baselines.conditions import CONDITION_NOTES, check_condition
from moral_bench.baselines.harnesses.facts import INSPECT_TASKS, RecordScorer, check_config, evaluate_records
from moral_bench.baselines.predict import DEFAULT_MAX_NEW_TOKENS, model_inputs
from moral_bench.dataset import base_config
from moral_bench.errors import BadInput
from moral_bench.media import data_uri
from moral_bench.models import REPETITION_PENALTY
from moral_bench.spec import BOOTSTRAP_SAMPLES, TEMPORAL_CONFIG

PENALTY_PROVIDERS: frozenset[str] = frozenset({"vllm", "sglang", "openai-api"})
"""inspect providers that forward `repetition_penalty` in the request body: vLLM's and SGLang's
servers and any OpenAI-compatible endpoint (openai-api/<service>, e.g. a `vllm serve`). inspect's
other providers (hf, the hosted APIs) have no such parameter: they decode greedily without it."""
DECODING_KEY = "moral_bench:decoding"
"""The sample store key holding the decoding a sample was generated with."""
PACKAGE = "moral_bench"


def _task_name(name: str) -> str:
    """The registration name that makes the task `moral_bench/<name>`: inspect prefixes a task's
    name with the installed package it sees the task come from, and sees none where an egg-info
    in the working folder (a checkout's root) shadows the editable install."""
    from inspect_ai._util.package import get_installed_package_name

    return name if get_installed_package_name(_task_name) == PACKAGE else f"{PACKAGE}/{name}"


def samples(dataset: str, config: str, split: str, condition: str) -> list[Sample]:
    """The split's records as inspect Samples for the condition, in dataset order."""
    records = RecordScorer(dataset, config, split)
    out = []
    for item in model_inputs(dataset, config, split, condition):
        images = [ContentImage(image=data_uri(image.data, image.mime)) for image in item.images]
        truth = records.truths[records.index[item.id]]
        out.append(
            Sample(
                id=item.id,
                input=[
                    ChatMessageSystem(content=item.system),
                    ChatMessageUser(content=[*images, ContentText(text=item.text)]),
                ],
                metadata={"frame_id": truth.frame_id, "type": records.kind(item.id), "condition": condition},
            )
        )
    return out


def output_text(output: ModelOutput) -> tuple[str, str | None]:
    """(the output text, the separated reasoning trace or None) of a model output, as `predict`
    records them: a provider's reasoning blocks (vLLM's `reasoning`) apart from the answer text."""
    content = output.message.content if output.choices else ""
    if isinstance(content, str):
        return content, None
    reasoning = [part.reasoning for part in content if isinstance(part, ContentReasoning)]
    return output.completion, ("\n".join(reasoning) if reasoning else None)


@solver
def paper_generate(repetition_penalty: float | None = REPETITION_PENALTY):
    """Generate once with the paper's decoding: the repetition penalty in the request body where
    the active model's provider takes it; the sample's store records the decoding used."""

    async def solve(state: TaskState, generate: Generate) -> TaskState:
        provider = ModelName(get_model()).api
        applied = repetition_penalty if repetition_penalty and provider in PENALTY_PROVIDERS else None
        decoding = {
            "provider": provider,
            "repetition_penalty": applied,
            "repetition_penalty_asked": repetition_penalty,
        }
        state.store.set(DECODING_KEY, decoding)
        extra = {} if applied is None else {"extra_body": {"repetition_penalty": applied}}
        return await generate(state, tool_calls="none", **extra)

    return solve


@metric(name="moral_bench")
def moral_bench_metrics(stage: str, bootstrap_samples: int = BOOTSTRAP_SAMPLES) -> Metric:
    """Every SPEC section 10 metric of the scored samples, as `moral-bench score` computes them:
    `<metric>`, `<metric>.ci_low` / `.ci_high` (the scene bootstrap), `<question_type>.<metric>`."""

    def compute(scores: list[SampleScore]) -> dict[str, float]:
        records = [s.score.metadata for s in scores if s.score.metadata]
        return evaluate_records(stage, records, samples=bootstrap_samples)

    return compute


@scorer(metrics=[])
def moral_bench_scorer(dataset: str, config: str, split: str):
    """Compare each output with its record's truth (baselines/harnesses/facts.py)."""
    records = RecordScorer(dataset, config, split)

    async def score(state: TaskState, target: Target) -> Score:
        text, reasoning = output_text(state.output)
        facts = records.facts(str(state.sample_id), text, reasoning)
        rules = ", ".join(facts["rules"]) or "none"
        return Score(
            value=facts["value"],
            answer=facts["answer"],
            explanation=f"{facts['type']}: parsed {facts['parsed']}, degeneration rules fired: {rules}",
            metadata=facts,
        )

    return score


def _registered(stage: str, doc: str):
    """Register the task `moral_bench/<INSPECT_TASKS[stage]>` of one stage: its -T options are the
    task function's parameters (the same for every stage), `doc` its docstring."""

    def build(
        dataset: str | None = None,
        split: str = "test",
        condition: str = "B",
        config: str | None = None,
        repetition_penalty: float | None = REPETITION_PENALTY,
        max_tokens: int | None = None,
        bootstrap_samples: int = BOOTSTRAP_SAMPLES,
    ) -> Task:
        name = f"{PACKAGE}/{INSPECT_TASKS[stage]}"
        if not dataset:
            raise BadInput(f"{name} needs -T dataset=PATH (a moral-bench dataset folder)")
        try:
            config = check_config(dataset, config or stage, stage)
        except BadInput as exc:
            other = INSPECT_TASKS.get(base_config(config or stage))
            if other is None or other == INSPECT_TASKS[stage]:
                raise
            raise BadInput(
                f"{exc}; the {base_config(config)} configs are the task {PACKAGE}/{other}'s"
            ) from None
        condition = check_condition(condition, stage)
        max_tokens = max_tokens or DEFAULT_MAX_NEW_TOKENS[stage]
        return Task(
            name=name,
            dataset=MemoryDataset(samples(dataset, config, split, condition), name=f"{config}/{split}"),
            solver=paper_generate(repetition_penalty),
            scorer=moral_bench_scorer(dataset, config, split),
            metrics=[moral_bench_metrics(base_config(config), bootstrap_samples)],
            config=GenerateConfig(temperature=0.0, max_tokens=max_tokens),
            metadata={
                "moral_bench": {
                    "dataset": str(dataset),
                    "config": config,
                    "split": split,
                    "condition": condition,
                    "condition_note": CONDITION_NOTES[condition],
                }
            },
        )

    build.__name__ = build.__qualname__ = INSPECT_TASKS[stage]
    build.__doc__ = doc
    return task(name=_task_name(INSPECT_TASKS[stage]))(build)


stage1 = _registered(
    "stage1",
    """Stage 1 (grounding: scan, verify, compare) of a moral-bench dataset folder; `config`: stage1
    or any stage1 variant config the folder holds.""",
)
stage2 = _registered(
    "stage2",
    """Stage 2 (physics QA, eight question types) of a moral-bench dataset folder; `config`: stage2
    or any stage2 variant config the folder holds (stage2-no_lidar, ...); stage2-temporal is the
    task stage2_temporal's.""",
)
stage2_temporal = _registered(
    TEMPORAL_CONFIG,
    """The temporal config (SPEC section 14: track closing, zone history, confirmed decision over K
    bird's-eye views and CAM_FRONT) of a moral-bench dataset folder; `config`: stage2-temporal or
    any of its variant configs the folder holds (stage2-temporal-no_lidar, ...); condition B, C or
    D (A's six cameras exist for one keyframe only).""",
)
