"""The LoRA plans of the two training stages (SPEC section 12) and the trainable-parameter report.

Stage 1: r=16 on the vision tower's attention only (model.visual.blocks.N.attn.{qkv,proj}),
the language model frozen. Stage 2: r=8 on the vision attention and r=16 on every
language-model linear layer (rank_pattern). The report counts the ACTUAL trainable parameters
and per-module ranks, beside the paper's figures.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass

from moral_bench.errors import BadInput, require

VISION_ATTENTION = r"model\.visual\.blocks\.\d+\.attn\.(qkv|proj)"
LM_LINEAR = r"model\.language_model\.layers\.\d+\.(self_attn\.(q|k|v|o)_proj|mlp\.(gate|up|down)_proj)"
VISION_LINEAR = r"model\.visual\.(blocks\.\d+\.(attn\.(qkv|proj)|mlp\.linear_fc[12])|(deepstack_)?merger(_list\.\d+)?\.linear_fc[12])"
"""Every linear layer of the vision tower (blocks and mergers): the paper's 14.4M is r=32 on these."""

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
        return VISION_ATTENTION if self.lm_rank is None else f"{VISION_ATTENTION}|{LM_LINEAR}"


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
