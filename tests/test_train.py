"""Reference two-stage LoRA training: parameter counts on the real 2B config, and stage 1 -> stage 2 on the tiny model."""

from __future__ import annotations

from pathlib import Path

import pytest

from moral_bench.baselines.train import TrainConfig, read_train_record
from moral_bench.cli import main
from moral_bench.errors import BadInput
from tests.test_predict import write_dataset_folder

# Real Cosmos-Reason2-2B shapes: vision hidden 1024 (qkv 1024 -> 3072, proj 1024 -> 1024, MLP 1024 <-> 4096),
# 24 blocks; text hidden 2048, 16 q heads x 128, 8 KV heads x 128 (1024), MLP 6144, 28 layers.
# A LoRA of rank r on a d_in -> d_out linear adds r * (d_in + d_out) parameters.
VISION_ATTN_PER_RANK = 24 * ((1024 + 3072) + (1024 + 1024))
LM_PER_RANK = 28 * ((2048 + 2048) + 2 * (2048 + 1024) + (2048 + 2048) + 3 * (2048 + 6144))


@pytest.mark.slow
def test_stated_ranks_on_the_real_2b_config_meta_device():
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.lora import REAL_2B_TRAINABLE, apply_lora, stage_plan
    from moral_bench.baselines.tiny import cosmos_reason2_2b_config

    def meta_trainable_params(stage: str) -> int:
        with torch.device("meta"):
            model = Qwen3VLForConditionalGeneration(cosmos_reason2_2b_config())
        peft_model = apply_lora(model, stage_plan(stage))
        return sum(p.numel() for p in peft_model.parameters() if p.requires_grad)

    assert meta_trainable_params("stage1") == 16 * VISION_ATTN_PER_RANK == 2_359_296
    assert meta_trainable_params("stage2") == 8 * VISION_ATTN_PER_RANK + 16 * LM_PER_RANK == 18_612_224
    assert REAL_2B_TRAINABLE == {"stage1": 2_359_296, "stage2": 18_612_224}


@pytest.mark.slow
def test_paper_14_4m_is_rank_32_on_every_vision_linear():
    import peft
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.lora import VISION_LINEAR
    from moral_bench.baselines.tiny import cosmos_reason2_2b_config

    with torch.device("meta"):
        model = Qwen3VLForConditionalGeneration(cosmos_reason2_2b_config())
    peft_model = peft.get_peft_model(model, peft.LoraConfig(r=32, target_modules=VISION_LINEAR))
    trainable = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    blocks = 24 * ((1024 + 3072) + (1024 + 1024) + (1024 + 4096) + (4096 + 1024))
    mergers = 4 * ((4096 + 4096) + (4096 + 2048))  # the merger and 3 deepstack mergers: 4096 -> 4096 -> 2048
    assert trainable == 32 * (blocks + mergers) == 14_417_920


def test_stage_plans():
    import re

    from moral_bench.baselines.lora import STAGES, lora_config

    s1, s2 = lora_config(STAGES["stage1"]), lora_config(STAGES["stage2"])
    assert (STAGES["stage1"].lr, STAGES["stage2"].lr) == (2e-4, 1e-4)
    assert (s1.r, s1.rank_pattern) == (16, {})
    assert s2.r == 16 and list(s2.rank_pattern.values()) == [8]
    names = {
        "model.visual.blocks.3.attn.qkv": (True, True),
        "model.visual.blocks.3.attn.proj": (True, True),
        "model.visual.blocks.3.mlp.linear_fc1": (False, False),
        "model.visual.merger.linear_fc1": (False, False),
        "model.language_model.layers.7.self_attn.k_proj": (False, True),
        "model.language_model.layers.7.mlp.down_proj": (False, True),
        "lm_head": (False, False),
    }
    for name, (in_s1, in_s2) in names.items():
        assert bool(re.fullmatch(s1.target_modules, name)) is in_s1, name
        assert bool(re.fullmatch(s2.target_modules, name)) is in_s2, name


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "tiny-qwen3vl")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    # One frame per split: each 896 px BEV costs 3136 vision patches, the bulk of a CPU training step.
    return write_dataset_folder(tmp_path_factory.mktemp("ds") / "moral-bench", frames_per_split=1)


