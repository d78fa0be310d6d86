"""The reference two-stage MoRAL LoRA training (SPEC section 12).

Stage 1 (grounding): LoRA r=16 on the vision tower's attention only
(model.visual.blocks.N.attn.{qkv,proj}), language model frozen, lr 2e-4 cosine; after
every epoch the validation split is predicted greedily and scored with the project's
scorer, and the epoch with the best zone_f1 is kept.
Stage 2 (physics QA): from the merged Stage-1 weights
(PeftModel.from_pretrained(base, s1).merge_and_unload()), a new adapter with r=8 on the
vision attention and r=16 on every language-model linear layer (rank_pattern), lr 1e-4
cosine, max length 4096, bf16 where the device supports it (fp32 on CPU).

The loop is a plain PyTorch loop equivalent to TRL's prompt/completion SFT: prompt and
completion are tokenised separately and concatenated, only completion tokens (the target
and the end-of-turn token) carry labels. Prompts come from baselines/conditions.py, so a
fine-tuned model is later asked (condition C) exactly what it was taught.

The trainer prints and records the ACTUAL trainable parameter count and per-module ranks.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from moral_bench.baselines.conditions import ModelInput, build_input
from moral_bench.errors import BadInput, require
from moral_bench.models import ADAPTER_LINEAGE, TRAIN_RECORD, load_processor
from moral_bench.results import provenance, read_contracted, schema_problem

VISION_ATTENTION = r"model\.visual\.blocks\.\d+\.attn\.(qkv|proj)"
LM_LINEAR = r"model\.language_model\.layers\.\d+\.(self_attn\.(q|k|v|o)_proj|mlp\.(gate|up|down)_proj)"
VISION_LINEAR = r"model\.visual\.(blocks\.\d+\.(attn\.(qkv|proj)|mlp\.linear_fc[12])|(deepstack_)?merger(_list\.\d+)?\.linear_fc[12])"
"""Every linear layer of the vision tower (blocks and mergers): the paper's 14.4M is r=32 on these."""

MAX_LENGTH = 4096
PAPER_TRAINABLE: dict[str, int] = {"stage1": 14_400_000, "stage2": 52_000_000}
REAL_2B_TRAINABLE: dict[str, int] = {"stage1": 2_359_296, "stage2": 18_612_224}
"""Trainable parameters of the stated ranks on the real Cosmos-Reason2-2B config (REFERENCE.md)."""
PAPER_14M_EXPLAINED = 14_417_920
"""r=32 on every vision linear layer (VISION_LINEAR) of the real 2B config: the paper's 14.4M."""


@dataclass(frozen=True)
class StagePlan:
    """One training stage: which modules get LoRA at which rank, and the optimiser's defaults."""

    name: str  # "stage1" | "stage2"
    vision_rank: int
    lm_rank: int | None  # None: the language model stays frozen
    lr: float
    alpha_ratio: float = 2.0  # lora_alpha = ratio x rank (the paper does not state alpha)
    dropout: float = 0.05
    select_best_by: str | None = None  # validation metric that picks the epoch kept

    @property
    def target_modules(self) -> str:
        if self.lm_rank is None:
            return VISION_ATTENTION
        return f"{VISION_ATTENTION}|{LM_LINEAR}"


STAGES: dict[str, StagePlan] = {
    "stage1": StagePlan("stage1", vision_rank=16, lm_rank=None, lr=2e-4, select_best_by="zone_f1"),
    "stage2": StagePlan("stage2", vision_rank=8, lm_rank=16, lr=1e-4),
}


def stage_plan(stage: str) -> StagePlan:
    """The StagePlan of "stage1" | "stage2", or BadInput."""
    if stage not in STAGES:
        raise BadInput(f"stage must be stage1 or stage2, got {stage!r}")
    return STAGES[stage]


def lora_config(plan: StagePlan):
    """peft.LoraConfig of a stage: one regex over the targets, vision ranks set by rank_pattern."""
    peft = require("peft", "train")
    if plan.lm_rank is None:
        rank, rank_pattern, alpha_pattern = plan.vision_rank, {}, {}
    else:
        # LM layers take the default rank; the vision attention its own, by pattern.
        rank = plan.lm_rank
        rank_pattern = {VISION_ATTENTION: plan.vision_rank}
        alpha_pattern = {VISION_ATTENTION: plan.alpha_ratio * plan.vision_rank}
    return peft.LoraConfig(
        r=rank,
        lora_alpha=plan.alpha_ratio * rank,
        lora_dropout=plan.dropout,
        target_modules=plan.target_modules,
        rank_pattern=rank_pattern,
        alpha_pattern=alpha_pattern,
        bias="none",
    )


