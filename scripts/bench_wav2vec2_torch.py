#!/usr/bin/env python3
"""PyTorch + transformers reference timing for the wav2vec2-base forward pass.

Random weights from the base config (facebook/wav2vec2-base shapes), the same test signal as
`cargo bench -p facetalk-audio --bench wav2vec2`, eval mode, no grad. Prints the median of
`--repeats` runs after one warm-up. Needs torch and transformers (never needed by the tests).
"""
import argparse
import math
import statistics
import time

import torch
from transformers import Wav2Vec2Config, Wav2Vec2Model


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Wav2Vec2Model(Wav2Vec2Config()).eval()
    n = int(a.seconds * 16000)
    t = torch.arange(n, dtype=torch.float64) / 16000
    wav = 0.3 * torch.sin(2 * math.pi * 220 * t) + 0.1 * torch.sin(2 * math.pi * 1700 * t)
    x = wav.float()
    x = ((x - x.mean()) / torch.sqrt(x.var(unbiased=False) + 1e-7))[None]
    times = []
    with torch.inference_mode():
        model(x)
        for _ in range(a.repeats):
            s = time.perf_counter()
            out = model(x).last_hidden_state
            times.append(time.perf_counter() - s)
    print(
        f"pytorch {torch.__version__} wav2vec2-base {a.seconds} s ({out.shape[1]} frames), "
        f"{a.threads} threads: {statistics.median(times):8.3f} s"
    )


if __name__ == "__main__":
    main()
