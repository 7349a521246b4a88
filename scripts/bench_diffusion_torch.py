"""PyTorch timing of the same paper-size denoiser, for a ratio against `cargo bench -p
facetalk-diffusion --bench diffusion` run on the same machine. Written from the paper's
description (docs/diffusion.md), random weights; not needed by the tests.

    python scripts/bench_diffusion_torch.py [--threads 2] [--seconds 4] [--repeats 3]

Sampling times are the median of --repeats runs after a warm-up run, as the Rust bench's.
"""
import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from bench_timing import median_seconds

D_EXP, D_AUDIO, D, LAYERS, HEADS, FF = 200, 768, 256, 4, 8, 1024


class Film(nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(D, 2 * D)

    def forward(self, y, temb):
        scale, shift = self.linear(F.mish(temb)).unsqueeze(1).chunk(2, dim=-1)
        return y * (1 + scale) + shift


class Block(nn.Module):
    def __init__(self):
        super().__init__()
        self.norm_self, self.norm_ff = nn.LayerNorm(D), nn.LayerNorm(D)
        self.qkv, self.out = nn.Linear(D, 3 * D), nn.Linear(D, D)
        self.value, self.cross_out = nn.Linear(D, D), nn.Linear(D, D)
        self.ff = nn.Sequential(nn.Linear(D, FF), nn.GELU(), nn.Linear(FF, D))
        self.films = nn.ModuleList([Film() for _ in range(3)])

    def forward(self, h, temb, cross, bias):
        b, n, _ = h.shape
        q, k, v = self.qkv(self.norm_self(h)).view(b, n, 3, HEADS, D // HEADS).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        h = h + self.films[0](self.out(a.transpose(1, 2).reshape(b, n, D)), temb)
        h = h + self.films[1](cross, temb)
        return h + self.films[2](self.ff(self.norm_ff(h)), temb)


class Denoiser(nn.Module):
    def __init__(self):
        super().__init__()
        self.inp, self.audio, self.outp = nn.Linear(D_EXP, D), nn.Linear(D_AUDIO, D), nn.Linear(D, D_EXP)
        self.time = nn.Sequential(nn.Linear(D, D), nn.SiLU(), nn.Linear(D, D))
        self.blocks = nn.ModuleList([Block() for _ in range(LAYERS)])

    def context(self, audio):
        a = self.audio(audio)
        return [blk.cross_out(blk.value(a)) for blk in self.blocks]

    def forward(self, x, t, context, bias):
        i = torch.arange(D // 2)
        angle = t[:, None].float() / 10000 ** (2 * i / D)
        pe = torch.stack([angle.sin(), angle.cos()], -1).flatten(1)
        temb = self.time(pe)
        h = self.inp(x)
        for blk, cross in zip(self.blocks, context):
            h = blk(h, temb, cross, bias)
        return self.outp(h)


def bias(n):
    slopes = torch.tensor([2 ** (-8 * (h + 1) / HEADS) for h in range(HEADS)])
    i = torch.arange(n)
    dist = (i[:, None] - i[None, :]).float()
    b = -slopes[:, None, None] * dist
    return b.masked_fill(dist < 0, float("-inf"))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = Denoiser()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    x0 = torch.randn(32, 48, D_EXP)
    audio = torch.randn(32, 48, D_AUDIO)
    b48 = bias(48)

    def train_step():
        t = torch.randint(0, 1000, (32,))
        pred = model(x0 + torch.randn_like(x0), t, model.context(audio), b48)
        loss = F.mse_loss(pred, x0)
        opt.zero_grad()
        loss.backward()
        opt.step()

    train_step()
    start = time.perf_counter()
    for _ in range(3):
        train_step()
    print(f"training: {(time.perf_counter() - start) / 3:.2f} s/step (batch 32 x 48 frames)")

    n = round(args.seconds * 24)
    with torch.no_grad():
        audio = torch.randn(2, n, D_AUDIO)
        ctx = model.context(audio)
        bn = bias(n)
        x = torch.randn(2, n, D_EXP)

        def calls(steps, ctx):
            for s in range(steps):
                model(x, torch.full((2,), 999 - s * 20), ctx, bn)

        for steps in (50, 20):
            elapsed, _ = median_seconds(args.repeats, lambda: calls(steps, ctx))
            print(f"{steps} guided network calls: {elapsed / args.seconds:.3f} s per second of audio")
        # CPU autocast: linear layers in bfloat16, as `--precision bf16` runs ours.
        with torch.autocast("cpu", dtype=torch.bfloat16):
            ctx = model.context(audio)
            elapsed, _ = median_seconds(args.repeats, lambda: calls(50, ctx))
        print(f"50 guided network calls, bf16 autocast: {elapsed / args.seconds:.3f} s per second of audio")


if __name__ == "__main__":
    main()