def apply_lora(model, plan: StagePlan):
    """Wrap a Qwen3-VL model with the stage's fresh LoRA adapter; every base weight is frozen."""
    peft = require("peft", "train")
    return peft.get_peft_model(model, lora_config(plan))


def trainable_report(peft_model, stage: str) -> dict:
    """ACTUAL trainable parameters and per-module ranks of a PEFT model, with the paper comparison."""
    peft = require("peft", "train")
    trainable = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in peft_model.parameters())
    groups: dict[str, dict] = defaultdict(lambda: {"modules": 0, "rank": set()})
    for name, module in peft_model.named_modules():
        if isinstance(module, peft.tuners.lora.LoraLayer) and "default" in module.r:
            key = re.sub(r"\.\d+\.", ".N.", name.removeprefix("base_model.model."))
            groups[key]["modules"] += 1
            groups[key]["rank"].add(module.r["default"])
    ranks = {
        key: {
            "modules": g["modules"],
            "rank": sorted(g["rank"])[0] if len(g["rank"]) == 1 else sorted(g["rank"]),
        }
        for key, g in sorted(groups.items())
    }
    return {
        "trainable_params": trainable,
        "total_params": total,
        "trainable_fraction": trainable / total if total else 0.0,
        "ranks": ranks,
        "note": (
            f"actual {trainable:,} trainable parameters ({stage}). The paper reports "
            f"{PAPER_TRAINABLE['stage1'] / 1e6:.1f}M (stage 1) and {PAPER_TRAINABLE['stage2'] / 1e6:.0f}M (stage 2); "
            f"at the stated ranks the real Cosmos-Reason2-2B config gives {REAL_2B_TRAINABLE['stage1']:,} and "
            f"{REAL_2B_TRAINABLE['stage2']:,}; the paper's 14.4M equals r=32 on every vision linear layer "
            f"({PAPER_14M_EXPLAINED:,})."
        ),
    }


def meta_trainable_params(stage: str, config=None) -> int:
    """Trainable parameters of a stage's adapter on a config (default: the real 2B), built on the meta device."""
    torch = require("torch", "train")
    transformers = require("transformers", "train")
    from moral_bench.baselines.tiny import cosmos_reason2_2b_config

    with torch.device("meta"):
        model = transformers.Qwen3VLForConditionalGeneration(config or cosmos_reason2_2b_config())
    peft_model = apply_lora(model, stage_plan(stage))
    return sum(p.numel() for p in peft_model.parameters() if p.requires_grad)


# --- examples ------------------------------------------------------------------------------------


@dataclass
class Example:
    """One tokenised training record: prompt ids (images expanded) + completion ids, prompt masked."""

    id: str
    input_ids: list[int]
    labels: list[int]
    mm_token_type_ids: list[int]
    pixel_values: object  # torch.Tensor (patches, patch_dim)
    image_grid_thw: object  # torch.Tensor (images, 3)


def encode_example(processor, item: ModelInput, target: str) -> Example:
    """Tokenise one record for SFT: labels -100 over the prompt, the target + <|im_end|> supervised."""
    prompt = processor.apply_chat_template(item.messages(), tokenize=False, add_generation_prompt=True)
    encoded = processor(text=[prompt], images=[[image.pil() for image in item.images]], return_tensors="pt")
    prompt_ids = encoded["input_ids"][0].tolist()
    completion_ids = processor.tokenizer(target + "<|im_end|>", add_special_tokens=False)["input_ids"]
    mm = encoded["mm_token_type_ids"][0].tolist()
    return Example(
        id=item.id,
        input_ids=prompt_ids + completion_ids,
        labels=[-100] * len(prompt_ids) + completion_ids,
        mm_token_type_ids=mm + [0] * len(completion_ids),
        pixel_values=encoded["pixel_values"],
        image_grid_thw=encoded["image_grid_thw"],
    )


