"""Generation backends for conditions A-D: local transformers, or any OpenAI-compatible endpoint.

Both decode greedily with repetition penalty 1.3 (SPEC section 12) and return one
Generation per ModelInput. The transformers backend loads checkpoints through
`from_pretrained` (a hub id, a folder, a MoRAL merged checkpoint, or a PEFT adapter
folder over its base) and encodes each distinct image once (VisionCache: records come
frame by frame, and a frame's records share its BEV and CAM_FRONT); the openai backend
sends the images as data URIs and reads a separated thinking trace from
`message.reasoning` (vLLM) or `reasoning_content` (older).
"""

from __future__ import annotations

import inspect
import json
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from moral_bench import endpoint, media
from moral_bench.baselines.conditions import MediaImage, ModelInput
from moral_bench.errors import BadInput, require

REPETITION_PENALTY = 1.3
BACKENDS: tuple[str, ...] = ("transformers", "openai")
VISION_CACHE_IMAGES = 12
"""Images whose vision features a TransformersBackend keeps, least recently used out. Records come
frame by frame (a frame's BEV and CAM_FRONT, or its six cameras, serve all its records), so the
last frame or two is all a batch can reuse: 12 is two condition-A frames, six B/C/D ones
(a Cosmos-Reason2-2B BEV's features are about 13 MB in bf16)."""


@dataclass(frozen=True)
class Generation:
    """One model answer: the raw text, an optional separated reasoning trace, and its cost."""

    output: str
    reasoning: str | None
    generated_tokens: int
    finish_reason: str  # "stop" | "length"


@dataclass
class LoadInfo:
    """What loading the model cost: seconds, and CUDA memory right after loading (bytes, None off CUDA)."""

    load_s: float
    device: str
    dtype: str | None = None
    vram_load_bytes: int | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EncodedImage:
    """One image as the vision tower saw it: its patch grid (t, h, w), its features after the
    merger (`embeds`, tokens x hidden) and one tokens x hidden tensor per deepstack layer."""

    grid: tuple[int, int, int]
    embeds: Any
    deepstack: tuple


class VisionCache:
    """Each distinct image decoded, processed and run through the vision tower once, its features
    reused by every record (of this batch or a later one) that shows the same image.

    Keyed by the image's encoded bytes (exact: equal bytes decode to equal pixels). An image is
    encoded alone, through the model's own `get_image_features` (what `generate` calls on the
    batch's pixel_values): the vision tower attends within each image (cu_seqlens), so its
    features do not depend on which other images share the call, and on CPU (fp32) they are
    bitwise those of the batched call (tests/test_vision_cache.py). The last `capacity` images
    are kept. The weights are taken as fixed: the cache empties when a vision parameter is
    replaced, moved or updated in place through autograd-visible ops (an optimiser step), or the
    tower's train/eval mode changes; a write through `.data` is not seen (the trainer builds a
    new backend for each validation).

    RuntimeError when the model is not the Qwen3-VL layout this relies on (`model.visual`,
    `model.get_image_features`, a `forward` taking `mm_encoder_outputs`) or the features do not
    have the shape it expects: never a silent fallback.
    """

    def __init__(self, model, processor, capacity: int = VISION_CACHE_IMAGES):
        self.model = model
        self.processor = processor
        self.capacity = capacity
        self.encoded = 0  # images run through the vision tower so far
        self._inner, self._visual = _qwen3vl_vision(model)
        self._entries: OrderedDict[bytes, EncodedImage] = OrderedDict()
        self._state: tuple | None = None

    def __len__(self) -> int:
        return len(self._entries)

    def encode(self, images: Sequence[MediaImage]) -> list[EncodedImage]:
        """The EncodedImage of each image, in order (call under torch.inference_mode)."""
        state = self._weights_state()
        if state != self._state:
            self._entries.clear()
            self._state = state
        out = []
        for image in images:
            entry = self._entries.get(image.data)
            if entry is None:
                entry = self._encode(image)
                self._entries[image.data] = entry
                if len(self._entries) > self.capacity:
                    self._entries.popitem(last=False)
            else:
                self._entries.move_to_end(image.data)
            out.append(entry)
        return out

    def features(self, encoded: Sequence[EncodedImage]):
        """The batch's image features as `get_image_features` returns them (per image, in order),
        for `generate(mm_encoder_outputs={"image": ...})`."""
        from transformers.models.qwen3_vl.modeling_qwen3_vl import BaseModelOutputWithDeepstackFeatures

        layers = len(encoded[0].deepstack)
        return BaseModelOutputWithDeepstackFeatures(
            pooler_output=tuple(e.embeds for e in encoded),
            deepstack_features=[tuple(e.deepstack[i] for e in encoded) for i in range(layers)],
        )

    def _encode(self, image: MediaImage) -> EncodedImage:
        processed = self.processor.image_processor([image.pil()], return_tensors="pt")
        pixels, grid = processed["pixel_values"], processed["image_grid_thw"]
        device = self.model.device
        output = self._inner.get_image_features(pixels.to(device), grid.to(device), return_dict=True)
        self.encoded += 1
        tokens = int(grid.prod()) // self._visual.spatial_merge_size**2
        embeds, deepstack = (
            getattr(output, "pooler_output", None),
            getattr(output, "deepstack_features", None),
        )

        def one_image(part) -> bool:
            return isinstance(part, tuple | list) and len(part) == 1 and tuple(part[0].shape[:1]) == (tokens,)

        if not (one_image(embeds) and isinstance(deepstack, list | tuple) and all(map(one_image, deepstack))):
            raise RuntimeError(
                f"{type(self._inner).__name__}.get_image_features gave {type(output).__name__} without one "
                f"({tokens}, hidden) pooler_output and deepstack_features entry per image; the vision "
                "cache in moral_bench.baselines.backends expects the Qwen3-VL layout of transformers 5"
            )
        return EncodedImage(tuple(grid[0].tolist()), embeds[0], tuple(d[0] for d in deepstack))

    def _weights_state(self) -> tuple:
        tensors = [*self._visual.parameters(), *self._visual.buffers()]
        return (
            any(m.training for m in self._visual.modules()),
            tuple((t.data_ptr(), t._version) for t in tensors),
        )


