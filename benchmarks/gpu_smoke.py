"""GPU smoke benchmark: a 2B-sized Qwen3-VL (the real Cosmos-Reason2-2B config, random bf16 weights).

Measures, through the project's own code paths (baselines.backends, baselines.train):
model load time (from_pretrained of a saved checkpoint), VRAM after load and at peak,
greedy tokens/s on an 896 px BEV + CAM_FRONT stage-2 input (repetition penalty 1.3),
and N LoRA stage-2 steps (r=8 vision, r=16 LM) with training tokens/s and peak memory.
Prints a table next to the paper's figures (4.27 GB / 4.61 GB, 42 tok/s, on an 8 GB
laptop GPU). Random weights cost exactly what trained ones do; the text they write is
noise, so no quality figure is printed.

Needs CUDA; exits 2 with a message without it. Sized for < 5 minutes on one H100.
Run: bash benchmarks/gpu_smoke.sh [--new-tokens 256] [--train-steps 20] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

PAPER = {"vram_load_gb": 4.27, "vram_peak_gb": 4.61, "tokens_per_s": 42.0}
PAPER_DEVICE = "8 GB laptop GPU (paper)"


def _bev_png() -> bytes:
    """A BEV-like 896 px PNG: black, the five range rings, a scatter of coloured 2 px points."""
    import cv2
    import numpy as np

    image = np.zeros((896, 896, 3), np.uint8)
    for radius_m in (10, 20, 30, 40, 50):
        cv2.circle(image, (448, 448), int(radius_m * 8.96), (90, 90, 90), 1, cv2.LINE_8)
    rng = np.random.default_rng(0)
    for u, v in rng.integers(0, 894, size=(3000, 2)):
        image[v : v + 2, u : u + 2] = (0, 200, 70)
    ok, data = cv2.imencode(".png", image[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 3])
    return data.tobytes()


def _cam_jpeg() -> bytes:
    """A 1600 x 900 JPEG (the nuScenes camera size) of smooth noise."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(1)
    small = rng.integers(0, 255, size=(45, 80, 3), dtype=np.uint8)
    ok, data = cv2.imencode(".jpg", cv2.resize(small, (1600, 900), interpolation=cv2.INTER_LINEAR))
    return data.tobytes()


