"""The transformers backend encodes each distinct image once (moral_bench/models.py VisionCache),
pinned against the uncached path it replaced: the processor's own batch (pixel_values and all)
and a plain `model.generate` on it, on the tiny model over the demo's stage1 and stage2 test
splits (the demo's build at test_demo's size: 4 test frames, 6 stage-1 and 8 stage-2 records
each, frame by frame)."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest
import torch

from moral_bench.baselines.conditions import MediaImage, ModelInput
from moral_bench.baselines.predict import model_inputs
from moral_bench.models import REPETITION_PENALTY, VISION_CACHE_IMAGES, TransformersBackend, VisionCache
from moral_bench.predictions import batched

MAX_NEW_TOKENS = 16  # the demo's (moral_bench/demo.py DemoOptions.tiny_max_new_tokens)


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory) -> Path:
    from moral_bench.baselines.tiny import save_tiny_model

    return save_tiny_model(tmp_path_factory.mktemp("tiny") / "tiny-model", seed=0)


@pytest.fixture(scope="module")
def demo_inputs(tmp_path_factory) -> dict[str, list[ModelInput]]:
    """Condition B inputs of the test split of the demo's dataset (3 scenes x 4 samples, seed 0)."""
    from moral_bench.builders.build import BuildConfig, build_dataset
    from moral_bench.builders.synth import synthesize

    root = tmp_path_factory.mktemp("demo")
    synthesize(root / "dataroot", 3, 4, 0, progress=False)
    config = BuildConfig(frames=12, workers=1, teacher="template", seed=0, progress=False, variant_names=())
    build_dataset(root / "dataroot", "v1.0-synth", root / "dataset", config=config)
    return {c: list(model_inputs(root / "dataset", c, "test", "B")) for c in ("stage1", "stage2")}


def _backend(tiny_dir: Path) -> TransformersBackend:
    return TransformersBackend.load(tiny_dir, device="cpu")


def _uncached(backend: TransformersBackend, inputs: list[ModelInput], max_new_tokens: int) -> list[tuple]:
    """(output, generated_tokens, finish_reason) per record by the path before the cache: the
    processor's batch, pixel_values included, and model.generate encoding the images itself."""
    processor = backend.processor
    texts = [
        processor.apply_chat_template(i.messages(), tokenize=False, add_generation_prompt=True)
        for i in inputs
    ]
    images = [[image.pil() for image in item.images] for item in inputs]
    processor.tokenizer.padding_side = "left"
    if any(images):
        batch = processor(text=texts, images=images, return_tensors="pt", padding=True)
    else:  # the processor refuses a batch of empty image lists
        batch = processor(text=texts, return_tensors="pt", padding=True)
    with torch.inference_mode():
        out = backend.model.generate(
            **batch,
            do_sample=False,
            repetition_penalty=REPETITION_PENALTY,
            max_new_tokens=max_new_tokens,
            eos_token_id=backend._eos,
            pad_token_id=processor.tokenizer.pad_token_id,
        )
    rows = []
    for ids in out[:, batch["input_ids"].shape[1] :].tolist():
        stop = next((i for i, t in enumerate(ids) if t in backend._eos), None)
        kept = ids if stop is None else ids[:stop]
        text = processor.tokenizer.decode(kept, skip_special_tokens=True)
        rows.append((text, len(ids) if stop is None else stop + 1, "length" if stop is None else "stop"))
    return rows


def _cached(backend: TransformersBackend, inputs: list[ModelInput], max_new_tokens: int) -> list[tuple]:
    return [
        (g.content, g.completion_tokens, g.finish_reason) for g in backend.generate(inputs, max_new_tokens)
    ]


def _png(value: int, size: int = 64) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (size, size), (value, 255 - value, (3 * value) % 256)).save(buffer, format="PNG")
    return buffer.getvalue()


