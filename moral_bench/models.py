"""Model files shared by the baselines and the judge: the image-only Qwen3-VL processor (loaded the
same way for the tiny model and real checkpoints) and the names of a training run's files.

In the core because both baselines/ (predict, train, the tiny model) and judges/ (a local
checkpoint as judge) load checkpoints, and neither may import the other (tests/test_imports.py).
Importing this module imports neither torch nor transformers.

transformers' Qwen3VLProcessor insists on a video processor, and the video processor
needs torchvision, which does not import next to the CPU torch this project pins. The
benchmark never feeds video, so this subclass declares only an image processor (the PIL
Qwen2-VL one) and a tokenizer; everything else (the image-token expansion, the chat
template, mm_token_type_ids) is Qwen3VLProcessor's own code.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

ADAPTER_LINEAGE = "moral_bench.json"
"""File in a saved adapter folder naming its base model and (stage 2) the Stage-1 adapter under it
(written by moral_bench.baselines.train, read by moral_bench.baselines.backends)."""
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