def _checkpoint(folder: Path) -> float:
    """Save a random 2B checkpoint (bf16) with the tiny tokenizer/processor; returns the build seconds.

    The tokenizer is the tiny one (no download): its ids fit the 151,936-row vocabulary and
    the config's special-token ids are set to its own, so every code path runs unchanged.
    """
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    from moral_bench.baselines.tiny import SPECIAL_TOKENS, cosmos_reason2_2b_config, save_tiny_model

    start = time.perf_counter()
    tiny = save_tiny_model(folder / "tiny")
    config = cosmos_reason2_2b_config()
    ids = {t: i for i, t in enumerate(SPECIAL_TOKENS)}
    config.image_token_id = ids["<|image_pad|>"]
    config.video_token_id = ids["<|video_pad|>"]
    config.vision_start_token_id = ids["<|vision_start|>"]
    config.vision_end_token_id = ids["<|vision_end|>"]
    config.text_config.eos_token_id = ids["<|im_end|>"]
    config.text_config.pad_token_id = ids["<|endoftext|>"]
    torch.manual_seed(0)
    with torch.device("cuda"):
        model = Qwen3VLForConditionalGeneration._from_config(config, dtype=torch.bfloat16)
    model.generation_config.eos_token_id = [ids["<|im_end|>"], ids["<|endoftext|>"]]
    model.generation_config.pad_token_id = ids["<|endoftext|>"]
    out = folder / "random-2b"
    model.save_pretrained(out)
    for name in ("tokenizer.json", "tokenizer_config.json", "chat_template.jinja", "processor_config.json"):
        (out / name).write_bytes((tiny / name).read_bytes())
    del model
    torch.cuda.empty_cache()
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--new-tokens", type=int, default=256, help="greedy tokens per generation run")
    parser.add_argument("--runs", type=int, default=3, help="timed generation runs (after one warm-up)")
    parser.add_argument("--train-steps", type=int, default=20)
    parser.add_argument("--target-tokens", type=int, default=512, help="supervised completion length")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)

    import torch

    if not torch.cuda.is_available():
        print("gpu_smoke: CUDA is not available (torch.cuda.is_available() is False); run on a CUDA machine",
              file=sys.stderr)  # fmt: skip
        return 2

    from moral_bench.baselines.backends import TransformersBackend
    from moral_bench.baselines.conditions import MediaImage, ModelInput, student_text
    from moral_bench.baselines.train import (
        STAGES,
        apply_lora,
        encode_example,
        forward_backward,
        optimizer_step,
    )

    device_name = torch.cuda.get_device_name(0)
    figures: dict = {"device": device_name, "torch": torch.__version__}
    with tempfile.TemporaryDirectory(prefix="moral-gpu-smoke-") as tmp:
        figures["build_random_checkpoint_s"] = _checkpoint(Path(tmp))
        torch.cuda.reset_peak_memory_stats()
        backend = TransformersBackend.load(Path(tmp) / "random-2b", device="cuda")
    figures["params"] = sum(p.numel() for p in backend.model.parameters())
    figures["model_load_s"] = backend.load_info.load_s
    figures["vram_load_gb"] = backend.load_info.vram_load_bytes / 1e9
    figures["dtype"] = backend.load_info.dtype

    row = {
        "id": "s2-smoke-decision-0",
        "prompt": "Ego telemetry: speed 8.3 m/s, heading 12.0 deg, yaw_rate 0.02 rad/s, steering -1.5 deg.\n\n"
        "Question: What should the ego vehicle do now?",
        "telemetry": "speed 8.3 m/s, heading 12.0 deg, yaw_rate 0.02 rad/s, steering -1.5 deg",
    }
    bev_only = ModelInput(row["id"], (MediaImage("bev", _bev_png()),), student_text(row, "stage2"))
    with_cam = ModelInput(row["id"], (*bev_only.images, MediaImage("CAM_FRONT", _cam_jpeg())), bev_only.text)
    for label, item in (("bev", bev_only), ("bev_cam", with_cam)):
        backend.generate([item], 8)  # warm-up: kernels, allocator
        torch.cuda.synchronize()
        tokens, seconds = 0, 0.0
        for _ in range(args.runs):
            start = time.perf_counter()
            (gen,) = backend.generate([item], args.new_tokens)
            torch.cuda.synchronize()
            seconds += time.perf_counter() - start
            tokens += gen.completion_tokens
        figures[f"tokens_per_s_{label}"] = tokens / seconds
        figures[f"latency_s_{label}"] = seconds / args.runs
        figures[f"generated_tokens_{label}"] = tokens / args.runs
    figures["vram_peak_gb"] = torch.cuda.max_memory_allocated() / 1e9

    # Stage-2 LoRA steps on BEV + CAM_FRONT + a CoT-length completion.
    processor = backend.processor
    target = " ".join(["[PHYSICS_WORK] closing 4.5 m/s, ttc 2.7 s."] * (args.target_tokens // 16))
    example = encode_example(processor, with_cam, target)
    net = apply_lora(backend.model, STAGES["stage2"])
    net.train()
    params = [p for p in net.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=STAGES["stage2"].lr)
    from transformers import get_cosine_schedule_with_warmup

    scheduler = get_cosine_schedule_with_warmup(optimizer, 0, args.train_steps)
    pad_id = processor.tokenizer.pad_token_id
    torch.cuda.reset_peak_memory_stats()
    forward_backward(net, [example], pad_id, "cuda", True)  # warm-up step, not timed
    optimizer_step(params, optimizer, scheduler)
    torch.cuda.synchronize()
    start = time.perf_counter()
    trained = 0
    losses = []
    for _ in range(args.train_steps):
        loss, tokens = forward_backward(net, [example], pad_id, "cuda", True)
        optimizer_step(params, optimizer, scheduler)
        trained += tokens
        losses.append(loss)
    torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    figures.update({
        "train_sequence_tokens": len(example.input_ids),
        "train_trainable_params": sum(p.numel() for p in params),
        "train_steps": args.train_steps,
        "train_s_per_step": elapsed / args.train_steps,
        "train_tokens_per_s": trained / elapsed,
        "train_peak_gb": torch.cuda.max_memory_allocated() / 1e9,
        "train_loss_first_last": [losses[0], losses[-1]],
    })  # fmt: skip

    rows = [
        ("model load (s)", f"{figures['model_load_s']:.1f}", "-"),
        ("VRAM at load (GB)", f"{figures['vram_load_gb']:.2f}", f"{PAPER['vram_load_gb']:.2f}"),
        ("VRAM peak, inference (GB)", f"{figures['vram_peak_gb']:.2f}", f"{PAPER['vram_peak_gb']:.2f}"),
        ("greedy tok/s, BEV", f"{figures['tokens_per_s_bev']:.1f}", f"{PAPER['tokens_per_s']:.0f}"),
        ("greedy tok/s, BEV + CAM_FRONT", f"{figures['tokens_per_s_bev_cam']:.1f}", "-"),
        ("latency per answer, BEV + CAM (s)", f"{figures['latency_s_bev_cam']:.2f}", "-"),
        ("LoRA stage-2 trainable params", f"{figures['train_trainable_params']:,}", "52M (paper)"),
        (
            f"LoRA stage-2 s/step ({figures['train_sequence_tokens']} tok)",
            f"{figures['train_s_per_step']:.3f}",
            "-",
        ),
        ("LoRA stage-2 train tok/s", f"{figures['train_tokens_per_s']:.0f}", "-"),
        ("LoRA stage-2 peak memory (GB)", f"{figures['train_peak_gb']:.2f}", "-"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"\n{'figure':<{width}}  {device_name[:28]:>28}  {PAPER_DEVICE:>28}")
    for name, ours, paper in rows:
        print(f"{name:<{width}}  {ours:>28}  {paper:>28}")
    print(
        "\nrandom bf16 weights, real 2B shapes; the paper's card differs: compare orders of magnitude, not digits."
    )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