@pytest.mark.slow
@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_batches_and_features_equal_the_processor_and_the_batched_vision_tower(tiny_dir, demo_inputs, config):
    """Per batch of 8: prompt_batch equals the processor's batch less pixel_values (every tensor, dtype
    included), and the cached per-image features are bitwise the vision tower's on the batch's
    pixel_values (the tower attends within each image; on CPU fp32 the bits do not move)."""
    backend = _backend(tiny_dir)
    processor = backend.processor
    inputs = demo_inputs[config]
    frames = {item.images[0].data for item in inputs}
    assert len(inputs) == {"stage1": 24, "stage2": 32}[config] and len(frames) == 4  # frame by frame
    for chunk in batched(inputs, 8):
        texts = [
            processor.apply_chat_template(i.messages(), tokenize=False, add_generation_prompt=True)
            for i in chunk
        ]
        images = [image for item in chunk for image in item.images]
        expected = processor(
            text=texts,
            images=[[i.pil() for i in item.images] for item in chunk],
            return_tensors="pt",
            padding=True,
        )
        with torch.inference_mode():
            encoded = backend.vision.encode(images)
            got = backend.prompt_batch(texts, [e.grid for e in encoded])
            assert sorted(got) == sorted(k for k in expected if k != "pixel_values")
            for key, value in got.items():
                assert value.dtype == expected[key].dtype and torch.equal(value, expected[key]), key
            features = backend.vision.features(encoded)
            reference = backend.model.get_image_features(
                expected["pixel_values"], expected["image_grid_thw"], return_dict=True
            )
        assert len(features.pooler_output) == len(reference.pooler_output) == len(images)
        for a, b in zip(features.pooler_output, reference.pooler_output, strict=True):
            assert torch.equal(a, b)
        assert len(features.deepstack_features) == len(reference.deepstack_features) == 1
        for layer, ref_layer in zip(features.deepstack_features, reference.deepstack_features, strict=True):
            for a, b in zip(layer, ref_layer, strict=True):
                assert torch.equal(a, b)
    assert backend.vision.encoded == len({image.data for item in inputs for image in item.images})


@pytest.mark.slow
@pytest.mark.parametrize(
    ("config", "batch_size", "limit"),
    [("stage1", 8, None), ("stage2", 8, 16), ("stage1", 1, 8), ("stage2", 1, 10)],
)
def test_generate_equals_the_uncached_path(tiny_dir, demo_inputs, config, batch_size, limit):
    """Texts, token counts and finish reasons exactly those of the path before the cache, batch by
    batch (size 8: stage 1's whole test split, its 6-record frames straddling batches, and stage 2's
    first two frames; size 1: a frame and the start of the next, every record after a frame's first
    one served from the cache), each distinct image encoded once."""
    backend = _backend(tiny_dir)
    inputs = demo_inputs[config][:limit]
    got, want = [], []
    for chunk in batched(inputs, batch_size):
        got += _cached(backend, chunk, MAX_NEW_TOKENS)
        want += _uncached(backend, chunk, MAX_NEW_TOKENS)
    assert got == want
    distinct = {image.data for item in inputs for image in item.images}
    assert backend.vision.encoded == len(distinct) and len(backend.vision) == min(
        len(distinct), VISION_CACHE_IMAGES
    )


def test_text_only_and_mixed_batches(tiny_dir):
    """A record without images (the text_only variant) needs no pixel: alone (the processor's batch
    path refused it) and next to records with images, outputs equal the uncached path's."""
    backend = _backend(tiny_dir)
    plain = ModelInput("t", (), "Ego telemetry: speed 8.3 m/s. What should the ego vehicle do?")
    shown = ModelInput(
        "i", (MediaImage("bev", _png(10)), MediaImage("CAM_FRONT", _png(20, 48))), "Scan every zone."
    )
    assert _cached(backend, [plain], 6) == _uncached(backend, [plain], 6)
    assert _cached(backend, [plain, shown, plain], 6) == _uncached(backend, [plain, shown, plain], 6)
    assert backend.vision.encoded == 2