def collate(examples: list[Example], pad_id: int) -> dict:
    """Right-padded batch tensors for Qwen3VLForConditionalGeneration.forward."""
    torch = require("torch", "train")
    width = max(len(e.input_ids) for e in examples)

    def pad(values: list[int], fill: int) -> list[int]:
        return values + [fill] * (width - len(values))

    return {
        "input_ids": torch.tensor([pad(e.input_ids, pad_id) for e in examples]),
        "attention_mask": torch.tensor([pad([1] * len(e.input_ids), 0) for e in examples]),
        "labels": torch.tensor([pad(e.labels, -100) for e in examples]),
        "mm_token_type_ids": torch.tensor([pad(e.mm_token_type_ids, 0) for e in examples]),
        "pixel_values": torch.cat([e.pixel_values for e in examples]),
        "image_grid_thw": torch.cat([e.image_grid_thw for e in examples]),
    }


class TrainingRecords:
    """A split's training rows, streamed from parquet with a seeded shuffle, one row group in memory.

    Order per epoch: the row groups in a random order, the rows of each group in a random
    order (a split's images run to gigabytes; nothing holds them all). `count` is the
    number of rows.
    """

    def __init__(self, dataset: str | Path, stage: str, split: str):
        import pyarrow.parquet as pq

        from moral_bench.baselines.predict import INPUT_COLUMNS
        from moral_bench.dataset import open_dataset

        self.columns = [*INPUT_COLUMNS[stage], "target"]
        self.stage = stage
        self.files = [pq.ParquetFile(shard) for shard in open_dataset(dataset).shards(stage, split)]
        self.groups = [(f, g) for f, parquet in enumerate(self.files) for g in range(parquet.num_row_groups)]
        self.count = sum(parquet.metadata.num_rows for parquet in self.files)

    def epoch(self, generator) -> Iterator[dict]:
        torch = require("torch", "train")
        for gi in torch.randperm(len(self.groups), generator=generator).tolist():
            f, g = self.groups[gi]
            rows = self.files[f].read_row_group(g, columns=self.columns).to_pylist()
            for ri in torch.randperm(len(rows), generator=generator).tolist():
                yield rows[ri]

    def examples(self, processor, generator, max_length: int, dropped: list[str]) -> Iterator[Example]:
        """One epoch of tokenised examples; ids longer than max_length go to `dropped`, never truncated
        (cutting a sequence would cut image tokens or the answer)."""
        for row in self.epoch(generator):
            example = encode_example(processor, build_input(row, self.stage, "C"), str(row["target"]))
            if len(example.input_ids) > max_length:
                dropped.append(example.id)
                continue
            yield example


def forward_backward(net, chunk: list[Example], pad_id: int, device: str, bf16: bool, grad_accum: int = 1):
    """Forward and backward one batch (gradients accumulate); returns (loss, tokens in the batch)."""
    torch = require("torch", "train")
    batch = {k: v.to(device) for k, v in collate(chunk, pad_id).items()}
    with torch.autocast("cuda", dtype=torch.bfloat16, enabled=bf16):
        loss = net(**batch).loss
    (loss / grad_accum).backward()
    return float(loss.detach()), int(batch["attention_mask"].sum())


def optimizer_step(params, optimizer, scheduler, max_grad_norm: float = 1.0) -> None:
    """Clip, step the optimiser and the schedule, clear the gradients."""
    torch = require("torch", "train")
    torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
    scheduler.step()
    optimizer.zero_grad(set_to_none=True)


# --- validation --------------------------------------------------------------------------------


def validation_score(preds: Path, dataset: str | Path, stage: str, split: str, metric: str) -> float:
    """One metric of `moral-bench score` (moral_bench.scoring) over a validation predictions file.

    Only the records the file predicts are scored (the trainer may validate on the first
    N); among those, an unparseable output counts as wrong. A metric without a value (an
    empty denominator) scores 0.
    """
    from moral_bench.scoring import score

    # Intervals are not used to pick an epoch: a small bootstrap keeps validation cheap.
    results = score(preds, dataset, stage, split, allow_missing=True, bootstrap_samples=100)
    value = results["metrics"][metric]
    return float(value) if value is not None else 0.0


# --- the loop ------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What a stage produced: where, its parameter report, and per-epoch figures."""

    stage: str
    out: str
    adapter: str
    merged: str | None
    base_model: str
    report: dict
    epochs: list[dict] = field(default_factory=list)
    best_epoch: int | None = None
    steps: int = 0
    losses: list[float] = field(default_factory=list)
    dropped_too_long: int = 0  # records over max_length in an epoch
    train_s: float = 0.0  # forward/backward/step time, validation excluded
    tokens_per_s: float | None = None
    peak_memory_gb: float | None = None
    device: str = "cpu"
    dtype: str = "float32"
    hyperparameters: dict = field(default_factory=dict)


