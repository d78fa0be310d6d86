"""The reference two-stage MoRAL LoRA training (SPEC section 12; the adapters: baselines/lora.py).

Stage 1 (grounding, lr 2e-4 cosine) validates every epoch with the project's scorer and keeps the
best zone_f1; Stage 2 (physics QA, lr 1e-4 cosine) trains a new adapter on the merged Stage-1
weights. Max length 4096, bf16 where the device supports it (fp32 on CPU). A plain PyTorch loop
equivalent to TRL's prompt/completion SFT: only the completion (target + end-of-turn) carries
labels; prompts come from baselines/conditions.py, so condition C asks what was taught. The
ACTUAL trainable parameter count and per-module ranks are printed and recorded.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Literal, get_type_hints

import msgspec

from moral_bench.baselines.conditions import ModelInput, build_input
from moral_bench.baselines.lora import STAGES as STAGES  # the stage plans, importable from the trainer
from moral_bench.baselines.lora import StagePlan, apply_lora, stage_plan, trainable_report
from moral_bench.errors import BadInput, require
from moral_bench.formats import Provenance, decode
from moral_bench.integrity import atomic_write
from moral_bench.models import ADAPTER_LINEAGE, TRAIN_RECORD, load_processor
from moral_bench.results import provenance

MAX_LENGTH = 4096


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
    """A split's training rows, streamed from parquet with a seeded shuffle, one row group in memory
    (a split's images run to gigabytes): the groups in a random order, each group's rows too."""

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
    """One metric of `moral-bench score` over the records a validation predictions file holds (an
    unparseable output counts as wrong; a metric without a value scores 0)."""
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
    best_epoch: Annotated[int, msgspec.Meta(ge=1)] | None = None
    steps: Annotated[int, msgspec.Meta(ge=0)] = 0
    losses: list[float] = field(default_factory=list)
    dropped_too_long: Annotated[int, msgspec.Meta(ge=0)] = 0  # records over max_length in an epoch
    train_s: Annotated[float, msgspec.Meta(ge=0)] = 0.0  # forward/backward/step time, validation excluded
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
        adapter = _stage1_adapter(stage1)
        if not (adapter / "adapter_config.json").is_file():
            raise BadInput(
                f"--stage1 {stage1}: no adapter_config.json; pass the out folder of `train stage1`"
            )
        net = peft.PeftModel.from_pretrained(net, str(adapter)).merge_and_unload()
    return net.to(device), load_processor(model)


def _stage1_adapter(stage1: str | Path) -> Path:
    """The Stage-1 adapter folder of `--stage1`: the out folder's adapter/, or the folder itself."""
    folder = Path(stage1)
    return folder / "adapter" if (folder / "adapter" / "adapter_config.json").is_file() else folder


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


_RESULT_HINTS = get_type_hints(TrainResult, include_extras=True)
TrainRecord = msgspec.defstruct(  # every field required
    "TrainRecord",
    [
        ("schema", Literal["moral-bench/train/v1"]),
        ("provenance", Provenance),
        ("config", TrainConfig),
        *((f.name, _RESULT_HINTS[f.name]) for f in fields(TrainResult)),
    ],
    module=__name__,
    frozen=True,
    forbid_unknown_fields=True,
)
TrainRecord.__doc__ = """One trained LoRA stage (<out>/train.json, written by `moral-bench train`): its
provenance, the validated TrainConfig it ran under (lr null = the stage plan's), the ACTUAL
trainable parameters and per-module ranks, and per-epoch figures. Written by
moral_bench.baselines.train.write_train_record; read only by read_train_record."""


def _checked(record: dict, where: str, fix: str = "") -> dict:
    """`record` checked against TrainRecord (its TrainConfig re-validated): BadInput naming the field."""
    try:
        decode(record, TrainRecord, where, fix)
    except BadInput as exc:
        if 'field "' in str(exc) or "not readable" in str(exc):
            raise
        raise BadInput(f'{where}: field "config": {exc}; {fix}') from None  # the TrainConfig's own check
    return record


def write_train_record(result: TrainResult, config: TrainConfig, path: str | Path) -> Path:
    """Write train.json (TrainRecord) atomically: the provenance, the config and the result, after
    checking them against the record (a record that breaks it is this module's bug: ValueError,
    nothing written)."""
    record = {"schema": TRAIN_SCHEMA, "provenance": provenance(), "config": asdict(config), **asdict(result)}
    try:
        _checked(record, str(path))
    except BadInput as exc:
        raise ValueError(
            f"refusing to write a training record that breaks schemas/{TRAIN_SCHEMA_FILE}: {exc}"
        ) from None
    path = Path(path)
    with atomic_write(path) as handle:
        handle.write(json.dumps(record, indent=2, allow_nan=False) + "\n")
    return path


def read_train_record(path: str | Path) -> dict:
    """Read and validate a train.json (a train out folder's, or the file): the only reader.
    BadInput naming the file and the field when it is unreadable or breaks the record."""
    path = Path(path)
    if path.is_dir():
        path = path / TRAIN_RECORD
    fix = "write it with `moral-bench train`"
    try:
        record = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise BadInput(f"{path}: not a readable training record ({exc}); {fix}") from None
    return _checked(record, str(path), fix)


def train(config: TrainConfig, *, progress: bool = True) -> TrainResult:
    """Train one stage and write `config.out/` (adapter/, epoch-K/, merged/ for stage 2, train.json):
    stage 1 keeps its best validated epoch (ties: the earlier), stage 2 its last, and also the
    merged model (base + Stage 1 + Stage 2), a plain checkpoint for condition C."""
    torch = require("torch", "train")
    transformers = require("transformers", "train")
    from tqdm import tqdm

    from moral_bench.predictions import batched

    plan, stage = config.plan, config.stage
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    device, bf16, dtype = _device(config)
    on_cuda = device.startswith("cuda")
    torch.manual_seed(config.seed)
    if on_cuda:
        torch.cuda.reset_peak_memory_stats()

    base, processor = load_base(config.model, config.stage1, device, dtype)
    net = apply_lora(base, plan)
    report = _print_report(net, stage)
    records = TrainingRecords(config.dataset, stage, config.train_split)
    pad_id = processor.tokenizer.pad_token_id
    epochs, total_steps = _schedule(records.count, config)
    params = [p for p in net.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=config.learning_rate, weight_decay=0.0)
    scheduler = transformers.get_cosine_schedule_with_warmup(
        optimizer, num_warmup_steps=int(config.warmup_ratio * total_steps), num_training_steps=total_steps
    )
    result = _new_result(config, report, device, str(dtype).removeprefix("torch."), epochs)
    generator = torch.Generator().manual_seed(config.seed)
    trained_tokens = 0
    best_score = -math.inf
    bar = tqdm(total=total_steps, desc=f"train {stage}", unit="step", file=sys.stderr, disable=not progress)
    stepper = _Stepper(result, bar, params, optimizer, scheduler, total_steps)
    for epoch in range(1, epochs + 1):
        if stepper.finished:
            break
        net.train()
        dropped: list[str] = []
        start = time.perf_counter()
        examples = records.examples(processor, generator, config.max_length, dropped)
        epoch_losses, tokens = _train_epoch(
            net, batched(examples, config.batch_size), stepper, pad_id, device, bf16, config.grad_accum
        )
        trained_tokens += tokens
        if on_cuda:
            torch.cuda.synchronize()
        result.train_s += time.perf_counter() - start
        result.dropped_too_long = max(result.dropped_too_long, len(dropped))
        if not epoch_losses:
            raise BadInput(
                f"{config.dataset}: no {stage}/{config.train_split} record fits max length {config.max_length} "
                f"({len(dropped)} dropped); raise --max-length"
            )
        epoch_dir = out / f"epoch-{epoch}"
        net.save_pretrained(epoch_dir / "adapter")
        record = {"epoch": epoch, "steps": result.steps, "train_loss": _mean(epoch_losses)}
        if plan.select_best_by is not None:
            score = _validate(net, processor, config, epoch, epoch_dir, progress)
            record[f"{config.val_split}_{plan.select_best_by}"] = score
            if score > best_score:
                best_score, result.best_epoch = score, epoch
        result.epochs.append(record)
    bar.close()
    result.tokens_per_s = trained_tokens / result.train_s if result.train_s > 0 else None
    if on_cuda:
        result.peak_memory_gb = torch.cuda.max_memory_allocated() / 1e9
    _keep_epoch(result, config, processor, dtype)
    write_train_record(result, config, out / TRAIN_RECORD)
    return result


def _device(config: TrainConfig) -> tuple[str, bool, object]:
    """(device, bf16, dtype): cuda when available unless `config.device` says; bf16 where cuda supports it."""
    torch = require("torch", "train")
    device = config.device or ("cuda" if torch.cuda.is_available() else "cpu")
    bf16 = device.startswith("cuda") and torch.cuda.is_bf16_supported()
    return device, bf16, torch.bfloat16 if bf16 else torch.float32


def _print_report(net, stage: str) -> dict:
    """The trainable-parameter report of the wrapped model, printed to stderr."""
    report = trainable_report(net, stage)
    print(f"{stage}: {report['note']}", file=sys.stderr)
    for key, info in report["ranks"].items():
        print(f"  {key}: r={info['rank']} x {info['modules']} modules", file=sys.stderr)
    return report


def _schedule(count: int, config: TrainConfig) -> tuple[int, int]:
    """(epochs, optimiser steps) for `count` rows. The schedule counts every row (rows dropped for
    length only shorten an epoch); --max-steps wins over --epochs."""
    steps_per_epoch = max(1, math.ceil(math.ceil(count / config.batch_size) / config.grad_accum))
    if config.max_steps is None:
        return config.epochs, config.epochs * steps_per_epoch
    return max(config.epochs, math.ceil(config.max_steps / steps_per_epoch)), config.max_steps


def _new_result(config: TrainConfig, report: dict, device: str, dtype: str, epochs: int) -> TrainResult:
    """The stage's TrainResult before training, with the hyperparameters as run (`epochs` after
    --max-steps)."""
    plan, out = config.plan, Path(config.out)
    return TrainResult(
        stage=config.stage,
        out=str(out),
        adapter=str(out / "adapter"),
        merged=None,
        base_model=str(config.model),
        report=report,
        device=device,
        dtype=dtype,
        hyperparameters={
            "lr": config.learning_rate, "schedule": "cosine", "warmup_ratio": config.warmup_ratio, "epochs": epochs,
            "max_steps": config.max_steps, "batch_size": config.batch_size, "grad_accum": config.grad_accum,
            "max_length": config.max_length, "seed": config.seed,
            "lora": {"vision_rank": plan.vision_rank, "lm_rank": plan.lm_rank, "alpha_ratio": plan.alpha_ratio,
                     "dropout": plan.dropout, "target_modules": plan.target_modules},
            "stage1": str(config.stage1) if config.stage1 is not None else None,
        },
    )  # fmt: skip


@dataclass
class _Stepper:
    """The optimiser side of the loop: clip and step, the schedule, the step count and the bar."""

    result: TrainResult
    bar: object
    params: list
    optimizer: object
    scheduler: object
    total_steps: int

    @property
    def finished(self) -> bool:
        return self.result.steps >= self.total_steps

    def step(self, losses: list[float]) -> None:
        optimizer_step(self.params, self.optimizer, self.scheduler)
        self.result.steps += 1
        self.result.losses.append(_mean(losses))
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{self.result.losses[-1]:.4f}")


def _train_epoch(net, batches, stepper: _Stepper, pad_id: int, device: str, bf16: bool, grad_accum: int):
    """One epoch: forward/backward every batch, an optimiser step every `grad_accum` batches and one
    for a remainder, stopping at the step budget. Returns (loss per batch, tokens trained)."""
    losses: list[float] = []
    trained_tokens = 0
    pending = 0  # batches whose gradients wait for an optimiser step
    for chunk in batches:
        loss, tokens = forward_backward(net, chunk, pad_id, device, bf16, grad_accum)
        trained_tokens += tokens
        losses.append(loss)
        pending += 1
        if pending == grad_accum:
            stepper.step(losses[-pending:])
            pending = 0
            if stepper.finished:
                break
    if pending:
        stepper.step(losses[-pending:])
    return losses, trained_tokens


def _validate(net, processor, config: TrainConfig, epoch: int, epoch_dir: Path, progress: bool) -> float:
    """Predict the validation split greedily (condition C) with this epoch's weights and score it."""
    from moral_bench.baselines.predict import predict
    from moral_bench.models import TransformersBackend

    net.eval()
    engine = TransformersBackend(net, processor, f"{config.model}+{config.stage}-epoch-{epoch}")
    preds_path = epoch_dir / f"{config.val_split}.jsonl"
    preds_path.unlink(missing_ok=True)  # never resume from an earlier run's weights
    preds = predict(
        config.dataset, config.stage, config.val_split, preds_path, condition="C", model=str(config.model),
        engine=engine, limit=config.val_limit, max_new_tokens=config.val_max_new_tokens, progress=progress,
    )  # fmt: skip
    return validation_score(preds, config.dataset, config.stage, config.val_split, config.plan.select_best_by)


def _keep_epoch(result: TrainResult, config: TrainConfig, processor, dtype) -> None:
    """Copy the kept epoch (the best validated one, else the last) to out/adapter, loadable alone;
    stage 2 (or save_merged) also saves out/merged."""
    out, model, stage1 = Path(config.out), config.model, config.stage1
    kept = result.best_epoch if result.best_epoch is not None else result.epochs[-1]["epoch"]
    result.best_epoch = kept
    adapter = out / "adapter"
    if adapter.exists():
        shutil.rmtree(adapter)
    shutil.copytree(out / f"epoch-{kept}" / "adapter", adapter)
    processor.save_pretrained(adapter)
    _pin_base(adapter, model, stage1)
    if config.save_merged if config.save_merged is not None else config.stage == "stage2":
        peft = require("peft", "train")
        merged_base, _ = load_base(model, stage1, "cpu", dtype)
        merged = peft.PeftModel.from_pretrained(merged_base, str(adapter)).merge_and_unload()
        merged.save_pretrained(out / "merged")
        processor.save_pretrained(out / "merged")
        result.merged = str(out / "merged")


def _pin_base(adapter: Path, model: str | Path, stage1: str | Path | None) -> None:
    """Make the adapter folder loadable alone: its base model as given and, in `moral_bench.json`,
    the Stage-1 adapter a Stage-2 adapter sits on (moral_bench.models merges both, in order)."""
    config_path = adapter / "adapter_config.json"
    config = json.loads(config_path.read_text())
    base = Path(model).resolve() if Path(model).exists() else model  # a local base: absolute, a hub id: as is
    config["base_model_name_or_path"] = str(base)
    config_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    lineage = {"base_model": str(base), "stage1_adapter": None}
    if stage1 is not None:
        lineage["stage1_adapter"] = str(_stage1_adapter(stage1).resolve())
    (adapter / ADAPTER_LINEAGE).write_text(json.dumps(lineage, indent=2, sort_keys=True) + "\n")


def _mean(values: list[float]) -> float:
    """Mean, NaN for no values."""
    return sum(values) / len(values) if values else float("nan")