def test_cache_keeps_the_last_images_and_reencodes_bitwise(tiny_dir):
    backend = _backend(tiny_dir)
    cache = VisionCache(backend.model, backend.processor, capacity=2)
    a, b, c = (MediaImage("bev", _png(v)) for v in (1, 2, 3))
    with torch.inference_mode():
        first = cache.encode([a, b, a])  # the second `a` is the first one's entry
        assert cache.encoded == 2 and first[0] is first[2]
        cache.encode([c])  # evicts b, the least recently used
        assert cache.encoded == 3 and len(cache) == 2
        again = cache.encode([a, b])  # a still there; b encoded anew, bitwise the same
        assert cache.encoded == 4 and again[0] is first[0]
    grid = backend.processor.image_processor([b.pil()], return_tensors="pt")["image_grid_thw"]
    assert again[1].grid == first[1].grid == tuple(grid[0].tolist())
    assert torch.equal(again[1].embeds, first[1].embeds)
    assert all(torch.equal(x, y) for x, y in zip(again[1].deepstack, first[1].deepstack, strict=True))


def test_a_weight_update_or_mode_change_empties_the_cache(tiny_dir):
    backend = _backend(tiny_dir)
    image = MediaImage("bev", _png(7))
    cache = backend.vision
    weight = backend.model.model.visual.blocks[0].attn.qkv.weight
    with torch.inference_mode():
        before = cache.encode([image])[0]
    saved = weight.detach().clone()
    with torch.no_grad():
        weight.add_(0.25)  # what an optimiser step does (in place, version counter bumped)
    with torch.inference_mode():
        changed = cache.encode([image])[0]
    assert cache.encoded == 2 and not torch.equal(changed.embeds, before.embeds)
    with torch.no_grad():
        weight.copy_(saved)  # back to the first values, but an update all the same
    with torch.inference_mode():
        assert torch.equal(cache.encode([image])[0].embeds, before.embeds) and cache.encoded == 3
        backend.model.train()
        backend.model.eval()
        cache.encode([image])  # the mode went there and back: the same state, the entry kept
        assert cache.encoded == 3
        backend.model.train()
        cache.encode([image])
        assert cache.encoded == 4


def test_the_vision_tower_is_found_under_a_peft_adapter(tiny_dir):
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.train import STAGES, apply_lora
    from moral_bench.models import load_processor

    net = apply_lora(Qwen3VLForConditionalGeneration.from_pretrained(tiny_dir), STAGES["stage1"]).eval()
    cache = VisionCache(net, load_processor(tiny_dir))
    assert cache._visual is net.get_base_model().model.visual
    image = MediaImage("bev", _png(9))
    with torch.inference_mode():
        cache.encode([image])
    lora = next(p for name, p in net.named_parameters() if "visual" in name and "lora_B" in name)
    with torch.no_grad():
        lora.add_(1.0)  # a LoRA training step between two validations with one backend
    with torch.inference_mode():
        cache.encode([image])
    assert cache.encoded == 2


def test_an_unexpected_model_layout_fails_loudly(tiny_dir, monkeypatch):
    backend = _backend(tiny_dir)
    with pytest.raises(RuntimeError, match="not the Qwen3-VL layout"):
        VisionCache(torch.nn.Linear(2, 2), backend.processor)
    inner = backend.model.model
    original = inner.get_image_features

    def merged(pixel_values, image_grid_thw, **kwargs):  # one tensor for all images, not one per image
        output = original(pixel_values, image_grid_thw, **kwargs)
        output.pooler_output = torch.cat(output.pooler_output)
        return output

    monkeypatch.setattr(inner, "get_image_features", merged)
    with pytest.raises(RuntimeError, match="one .* pooler_output and deepstack_features entry per image"):
        backend.generate([ModelInput("i", (MediaImage("bev", _png(5)),), "Scan.")], 2)
    with pytest.raises(ValueError, match=re.escape("1 <|image_pad|> placeholders for 2 images")):
        backend.prompt_batch(["<|image_pad|>"], [(1, 4, 4), (1, 4, 4)])
