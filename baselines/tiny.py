"""A tiny random Qwen3-VL checkpoint, built offline in seconds, and the real 2B config.

`save_tiny_model` writes a normal checkpoint folder (config, safetensors weights,
generation config, a byte-level BPE tokenizer with the Qwen special tokens and a chat
template, an image-only processor), so prediction and training load it through exactly
the `from_pretrained` path they use for nvidia/Cosmos-Reason2-2B. Its weights are random:
it exercises the pipeline, it does not answer questions.

`cosmos_reason2_2b_config` is the Qwen3-VL-2B architecture Cosmos-Reason2-2B uses, for
parameter counts on the meta device and for the GPU smoke benchmark (random weights).
"""

from __future__ import annotations

from pathlib import Path

from moral_bench.errors import require

SPECIAL_TOKENS: tuple[str, ...] = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
)
"""Qwen special tokens, given ids 0..6 in this order in the tiny tokenizer."""
REASONING_TOKENS: tuple[str, ...] = ("<think>", "</think>", "<answer>", "</answer>")
"""Added as normal (non-special) tokens, so they survive skip_special_tokens decoding."""

TINY_VOCAB_SIZE = 512

# Qwen3-VL's template reduced to what the benchmark sends: system/user/assistant turns,
# string or list content, images as <|vision_start|><|image_pad|><|vision_end|>.
CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' or 'image' in part %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif part['type'] == 'text' %}{{ part['text'] }}"
    "{% endif %}{% endfor %}{% endif %}"
    "<|im_end|>\n"
    "{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

# A fixed corpus in the benchmark's own vocabulary, so the BPE merges (and hence the tokenizer
# bytes) are a pure function of this text.
_CORPUS: tuple[str, ...] = (
    "F: vehicle | 10-20m | 14.2m | approaching",
    "FL: pedestrian | 5-10m | 7.5m | crossing",
    "L: empty",
    "RL: cyclist | 0-5m | 3.1m | receding",
    "B: barrier | 20-30m | 25.0m | none",
    "RR: other | 30-40m | 33.3m | none",
    "R: empty",
    "FR: vehicle | 40-50m | 45.9m | approaching",
    "closer: F",
    "speed 8.3 m/s, heading 12.0 deg, yaw_rate 0.02 rad/s, steering -1.5 deg",
    "[CONDITIONS] [OBSERVE_BEV] [PHYSICS_WORK] [SECOND_CHECK] [UNCERTAINTY]",
    "ACTION: MAINTAIN MONITOR BRAKE EMERGENCY_BRAKE",
    "CLOSING_SPEED: 4.5 m/s TTC: 2.7 s RANKING: F > FL > R",
    "Answer the question using the following format: Your reasoning. "
    "Write your final answer immediately after the tag.",
    "You are a helpful assistant. The bird's-eye view shows LiDAR points coloured by distance "
    "band and radar wedges coloured by motion. What is the required action of the ego vehicle?",
)


