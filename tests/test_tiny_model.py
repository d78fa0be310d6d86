"""The tiny random Qwen3-VL checkpoint: deterministic, loads like a real one, 784 tokens per BEV."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # builds and runs the tiny Qwen3-VL model (torch)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "a")


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_same_seed_same_bytes_other_seed_other_weights(tiny, tmp_path):
    from moral_bench.baselines.tiny import save_tiny_model

    first = _digest(tiny)
    assert set(first) >= {"config.json", "model.safetensors", "tokenizer.json", "processor_config.json",
                          "chat_template.jinja", "generation_config.json"}  # fmt: skip
    assert _digest(save_tiny_model(tmp_path / "b", seed=0)) == first
    other = _digest(save_tiny_model(tmp_path / "c", seed=1))
    assert other["model.safetensors"] != first["model.safetensors"]
    assert other["tokenizer.json"] == first["tokenizer.json"]


def test_loads_through_from_pretrained_and_generates(tiny):
    import torch
    from PIL import Image
    from transformers import AutoConfig, Qwen3VLForConditionalGeneration

    from moral_bench.baselines.tiny import REASONING_TOKENS, SPECIAL_TOKENS
    from moral_bench.models import load_processor

    config = AutoConfig.from_pretrained(tiny)
    assert config.model_type == "qwen3_vl" and config.text_config.hidden_size == 64
    model = Qwen3VLForConditionalGeneration.from_pretrained(tiny).eval()
    assert 0.2e6 < sum(p.numel() for p in model.parameters()) < 0.5e6
    processor = load_processor(tiny)
    tokenizer = processor.tokenizer
    assert [tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS] == list(range(len(SPECIAL_TOKENS)))
    assert config.image_token_id == tokenizer.convert_tokens_to_ids("<|image_pad|>") == 5
    for token in REASONING_TOKENS:  # one normal token each: decoding keeps it
        ids = tokenizer(token, add_special_tokens=False)["input_ids"]
        assert len(ids) == 1 and tokenizer.decode(ids, skip_special_tokens=True) == token
    messages = [
        {"role": "system", "content": [{"type": "text", "text": "You are a helpful assistant."}]},
        {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "Scan."}]},
    ]
    text = processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    assert text == (
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n"
        "<|im_start|>user\n<|vision_start|><|image_pad|><|vision_end|>Scan.<|im_end|>\n<|im_start|>assistant\n"
    )
    batch = processor(text=[text], images=[[Image.new("RGB", (896, 896))]], return_tensors="pt")
    # 896 px / 16 px patches = 56 x 56 patches, merged 2 x 2: 28 x 28 = 784 image tokens.
    assert batch["image_grid_thw"].tolist() == [[1, 56, 56]]
    assert int((batch["input_ids"] == 5).sum()) == 784
    assert int(batch["mm_token_type_ids"].sum()) == 784
    with torch.inference_mode():
        out = model.generate(**batch, do_sample=False, repetition_penalty=1.3, max_new_tokens=5)
        again = model.generate(**batch, do_sample=False, repetition_penalty=1.3, max_new_tokens=5)
    assert out.shape[1] <= batch["input_ids"].shape[1] + 5
    assert torch.equal(out, again)
