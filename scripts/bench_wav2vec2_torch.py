#!/usr/bin/env python3
"""PyTorch + transformers reference timing for the wav2vec2-base forward pass.

Random weights from the base config (facebook/wav2vec2-base shapes), the same test signal as
`cargo bench -p facetalk-audio --bench wav2vec2`, eval mode, no grad. Prints the median of
`--repeats` runs after one warm-up, then the same at `--fps` as FaceFormer and FaceTalk run it
(and our pipeline: docs/audio.md): the conv features interpolated linearly (align_corners) to
round(seconds * fps) frames before the feature projection and the transformer encoder. With
--bf16, both again under CPU autocast to bfloat16 (what `--precision bf16` compares with). Needs
torch and transformers (never needed by the tests).
"""
import argparse
import math

import torch
from bench_timing import median_seconds
from transformers import Wav2Vec2Config, Wav2Vec2Model


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--fps", type=float, default=24.0)
    p.add_argument("--bf16", action="store_true", help="also time under bf16 autocast")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Wav2Vec2Model(Wav2Vec2Config()).eval()
    n = int(a.seconds * 16000)
    t = torch.arange(n, dtype=torch.float64) / 16000
    wav = 0.3 * torch.sin(2 * math.pi * 220 * t) + 0.1 * torch.sin(2 * math.pi * 1700 * t)
    x = wav.float()
    x = ((x - x.mean()) / torch.sqrt(x.var(unbiased=False) + 1e-7))[None]
    frames = round(n * a.fps / 16000)

    def at_frame_rate():
        conv = model.feature_extractor(x)  # [1, 512, T50]
        conv = torch.nn.functional.interpolate(conv, size=frames, mode="linear", align_corners=True)
        hidden, _ = model.feature_projection(conv.transpose(1, 2))
        return model.encoder(hidden).last_hidden_state

    with torch.inference_mode():
        full = median_seconds(a.repeats, lambda: model(x).last_hidden_state)
        interpolated = median_seconds(a.repeats, at_frame_rate)
    print(
        f"pytorch {torch.__version__} wav2vec2-base {a.seconds} s ({full[1].shape[1]} frames), "
        f"{a.threads} threads: {full[0]:8.3f} s"
    )
    print(
        f"pytorch wav2vec2-base {a.seconds} s at {a.fps:g} fps ({frames} frames, interpolated "
        f"conv features), {a.threads} threads: {interpolated[0]:8.3f} s"
    )
    if a.bf16:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            full_bf16 = median_seconds(a.repeats, lambda: model(x).last_hidden_state)
            interpolated_bf16 = median_seconds(a.repeats, at_frame_rate)
        error = (full_bf16[1].float() - full[1]).norm() / full[1].norm()
        print(
            f"pytorch wav2vec2-base {a.seconds} s, bf16 autocast, {a.threads} threads: "
            f"{full_bf16[0]:8.3f} s (relative RMS difference from f32 {error:.2e})"
        )
        print(
            f"pytorch wav2vec2-base {a.seconds} s at {a.fps:g} fps, bf16 autocast, "
            f"{a.threads} threads: {interpolated_bf16[0]:8.3f} s"
        )


if __name__ == "__main__":
    main()