def load_base(model: str | Path, stage1: str | Path | None, device: str, dtype):
    """The base model (stage 2: with the Stage-1 adapter merged in) and its processor."""
    peft = require("peft", "train")
    transformers = require("transformers", "train")
    options = {"dtype": dtype, "device_map": device} if device.startswith("cuda") else {"dtype": dtype}
    net = transformers.Qwen3VLForConditionalGeneration.from_pretrained(str(model), **options)
    if stage1 is not None:
        adapter = Path(stage1)
        adapter = adapter / "adapter" if (adapter / "adapter" / "adapter_config.json").is_file() else adapter
        if not (adapter / "adapter_config.json").is_file():
            raise BadInput(
                f"--stage1 {stage1}: no adapter_config.json; pass the out folder of `train stage1`"
            )
        net = peft.PeftModel.from_pretrained(net, str(adapter)).merge_and_unload()
    return net.to(device), load_processor(model)


TRAIN_SCHEMA = "moral-bench/train/v1"
TRAIN_SCHEMA_FILE = "train.schema.json"


@dataclass(frozen=True)
class TrainConfig:
    """One `moral-bench train` run, validated once here (the CLI maps its flags onto it).

    `stage1` (stage 2 only, required there): the Stage-1 out folder or its adapter.
    `max_steps` caps the optimiser steps over all epochs (and wins over `epochs`). `lr` None:
    the stage plan's (2e-4 stage 1, 1e-4 stage 2). `val_limit`: stage 1 validates each epoch on
    the first N records. `device` None: cuda when available, else cpu. `save_merged` None:
    stage 2 saves out/merged, stage 1 does not. Paths are kept as strings (train.json's form).
    """

    stage: str
    model: str
    dataset: str
    out: str
    stage1: str | None = None
    epochs: int = 1
    max_steps: int | None = None
    lr: float | None = None
    batch_size: int = 1
    grad_accum: int = 1
    max_length: int = MAX_LENGTH
    warmup_ratio: float = 0.03
    seed: int = 0
    train_split: str = "train"
    val_split: str = "validation"
    val_limit: int | None = None
    val_max_new_tokens: int | None = None
    device: str | None = None
    save_merged: bool | None = None

    def __post_init__(self) -> None:
        stage_plan(self.stage)
        for name in ("model", "dataset", "out", "stage1"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, str(value))
        if self.stage == "stage2" and self.stage1 is None:
            raise BadInput("train stage2 needs --stage1 DIR (the out folder of `moral-bench train stage1`)")
        if self.stage == "stage1" and self.stage1 is not None:
            raise BadInput("--stage1 is for stage2 only")
        for name in ("epochs", "batch_size", "grad_accum", "max_length", "max_steps", "val_limit",
                     "val_max_new_tokens"):  # fmt: skip
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise BadInput(f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}")
        if self.lr is not None and not (isinstance(self.lr, int | float) and self.lr > 0):
            raise BadInput(f"--lr must be a positive number, got {self.lr!r}")
        if not 0.0 <= self.warmup_ratio <= 1.0:
            raise BadInput(f"warmup_ratio must be in [0, 1], got {self.warmup_ratio!r}")

    @property
    def plan(self) -> StagePlan:
        return stage_plan(self.stage)

    @property
    def learning_rate(self) -> float:
        return self.plan.lr if self.lr is None else float(self.lr)


def write_train_record(result: TrainResult, config: TrainConfig, path: str | Path) -> Path:
    """Write train.json (schemas/train.schema.json): the provenance, the config and the result,
    after checking them against the schema (a record that breaks it is this module's bug:
    ValueError, nothing written)."""
    record = {"schema": TRAIN_SCHEMA, "provenance": provenance(), "config": asdict(config), **asdict(result)}
    problem = schema_problem(record, TRAIN_SCHEMA_FILE)
    if problem is not None:
        raise ValueError(
            f"{path}: refusing to write a training record that breaks schemas/{TRAIN_SCHEMA_FILE}: {problem}"
        )
    path = Path(path)
    path.write_text(json.dumps(record, indent=2, allow_nan=False) + "\n", "utf-8")
    return path


