"""The local model layer shared by the baselines and the judge: loading a checkpoint, the
image-only Qwen3-VL processor, and the one Transformers backend (`TransformersBackend`), which
answers with moral_bench.reply.Reply like the endpoint client does.

In the core because both baselines/ (predict, train, the tiny model) and judges/ (a local
checkpoint as judge) run checkpoints, and neither may import the other (tests/test_imports.py).
Importing this module imports neither torch nor transformers: every use imports them inside.
The baselines run `TransformersBackend.load(model).generate` (a Qwen3-VL checkpoint, SPEC section
12), the judge `TransformersBackend.load_any(folder).chat` (any image-text-to-text checkpoint).

transformers' Qwen3VLProcessor insists on a video processor, and the video processor
needs torchvision, which does not import next to the CPU torch this project pins. The
benchmark never feeds video, so `processor_class()` declares only an image processor (the PIL
Qwen2-VL one) and a tokenizer; everything else (the image-token expansion, the chat
template, mm_token_type_ids) is Qwen3VLProcessor's own code.
"""

from __future__ import annotations

import inspect
import json
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from moral_bench.errors import BadInput, require
from moral_bench.reply import Reply

ADAPTER_LINEAGE = "moral_bench.json"
"""File in a saved adapter folder naming its base model and (stage 2) the Stage-1 adapter under it
(written by moral_bench.baselines.train, read by load_model_and_processor)."""
REPETITION_PENALTY = 1.3
VISION_CACHE_IMAGES = 12
"""Images whose vision features a TransformersBackend keeps, least recently used out. Records come
frame by frame (a frame's BEV and CAM_FRONT, or its six cameras, serve all its records), so the
last frame or two is all a batch can reuse: 12 is two condition-A frames, six B/C/D ones
(a Cosmos-Reason2-2B BEV's features are about 13 MB in bf16)."""
TRAIN_RECORD = "train.json"
"""The record of a `moral-bench train` run in its out folder (schemas/train.schema.json); a folder
holding it is a train out folder (its merged/ or adapter/ is the checkpoint)."""


@cache
def processor_class() -> type:
    """The ImageOnlyQwen3VLProcessor class (built lazily: importing this module must not import torch)."""
    from transformers import Qwen3VLProcessor
    from transformers.processing_utils import ProcessorMixin

    class ImageOnlyQwen3VLProcessor(Qwen3VLProcessor):
        """Qwen3VLProcessor without the video processor; attributes: image_processor, tokenizer."""

        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            # Qwen3VLProcessor.__init__ passes a video processor to ProcessorMixin; set its token
            # attributes here and initialise the mixin with the two sub-processors only.
            self.image_token = getattr(tokenizer, "image_token", None) or "<|image_pad|>"
            self.video_token = getattr(tokenizer, "video_token", None) or "<|video_pad|>"
            self.image_token_id = tokenizer.convert_tokens_to_ids(self.image_token)
            self.video_token_id = tokenizer.convert_tokens_to_ids(self.video_token)
            ProcessorMixin.__init__(self, image_processor, tokenizer, chat_template=chat_template)
            self.vision_start_token = getattr(tokenizer, "vision_start_token", None) or "<|vision_start|>"
            self.vision_end_token = getattr(tokenizer, "vision_end_token", None) or "<|vision_end|>"
            self.vision_start_token_id = tokenizer.convert_tokens_to_ids(self.vision_start_token)
            self.vision_end_token_id = tokenizer.convert_tokens_to_ids(self.vision_end_token)

    return ImageOnlyQwen3VLProcessor