def _qwen3vl_vision(model):
    """(the Qwen3VLModel under `model` and any PEFT wrapper, its vision tower), or RuntimeError."""
    torch = require("torch", "train")
    net = model.get_base_model() if callable(getattr(model, "get_base_model", None)) else model
    inner = getattr(net, "model", None)
    visual = getattr(inner, "visual", None)
    forward = getattr(net, "forward", None)
    if not (
        isinstance(visual, torch.nn.Module)
        and isinstance(getattr(visual, "spatial_merge_size", None), int)
        and callable(getattr(inner, "get_image_features", None))
        and callable(forward)
        and "mm_encoder_outputs" in inspect.signature(forward).parameters
    ):
        raise RuntimeError(
            f"{type(net).__name__}: not the Qwen3-VL layout the vision cache in "
            "moral_bench.baselines.backends expects (model.visual, model.get_image_features, "
            "forward(mm_encoder_outputs=...), as in transformers 5)"
        )
    return inner, visual


class TransformersBackend:
    """Local generation with Qwen3VLForConditionalGeneration (greedy, repetition penalty 1.3).

    Build with `TransformersBackend.load(model)` from a path or hub id, or wrap an
    already loaded (model, processor) pair (the trainer does, for validation). Each distinct
    image is encoded once for all the records showing it (VisionCache); the weights must not
    change during the backend's life.
    """

    name = "transformers"

    def __init__(self, model, processor, model_name: str, load_info: LoadInfo | None = None):
        self.model = model
        self.processor = processor
        self.model_name = model_name
        self.load_info = load_info or LoadInfo(load_s=0.0, device=str(model.device), dtype=str(model.dtype))
        self._eos = _eos_ids(model, processor)
        self.vision = VisionCache(model, processor)

    @classmethod
    def load(cls, model: str | Path, device: str | None = None) -> TransformersBackend:
        """Load a checkpoint for inference: bf16 on CUDA where supported, fp32 on CPU."""
        torch = require("torch", "train")
        start = time.perf_counter()
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        dtype = inference_dtype(device)
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        net, processor = load_model_and_processor(model, dtype=dtype, device=device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        info = LoadInfo(
            load_s=time.perf_counter() - start,
            device=device,
            dtype=str(dtype).removeprefix("torch."),
            vram_load_bytes=torch.cuda.memory_allocated() if device.startswith("cuda") else None,
        )
        return cls(net, processor, str(model), info)

    def generate(self, inputs: list[ModelInput], max_new_tokens: int) -> list[Generation]:
        torch = require("torch", "train")
        texts = [
            self.processor.apply_chat_template(item.messages(), tokenize=False, add_generation_prompt=True)
            for item in inputs
        ]
        self.processor.tokenizer.padding_side = "left"  # generation continues from the right end
        with torch.inference_mode():
            encoded = self.vision.encode([image for item in inputs for image in item.images])
            batch = {
                key: value.to(self.model.device)
                for key, value in self.prompt_batch(texts, [e.grid for e in encoded]).items()
            }
            if encoded:  # what generate would compute from the batch's pixel_values, image by image
                batch["mm_encoder_outputs"] = {"image": self.vision.features(encoded)}
            out = self.model.generate(
                **batch,
                do_sample=False,
                repetition_penalty=REPETITION_PENALTY,
                max_new_tokens=max_new_tokens,
                eos_token_id=self._eos,
                pad_token_id=self.processor.tokenizer.pad_token_id,
            )
        new = out[:, batch["input_ids"].shape[1] :].tolist()
        results = []
        for ids in new:
            stop = next((i for i, t in enumerate(ids) if t in self._eos), None)
            kept = ids if stop is None else ids[:stop]
            results.append(
                Generation(
                    output=self.processor.tokenizer.decode(kept, skip_special_tokens=True),
                    reasoning=None,
                    # The end-of-turn token is generated too; padding after it is not.
                    generated_tokens=len(ids) if stop is None else stop + 1,
                    finish_reason="length" if stop is None else "stop",
                )
            )
        return results

    def prompt_batch(self, texts: list[str], grids: Sequence[tuple[int, int, int]]) -> dict:
        """The processor's text tensors for `texts` whose image placeholders show images of these
        patch grids (in order): input_ids, attention_mask, mm_token_type_ids (+ image_grid_thw),
        equal to `processor(text=texts, images=...)`'s without processing a pixel.

        Qwen3VLProcessor.__call__'s text path through its own pieces: each placeholder expanded
        by `replace_image_token`, the tokenizer with the processor's text defaults
        (return_token_type_ids=False, padding), `create_mm_token_type_ids`.
        """
        torch = require("torch", "train")
        processor = self.processor
        placeholders = sum(text.count(processor.image_token) for text in texts)
        if placeholders != len(grids):
            raise ValueError(f"{placeholders} {processor.image_token} placeholders for {len(grids)} images")
        thw = torch.tensor(grids, dtype=torch.int64) if grids else None
        if grids:
            replacements = [
                processor.replace_image_token({"image_grid_thw": thw}, image_idx=i) for i in range(len(grids))
            ]
            texts, _ = processor.get_text_with_replacements(list(texts), replacements)
        batch = dict(
            processor.tokenizer(texts, padding=True, return_tensors="pt", return_token_type_ids=False)
        )
        batch["mm_token_type_ids"] = torch.tensor(processor.create_mm_token_type_ids(batch["input_ids"]))
        if thw is not None:
            batch["image_grid_thw"] = thw
        return batch

    def peak_memory_bytes(self) -> int | None:
        torch = require("torch", "train")
        return torch.cuda.max_memory_allocated() if str(self.model.device).startswith("cuda") else None


class OpenAIBackend:
    """Generation over one or more OpenAI-compatible chat endpoints (e.g. `vllm serve
    nvidia/Cosmos-Reason2-2B`): a thin adapter over moral_bench.endpoint.ChatClient.

    temperature 0 (greedy), repetition_penalty 1.3 in the body (vLLM's sampling parameter); a
    batch is sent as concurrent requests, at most `concurrency` in flight per endpoint, retried
    with backoff (Retry-After honoured), a failing endpoint's requests going to the others. The
    endpoints are checked up front (GET /models, seconds): unreachable ones leave the rotation,
    BadInput when none answers. The API key comes from OPENAI_API_KEY ("EMPTY" by default).
    """

    name = "openai"

    def __init__(
        self,
        model: str,
        base_url: str | Sequence[str],
        timeout_s: float = 600.0,
        *,
        concurrency: int = 8,
        max_retries: int = 4,
        backoff_s: float = 1.0,
        max_backoff_s: float = 60.0,
    ):
        if not base_url:
            raise BadInput("--backend openai needs --base-url (e.g. http://127.0.0.1:8000/v1)")
        start = time.perf_counter()
        self.client = endpoint.ChatClient(
            base_url,
            endpoint.api_key(),
            concurrency=concurrency,
            timeout_s=timeout_s,
            max_retries=max_retries,
            backoff_s=backoff_s,
            max_backoff_s=max_backoff_s,
            what="predict",
        )
        try:
            self.client.check()
        except BadInput as exc:
            raise BadInput(
                f"cannot reach {', '.join(self.client.urls)}: {exc}; is the server running?"
            ) from None
        self.model_name = model
        self.base_url = ", ".join(self.client.urls)
        self.load_info = LoadInfo(
            load_s=time.perf_counter() - start, device="remote", extra={"base_url": self.base_url}
        )

    def endpoints(self) -> dict[str, dict[str, int]]:
        """Per endpoint URL: requests sent, served, failed (ChatClient.counters)."""
        return self.client.counters()

    def _one(self, item: ModelInput, max_new_tokens: int) -> Generation:
        parts = [media.image_part(image.data, image.mime) for image in item.images]
        body = {
            "model": self.model_name,
            "messages": item.messages(parts),
            "temperature": 0.0,
            "max_tokens": max_new_tokens,
            "repetition_penalty": REPETITION_PENALTY,
        }
        try:
            reply = self.client.chat(body)
        except endpoint.EndpointError as exc:
            raise BadInput(f"record {item.id}: no reply from {self.base_url}: {exc}") from None
        return Generation(
            output=reply.content or "",
            reasoning=reply.reasoning,
            generated_tokens=reply.completion_tokens or 0,
            finish_reason="length" if reply.finish_reason == "length" else "stop",
        )

    def generate(self, inputs: list[ModelInput], max_new_tokens: int) -> list[Generation]:
        return self.client.map(lambda item: self._one(item, max_new_tokens), inputs)

    def peak_memory_bytes(self) -> int | None:
        return None  # the server's memory is not ours to measure


def inference_dtype(device: str):
    """bf16 on a CUDA device that supports it, else fp32 (CPU kernels are fp32-first)."""
    torch = require("torch", "train")
    if device.startswith("cuda") and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float32


def load_model_and_processor(model: str | Path, dtype=None, device: str = "cpu"):
    """(Qwen3VLForConditionalGeneration, image-only processor) of a checkpoint, merged if it is an adapter.

    A `moral-bench train` out folder stands for its merged/ checkpoint (stage 2) or its
    adapter/ (stage 1). A folder holding adapter_config.json is a PEFT adapter: its base model is loaded from
    `base_model_name_or_path` and the adapter merged in (a MoRAL Stage-2 adapter's
    moral_bench.json names the Stage-1 adapter, merged first); the processor comes from the
    adapter folder when it holds one (the trainer saves it there), else from the base.
    """
    transformers = require("transformers", "train")
    from moral_bench.models import load_processor

    # On CUDA the weights load straight onto the device (no full copy in host memory first).
    options = {"dtype": dtype, "device_map": device} if device.startswith("cuda") else {"dtype": dtype}
    path = Path(model)
    if (
        path / "train.json"
    ).is_file():  # a `moral-bench train` out folder: its merged model, else its adapter
        path = path / "merged" if (path / "merged" / "config.json").is_file() else path / "adapter"
        model = path
    adapter_config = path / "adapter_config.json"
    if adapter_config.is_file():
        peft = require("peft", "train")
        base = json.loads(adapter_config.read_text()).get("base_model_name_or_path")
        if not base:
            raise BadInput(f"{adapter_config}: no base_model_name_or_path; cannot find the base model")
        net = transformers.Qwen3VLForConditionalGeneration.from_pretrained(base, **options)
        from moral_bench.models import ADAPTER_LINEAGE

        lineage = path / ADAPTER_LINEAGE  # written by baselines.train: a Stage-2 adapter sits on Stage 1
        first = json.loads(lineage.read_text()).get("stage1_adapter") if lineage.is_file() else None
        if first:
            net = peft.PeftModel.from_pretrained(net, first).merge_and_unload()
        net = peft.PeftModel.from_pretrained(net, str(path)).merge_and_unload()
        processor_source = path if (path / "tokenizer_config.json").is_file() else base
    else:
        if path.exists() and not (path / "config.json").is_file():
            raise BadInput(
                f"--model {path}: no config.json (nor adapter_config.json); pass a checkpoint folder"
            )
        net = transformers.Qwen3VLForConditionalGeneration.from_pretrained(str(model), **options)
        processor_source = model
    return net.to(device).eval(), load_processor(processor_source)


def _eos_ids(model, processor) -> list[int]:
    """End-of-generation ids: the generation config's, plus <|im_end|> (the chat turn end)."""
    configured = model.generation_config.eos_token_id
    ids = set(configured if isinstance(configured, list) else [configured] if configured is not None else [])
    im_end = processor.tokenizer.convert_tokens_to_ids("<|im_end|>")
    if isinstance(im_end, int) and im_end != processor.tokenizer.unk_token_id:
        ids.add(im_end)
    return sorted(ids)


def make_backend(
    backend: str, model: str, base_url: str | Sequence[str] | None = None
) -> TransformersBackend | OpenAIBackend:
    """A backend by name ("transformers" | "openai") for a model path/id (base_url: one URL or
    several)."""
    if backend == "transformers":
        return TransformersBackend.load(model)
    if backend == "openai":
        return OpenAIBackend(model, base_url or "")
    raise BadInput(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