def build_tokenizer():
    """The tiny byte-level BPE tokenizer (transformers fast tokenizer) with the Qwen specials."""
    tokenizers = require("tokenizers", "train")
    transformers = require("transformers", "train")

    model = tokenizers.Tokenizer(tokenizers.models.BPE())
    model.pre_tokenizer = tokenizers.pre_tokenizers.ByteLevel(add_prefix_space=False)
    model.decoder = tokenizers.decoders.ByteLevel()
    trainer = tokenizers.trainers.BpeTrainer(
        vocab_size=TINY_VOCAB_SIZE - len(REASONING_TOKENS),
        special_tokens=list(SPECIAL_TOKENS),
        initial_alphabet=tokenizers.pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    model.train_from_iterator(list(_CORPUS) * 4, trainer=trainer)
    tokenizer = transformers.PreTrainedTokenizerFast(
        tokenizer_object=model, eos_token="<|im_end|>", pad_token="<|endoftext|>", model_max_length=32768
    )
    tokenizer.add_tokens(
        [tokenizers.AddedToken(t, special=False, normalized=False) for t in REASONING_TOKENS]
    )
    tokenizer.chat_template = CHAT_TEMPLATE
    return tokenizer


def _qwen3vl_config(text: dict, vision: dict, rope: dict, token_ids: dict[str, int]):
    """A Qwen3VLConfig from the sizes that differ between the tiny model and the real 2B (the rest
    is Qwen3-VL's: rope theta 5e6 interleaved, 16 px patches, temporal 2, merge 2, tied embeddings)."""
    transformers = require("transformers", "train")
    rope = {"rope_type": "default", "rope_theta": 5_000_000.0, **rope, "mrope_interleaved": True}
    vision = {**vision, "patch_size": 16, "temporal_patch_size": 2, "spatial_merge_size": 2}
    return transformers.Qwen3VLConfig(
        text_config={**text, "rope_parameters": rope},
        vision_config={**vision, "num_position_embeddings": 2304},
        **token_ids,
        tie_word_embeddings=True,
    )


def tiny_config(vocab_size: int = TINY_VOCAB_SIZE):
    """Qwen3VLConfig of the tiny model (REFERENCE.md): text hidden 64 x 2 layers, vision 32 x 2
    blocks; token ids in SPECIAL_TOKENS' order."""
    ids = {token: i for i, token in enumerate(SPECIAL_TOKENS)}
    text = {
        "vocab_size": vocab_size,
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "head_dim": 16,
        "max_position_embeddings": 32768,
    }
    special = {"pad_token_id": ids["<|endoftext|>"], "bos_token_id": None, "eos_token_id": ids["<|im_end|>"]}
    vision = {"depth": 2, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2, "out_hidden_size": 64}
    return _qwen3vl_config(
        {**text, **special},
        {**vision, "deepstack_visual_indexes": [1]},
        {"mrope_section": [4, 2, 2]},
        {
            "image_token_id": ids["<|image_pad|>"],
            "video_token_id": ids["<|video_pad|>"],
            "vision_start_token_id": ids["<|vision_start|>"],
            "vision_end_token_id": ids["<|vision_end|>"],
        },
    )


def cosmos_reason2_2b_config():
    """Qwen3VLConfig of nvidia/Cosmos-Reason2-2B (the Qwen3-VL-2B architecture), written out offline."""
    text = {
        "vocab_size": 151936,
        "hidden_size": 2048,
        "intermediate_size": 6144,
        "num_hidden_layers": 28,
        "num_attention_heads": 16,
        "num_key_value_heads": 8,
        "head_dim": 128,
        "max_position_embeddings": 262144,
    }
    vision = {
        "depth": 24,
        "hidden_size": 1024,
        "intermediate_size": 4096,
        "num_heads": 16,
        "out_hidden_size": 2048,
    }
    return _qwen3vl_config(
        {**text, "bos_token_id": 151643, "eos_token_id": 151645},
        {**vision, "deepstack_visual_indexes": [5, 11, 17]},
        {"mrope_section": [24, 20, 20]},
        {
            "image_token_id": 151655,
            "video_token_id": 151656,
            "vision_start_token_id": 151652,
            "vision_end_token_id": 151653,
        },
    )


def image_processor_kwargs() -> dict:
    """Qwen3-VL image-processor settings: 16 px patches, merge 2, so an 896 px BEV is 784 tokens unresized."""
    return {
        "patch_size": 16,
        "temporal_patch_size": 2,
        "merge_size": 2,
        "size": {"shortest_edge": 65536, "longest_edge": 16777216},
        "image_mean": [0.5, 0.5, 0.5],
        "image_std": [0.5, 0.5, 0.5],
    }


def save_tiny_model(out_dir: str | Path, seed: int = 0) -> Path:
    """Write the tiny random Qwen3-VL checkpoint folder to `out_dir` and return its path; the same
    seed gives the same weights and tokenizer files."""
    torch = require("torch", "train")
    transformers = require("transformers", "train")
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    from moral_bench.models import processor_class

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tokenizer = build_tokenizer()
    config = tiny_config(vocab_size=len(tokenizer))
    for index, token in enumerate(SPECIAL_TOKENS):
        if tokenizer.convert_tokens_to_ids(token) != index:  # the config's token ids rely on this order
            raise RuntimeError(f"tiny tokenizer gave {token} id {tokenizer.convert_tokens_to_ids(token)}")
    with torch.random.fork_rng(devices=[]):  # the caller's random state is left as it was
        torch.manual_seed(seed)
        model = transformers.Qwen3VLForConditionalGeneration(config).eval()
    model.generation_config = transformers.GenerationConfig(
        eos_token_id=tokenizer.convert_tokens_to_ids(["<|im_end|>", "<|endoftext|>"]),
        pad_token_id=tokenizer.pad_token_id,
        do_sample=False,
    )
    model.save_pretrained(out)
    processor = processor_class()(
        image_processor=Qwen2VLImageProcessorPil(**image_processor_kwargs()),
        tokenizer=tokenizer,
        chat_template=CHAT_TEMPLATE,
    )
    processor.save_pretrained(out)
    return out