def read_train_record(path: str | Path) -> dict:
    """Read and validate a train.json (a train out folder's, or the file): the only reader.
    BadInput naming the file and the field when it is unreadable or breaks the schema."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAIN_RECORD
    return read_contracted(path, TRAIN_SCHEMA_FILE, "training record", "write it with `moral-bench train`")


def train(config: TrainConfig, *, progress: bool = True) -> TrainResult:
    """Train one stage and write `config.out/` (adapter/, epoch-K/, merged/ for stage 2, train.json).

    Stage 1 keeps the epoch with the best validation zone_f1 (ties: the earlier epoch) as
    `out/adapter`; stage 2 keeps the last epoch and also saves the merged model (base + Stage 1
    + Stage 2) as `out/merged`, a plain checkpoint for condition C.
    """
    torch = require("torch", "train")
    transformers = require("transformers", "train")
    from tqdm import tqdm

    from moral_bench.baselines.backends import TransformersBackend
    from moral_bench.baselines.predict import predict
    from moral_bench.predictions import batched

    plan, lr = config.plan, config.learning_rate
    stage, model, dataset, stage1 = config.stage, config.model, config.dataset, config.stage1
    epochs, max_steps, batch_size = config.epochs, config.max_steps, config.batch_size
    grad_accum, max_length, warmup_ratio, seed = (
        config.grad_accum,
        config.max_length,
        config.warmup_ratio,
        config.seed,
    )
    train_split, val_split = config.train_split, config.val_split
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    device = config.device or ("cuda" if torch.cuda.is_available() else "cpu")
    on_cuda = device.startswith("cuda")
    bf16 = on_cuda and torch.cuda.is_bf16_supported()
    dtype = torch.bfloat16 if bf16 else torch.float32
    torch.manual_seed(seed)
    if on_cuda:
        torch.cuda.reset_peak_memory_stats()

    base, processor = load_base(model, stage1, device, dtype)
    net = apply_lora(base, plan)
    report = trainable_report(net, stage)
    print(f"{stage}: {report['note']}", file=sys.stderr)
    for key, info in report["ranks"].items():
        print(f"  {key}: r={info['rank']} x {info['modules']} modules", file=sys.stderr)

    records = TrainingRecords(dataset, stage, train_split)
    pad_id = processor.tokenizer.pad_token_id
    # The schedule counts every row; rows dropped for length only shorten an epoch.
    steps_per_epoch = max(1, math.ceil(math.ceil(records.count / batch_size) / grad_accum))
    total_steps = epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)
    if max_steps is not None and max_steps > epochs * steps_per_epoch:
        epochs = math.ceil(max_steps / steps_per_epoch)  # --max-steps wins over --epochs
        total_steps = max_steps
    params = [p for p in net.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    scheduler = transformers.get_cosine_schedule_with_warmup(
        optimizer, num_warmup_steps=int(warmup_ratio * total_steps), num_training_steps=total_steps
    )
    result = TrainResult(
        stage=stage,
        out=str(out),
        adapter=str(out / "adapter"),
        merged=None,
        base_model=str(model),
        report=report,
        device=device,
        dtype=str(dtype).removeprefix("torch."),
        hyperparameters={
            "lr": lr, "schedule": "cosine", "warmup_ratio": warmup_ratio, "epochs": epochs, "max_steps": max_steps,
            "batch_size": batch_size, "grad_accum": grad_accum, "max_length": max_length, "seed": seed,
            "lora": {"vision_rank": plan.vision_rank, "lm_rank": plan.lm_rank, "alpha_ratio": plan.alpha_ratio,
                     "dropout": plan.dropout, "target_modules": plan.target_modules},
            "stage1": str(stage1) if stage1 is not None else None,
        },
    )  # fmt: skip
    generator = torch.Generator().manual_seed(seed)
    trained_tokens = 0
    best_score = -math.inf
    bar = tqdm(total=total_steps, desc=f"train {stage}", unit="step", file=sys.stderr, disable=not progress)
    for epoch in range(1, epochs + 1):
        if result.steps >= total_steps:
            break
        net.train()
        dropped: list[str] = []
        epoch_losses: list[float] = []
        pending = 0  # batches whose gradients wait for an optimiser step
        start = time.perf_counter()
        for chunk in batched(records.examples(processor, generator, max_length, dropped), batch_size):
            loss, tokens = forward_backward(net, chunk, pad_id, device, bf16, grad_accum)
            trained_tokens += tokens
            epoch_losses.append(loss)
            pending += 1
            if pending == grad_accum:
                _step(result, bar, params, optimizer, scheduler, epoch_losses[-pending:])
                pending = 0
                if result.steps >= total_steps:
                    break
        if pending:
            _step(result, bar, params, optimizer, scheduler, epoch_losses[-pending:])
        if on_cuda:
            torch.cuda.synchronize()
        result.train_s += time.perf_counter() - start
        result.dropped_too_long = max(result.dropped_too_long, len(dropped))
        if not epoch_losses:
            raise BadInput(
                f"{dataset}: no {stage}/{train_split} record fits max length {max_length} "
                f"({len(dropped)} dropped); raise --max-length"
            )
        epoch_dir = out / f"epoch-{epoch}"
        net.save_pretrained(epoch_dir / "adapter")
        record = {"epoch": epoch, "steps": result.steps, "train_loss": _mean(epoch_losses)}
        if plan.select_best_by is not None:
            net.eval()
            engine = TransformersBackend(net, processor, f"{model}+{stage}-epoch-{epoch}")
            preds_path = epoch_dir / f"{val_split}.jsonl"
            preds_path.unlink(missing_ok=True)  # never resume from an earlier run's weights
            preds = predict(
                dataset, stage, val_split, preds_path, condition="C", model=str(model),
                engine=engine, limit=config.val_limit, max_new_tokens=config.val_max_new_tokens, progress=progress,
            )  # fmt: skip
            score = validation_score(preds, dataset, stage, val_split, plan.select_best_by)
            record[f"{val_split}_{plan.select_best_by}"] = score
            if score > best_score:
                best_score, result.best_epoch = score, epoch
        result.epochs.append(record)
    bar.close()
    result.tokens_per_s = trained_tokens / result.train_s if result.train_s > 0 else None
    if on_cuda:
        result.peak_memory_gb = torch.cuda.max_memory_allocated() / 1e9

    kept = result.best_epoch if result.best_epoch is not None else result.epochs[-1]["epoch"]
    result.best_epoch = kept
    adapter = out / "adapter"
    if adapter.exists():
        shutil.rmtree(adapter)
    shutil.copytree(out / f"epoch-{kept}" / "adapter", adapter)
    processor.save_pretrained(adapter)
    _pin_base(adapter, model, stage1)
    if config.save_merged if config.save_merged is not None else stage == "stage2":
        peft = require("peft", "train")
        merged_base, _ = load_base(model, stage1, "cpu", dtype)
        merged = peft.PeftModel.from_pretrained(merged_base, str(adapter)).merge_and_unload()
        merged.save_pretrained(out / "merged")
        processor.save_pretrained(out / "merged")
        result.merged = str(out / "merged")
    write_train_record(result, config, out / TRAIN_RECORD)
    return result


def _step(result: TrainResult, bar, params, optimizer, scheduler, losses: list[float]) -> None:
    optimizer_step(params, optimizer, scheduler)
    result.steps += 1
    result.losses.append(_mean(losses))
    bar.update(1)
    bar.set_postfix(loss=f"{result.losses[-1]:.4f}")


def _pin_base(adapter: Path, model: str | Path, stage1: str | Path | None) -> None:
    """Make the adapter folder loadable alone: its base model as given, and (stage 2) its Stage-1 adapter.

    A Stage-2 adapter sits on base + Stage 1, so `moral_bench.json` in the folder names
    the Stage-1 adapter; baselines.backends merges both, in order, when given this folder.
    """
    config_path = adapter / "adapter_config.json"
    config = json.loads(config_path.read_text())
    base = Path(model).resolve() if Path(model).exists() else model  # a local base: absolute, a hub id: as is
    config["base_model_name_or_path"] = str(base)
    config_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    lineage = {"base_model": str(base), "stage1_adapter": None}
    if stage1 is not None:
        first = Path(stage1)
        first = first / "adapter" if (first / "adapter" / "adapter_config.json").is_file() else first
        lineage["stage1_adapter"] = str(first.resolve())
    (adapter / ADAPTER_LINEAGE).write_text(json.dumps(lineage, indent=2, sort_keys=True) + "\n")


def _mean(values: list[float]) -> float:
    """Mean, NaN for no values."""
    return sum(values) / len(values) if values else float("nan")