@pytest.fixture(scope="module")
def stage1_run(tiny, dataset, tmp_path_factory):
    from moral_bench.baselines.train import TrainConfig, train

    out = tmp_path_factory.mktemp("s1") / "stage1"
    # One train record: every step sees the same (repeated) batch. A large lr shows the fall within a few
    # steps; the stage defaults are checked in test_stage_plans.
    config = TrainConfig("stage1", tiny, dataset, out, epochs=2, max_steps=3, lr=5e-3, batch_size=1,
                         val_limit=1, val_max_new_tokens=4)  # fmt: skip
    result = train(config, progress=False)
    return result, out


def _state(path_or_model):
    from transformers import Qwen3VLForConditionalGeneration

    model = path_or_model
    if not hasattr(model, "state_dict"):
        model = Qwen3VLForConditionalGeneration.from_pretrained(path_or_model)
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.mark.slow
def test_stage1_trains_vision_lora_only(stage1_run, tiny):
    import peft
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    result, out = stage1_run
    assert result.steps == 3 and len(result.losses) == 3
    assert result.losses[-1] < result.losses[0]
    report = result.report
    assert report["ranks"] == {
        "model.visual.blocks.N.attn.proj": {"modules": 2, "rank": 16},
        "model.visual.blocks.N.attn.qkv": {"modules": 2, "rank": 16},
    }
    # Tiny vision: hidden 32, qkv 32 -> 96, proj 32 -> 32, 2 blocks.
    assert report["trainable_params"] == 16 * 2 * ((32 + 96) + (32 + 32))
    assert "2,359,296" in report["note"] and "14.4M" in report["note"]
    # 1 record = 1 step per epoch, so max_steps=3 outruns epochs=2 and runs 3 epochs.
    assert [e["epoch"] for e in result.epochs] == [1, 2, 3]
    assert all(0.0 <= e["validation_zone_f1"] <= 1.0 for e in result.epochs)
    best = max(result.epochs, key=lambda e: (e["validation_zone_f1"], -e["epoch"]))
    assert result.best_epoch == best["epoch"]
    saved = read_train_record(out)  # validated against schemas/train.schema.json
    assert saved["report"]["trainable_params"] == report["trainable_params"]
    assert saved["config"]["max_steps"] == 3 and saved["config"]["lr"] == 5e-3
    assert saved["provenance"]["spec_version"] == "1.2" and saved["schema"] == "moral-bench/train/v1"
    assert (
        saved["hyperparameters"]["lora"]["vision_rank"] == 16
        and saved["hyperparameters"]["lora"]["lm_rank"] is None
    )

    # Load the kept adapter over the untouched base: every base weight is the original, LoRA B moved off zero.
    base = _state(tiny)
    model = peft.PeftModel.from_pretrained(
        Qwen3VLForConditionalGeneration.from_pretrained(tiny), str(out / "adapter")
    )
    changed = []
    for name, value in model.state_dict().items():
        if "lora_" in name:
            if "lora_B" in name and value.abs().sum() > 0:
                changed.append(name)
            continue
        key = name.removeprefix("base_model.model.").replace(".base_layer", "")
        assert torch.equal(value, base[key]), key
    assert changed and all(".visual.blocks." in n and ".attn." in n for n in changed)
    assert not any("language_model" in n for n in model.state_dict() if "lora_" in n)
    # Merged: only the vision attention weights differ from the base.
    merged = _state(model.merge_and_unload())
    differ = sorted(k for k in base if not torch.equal(base[k], merged[k]))
    assert differ and all(k.startswith("model.visual.blocks.") and ".attn." in k for k in differ)