def load_processor(model: str | Path):
    """Load the image-only processor of a checkpoint folder or hub id (tokenizer + PIL image processor).

    Left padding is set, since the processor serves batched generation; the training
    collator pads on its own terms.
    """
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    image_processor = Qwen2VLImageProcessorPil.from_pretrained(str(model))
    processor = processor_class().from_pretrained(str(model), image_processor=image_processor)
    processor.tokenizer.padding_side = "left"
    return processor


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
    """Each distinct image (keyed by its encoded bytes) run through the vision tower once, its
    features reused by every record showing it; the last `capacity` images are kept.

    An image is encoded alone through the model's own `get_image_features`: the tower attends
    within each image, so on CPU (fp32) its features are bitwise those of the batched call
    (tests/test_vision_cache.py). The cache empties when a vision parameter is replaced, moved or
    updated through autograd-visible ops, or the train/eval mode changes (a `.data` write is not
    seen). RuntimeError when the model is not the Qwen3-VL layout this relies on: never a silent
    fallback.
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

    def encode(self, images: Sequence) -> list[EncodedImage]:
        """The EncodedImage of each image (baselines.conditions.MediaImage: `data` bytes, `pil()`),
        in order (call under torch.inference_mode)."""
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

    def _encode(self, image) -> EncodedImage:
        processed = self.processor.image_processor([image.pil()], return_tensors="pt")
        pixels, grid = processed["pixel_values"], processed["image_grid_thw"]
        device = self.model.device
        output = self._inner.get_image_features(pixels.to(device), grid.to(device), return_dict=True)
        self.encoded += 1
        tokens = int(grid.prod()) // self._visual.spatial_merge_size**2
        embeds = getattr(output, "pooler_output", None)
        deepstack = getattr(output, "deepstack_features", None)

        def one_image(part) -> bool:
            return isinstance(part, tuple | list) and len(part) == 1 and tuple(part[0].shape[:1]) == (tokens,)

        if not (one_image(embeds) and isinstance(deepstack, list | tuple) and all(map(one_image, deepstack))):
            raise RuntimeError(
                f"{type(self._inner).__name__}.get_image_features gave {type(output).__name__} without one "
                f"({tokens}, hidden) pooler_output and deepstack_features entry per image; the vision "
                "cache in moral_bench.models expects the Qwen3-VL layout of transformers 5"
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
            "moral_bench.models expects (model.visual, model.get_image_features, "
            "forward(mm_encoder_outputs=...), as in transformers 5)"
        )
    return inner, visual


class TransformersBackend:
    """Local generation with Qwen3VLForConditionalGeneration (greedy, repetition penalty 1.3):
    `TransformersBackend.load(model)`, or a loaded (model, processor) pair (the trainer's
    validation). Images are encoded once (VisionCache): the weights must not change meanwhile."""

    name = "transformers"

    def __init__(
        self, model, processor, model_name: str, load_info: LoadInfo | None = None, *, vision: bool = True
    ):
        self.model = model
        self.processor = processor
        self.model_name = model_name
        self.load_info = load_info or LoadInfo(load_s=0.0, device=str(model.device), dtype=str(model.dtype))
        self._eos = _eos_ids(model, processor)
        # vision=False (load_any: a layout that may not be Qwen3-VL): `chat` only, no `generate`
        self.vision = VisionCache(model, processor) if vision else None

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

    @classmethod
    def load_any(cls, path: str | Path, device: str | None = None) -> TransformersBackend:
        """Any local image-text-to-text checkpoint folder (AutoModelForImageTextToText, the dtype
        it was saved in), for `chat`."""
        path = Path(path)
        torch = require("torch", "train")
        transformers = require("transformers", "train")
        start = time.perf_counter()
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        processor = _auto_processor(path)
        net = transformers.AutoModelForImageTextToText.from_pretrained(path, dtype="auto").to(device)
        net.eval()
        info = LoadInfo(load_s=time.perf_counter() - start, device=device, dtype=str(net.dtype))
        return cls(net, processor, str(path), info, vision=False)

    def chat(self, messages: list[dict], *, max_new_tokens: int, thinking: bool) -> Reply:
        """One conversation (the processor's chat template, images inline) decoded greedily; the
        reasoning split off by the checkpoint's own response parser, else at `</think>`; finish
        "stop" when the last token is an end-of-sequence one, else "length"."""
        torch = require("torch", "train")
        inputs = self.processor.apply_chat_template(
            messages,
            add_generation_prompt=True,
            tokenize=True,
            return_dict=True,
            return_tensors="pt",
            # control tokens inside the texts (a candidate writing <|im_end|>) stay plain text
            sanitize_control_tokens=True,
            enable_thinking=thinking,
        ).to(self.load_info.device)
        with torch.inference_mode():
            output = self.model.generate(**inputs, max_new_tokens=max_new_tokens, do_sample=False)
        prompt_len = inputs["input_ids"].shape[1]
        new_ids = output[0, prompt_len:].tolist()
        content, reasoning = self._split_reasoning(new_ids, inputs["input_ids"][0].tolist())
        eos = self.model.generation_config.eos_token_id
        eos_ids = set(eos if isinstance(eos, list) else [eos])
        finished = bool(new_ids) and new_ids[-1] in eos_ids
        return Reply(content, reasoning, "stop" if finished else "length", len(new_ids))

    def _split_reasoning(self, new_ids, prompt_ids) -> tuple[str, str | None]:
        tokenizer = getattr(self.processor, "tokenizer", self.processor)
        if getattr(tokenizer, "response_template", None) is not None:
            # The checkpoint ships its own response parser (e.g. Gemma 4's thinking channel).
            parsed = self.processor.parse_response(new_ids, prefix=prompt_ids)
            thinking = parsed.get("thinking") or parsed.get("reasoning_content") or parsed.get("reasoning")
            return parsed.get("content") or "", thinking
        text = self.processor.decode(new_ids, skip_special_tokens=True)
        if "</think>" in text:
            reasoning, _, content = text.partition("</think>")
            return content.strip(), reasoning.replace("<think>", "", 1).strip()
        return text, None

    def generate(self, inputs: Sequence, max_new_tokens: int) -> list[Reply]:
        """One Reply per input (baselines.conditions.ModelInput: `messages()`, `images`), in order."""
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
        results = []
        for ids in out[:, batch["input_ids"].shape[1] :].tolist():
            stop = next((i for i, t in enumerate(ids) if t in self._eos), None)
            text = self.processor.tokenizer.decode(
                ids if stop is None else ids[:stop], skip_special_tokens=True
            )
            # The end-of-turn token is generated too; padding after it is not.
            finish, tokens = ("length", len(ids)) if stop is None else ("stop", stop + 1)
            results.append(Reply(text, None, finish, tokens))
        return results

    def prompt_batch(self, texts: list[str], grids: Sequence[tuple[int, int, int]]) -> dict:
        """The processor's text tensors for `texts` whose image placeholders show images of these
        patch grids (in order): `processor(text=texts, images=...)`'s without processing a pixel,
        through Qwen3VLProcessor.__call__'s own text-path pieces."""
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


def inference_dtype(device: str):
    """bf16 on a CUDA device that supports it, else fp32 (CPU kernels are fp32-first)."""
    torch = require("torch", "train")
    if device.startswith("cuda") and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float32


def load_model_and_processor(model: str | Path, dtype=None, device: str = "cpu"):
    """(Qwen3VLForConditionalGeneration, image-only processor) of a checkpoint, merged if it is an adapter.

    A `moral-bench train` out folder stands for its merged/ or adapter/. A PEFT adapter
    (adapter_config.json) is merged into its base (a Stage-2 adapter's moral_bench.json names the
    Stage-1 adapter, merged first); the processor comes from the adapter folder when it has one.
    """
    transformers = require("transformers", "train")
    # On CUDA the weights load straight onto the device (no full copy in host memory first).
    options = {"dtype": dtype, "device_map": device} if device.startswith("cuda") else {"dtype": dtype}
    path = Path(model)
    if (path / TRAIN_RECORD).is_file():  # a `moral-bench train` out folder: its merged model or adapter
        path = path / "merged" if (path / "merged" / "config.json").is_file() else path / "adapter"
        model = path
    adapter_config = path / "adapter_config.json"
    if adapter_config.is_file():
        peft = require("peft", "train")
        base = json.loads(adapter_config.read_text()).get("base_model_name_or_path")
        if not base:
            raise BadInput(f"{adapter_config}: no base_model_name_or_path; cannot find the base model")
        net = transformers.Qwen3VLForConditionalGeneration.from_pretrained(base, **options)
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


def _auto_processor(path: Path):
    """AutoProcessor for the checkpoint; for a Qwen3-VL folder whose processor cannot load
    (Qwen3VLProcessor wants a video processor, which needs torchvision), the image-only one."""
    transformers = require("transformers", "train")
    processor = transformers.AutoProcessor.from_pretrained(path)
    if hasattr(processor, "image_processor"):
        return processor
    # AutoProcessor fell back to the bare tokenizer: the folder's processor class is not importable.
    config = transformers.AutoConfig.from_pretrained(path)
    if config.model_type not in ("qwen3_vl", "qwen3_vl_moe"):
        raise BadInput(f"{path}: no image processor could be loaded for model type {config.model_type!r}")
    return load_processor(path)