@pytest.mark.slow
def test_stage2_from_merged_stage1(stage1_run, tiny, dataset, tmp_path, capsys):
    import peft
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.predict import predict
    from moral_bench.dataset import open_dataset
    from moral_bench.models import load_model_and_processor
    from moral_bench.predictions import ValidationReport, read_predictions

    _, s1 = stage1_run
    out = tmp_path / "stage2"
    code = main(["train", "stage2", "--model", str(tiny), "--dataset", str(dataset), "--out", str(out),
                 "--stage1", str(s1), "--max-steps", "2", "--lr", "5e-3"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    # Tiny: vision r=8 on qkv (32 -> 96) + proj (32 -> 32) x 2 blocks; LM r=16 on q (64 -> 64), k, v (64 -> 32),
    # o (64 -> 64), gate, up (64 -> 128), down (128 -> 64) x 2 layers.
    expected = 8 * 2 * (128 + 64) + 16 * 2 * (128 + 2 * 96 + 128 + 3 * 192)
    assert f"{expected:,} trainable" in captured.out
    saved = read_train_record(out / "train.json")
    assert saved["report"]["trainable_params"] == expected
    ranks = saved["report"]["ranks"]
    assert ranks["model.visual.blocks.N.attn.qkv"]["rank"] == 8
    assert ranks["model.language_model.layers.N.mlp.down_proj"] == {"modules": 2, "rank": 16}
    assert len(ranks) == 2 + 7
    assert saved["losses"][-1] < saved["losses"][0]
    assert saved["hyperparameters"]["lr"] == 5e-3 and saved["hyperparameters"]["max_length"] == 4096

    # The stage-2 base is stage-1 merged; the saved merged checkpoint = base + stage 1 + stage 2.
    s1_merged = peft.PeftModel.from_pretrained(
        Qwen3VLForConditionalGeneration.from_pretrained(tiny), str(s1 / "adapter")
    ).merge_and_unload()
    s1_state = _state(s1_merged)
    manual = _state(peft.PeftModel.from_pretrained(s1_merged, str(out / "adapter")).merge_and_unload())
    merged = _state(out / "merged")
    assert merged.keys() == manual.keys()
    assert all(torch.allclose(merged[k], manual[k]) for k in merged)
    differ = {k for k in s1_state if not torch.equal(s1_state[k], merged[k])}
    assert any("language_model" in k for k in differ) and any("visual" in k for k in differ)
    assert all(k.endswith(".weight") and ("self_attn" in k or ".mlp." in k or ".attn." in k) for k in differ)
    # The adapter folder alone (condition C --model out/adapter) loads base + stage 1 + stage 2.
    via_adapter, _ = load_model_and_processor(out / "adapter")
    assert all(torch.allclose(v, merged[k]) for k, v in via_adapter.state_dict().items())
    # Condition C on the train out folder (its merged/ checkpoint) writes valid predictions.
    preds = predict(dataset, "stage2", "test", tmp_path / "c.jsonl", condition="C", model=str(out),
                    max_new_tokens=2, progress=False)  # fmt: skip
    report = ValidationReport(path=preds, split_label="stage2/test")
    list(read_predictions(preds, dict.fromkeys(open_dataset(dataset).ids("stage2", "test")), report))
    assert report.ok(), report.format()


@pytest.mark.slow
def test_train_bad_input(tiny, dataset, tmp_path, capsys):
    assert (
        main(["train", "stage2", "--model", str(tiny), "--dataset", str(dataset), "--out", str(tmp_path)])
        == 2
    )
    assert "needs --stage1" in capsys.readouterr().err
    code = main(["train", "stage1", "--model", str(tiny), "--dataset", str(dataset), "--out", str(tmp_path),
                 "--max-length", "100"])  # fmt: skip
    assert code == 2
    assert "fits max length 100" in capsys.readouterr().err


def test_train_config_validated_once():
    # No torch: the record refuses a bad run before any model loads.
    config = TrainConfig("stage1", Path("m"), Path("d"), Path("o"))
    assert (config.model, config.learning_rate, config.plan.vision_rank) == ("m", 2e-4, 16)
    assert TrainConfig("stage2", "m", "d", "o", stage1=Path("s1"), lr=1e-3).learning_rate == 1e-3
    bad = [
        ({"stage": "stage3"}, "stage must be stage1 or stage2"),
        ({"stage": "stage2"}, "needs --stage1"),
        ({"stage1": "s1"}, "--stage1 is for stage2 only"),
        ({"epochs": 0}, "--epochs must be an integer >= 1, got 0"),
        ({"max_steps": 1.5}, "--max-steps must be an integer >= 1, got 1.5"),
        ({"batch_size": True}, "--batch-size must be an integer >= 1, got True"),
        ({"lr": 0.0}, "--lr must be a positive number, got 0.0"),
        ({"warmup_ratio": 1.5}, "warmup_ratio must be in [0, 1], got 1.5"),
    ]
    for change, message in bad:
        kwargs = {"stage": "stage1", "model": "m", "dataset": "d", "out": "o", **change}
        with pytest.raises(BadInput, match=message.replace("[", r"\[").replace("]", r"\]")):
            TrainConfig(**kwargs)
    with pytest.raises(AttributeError):  # frozen
        config.lr = 1.0
