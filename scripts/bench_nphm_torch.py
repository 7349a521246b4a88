#!/usr/bin/env python3
"""PyTorch reference timing of the full-size head models, written from the architecture description (docs/head-models.md),
computing what the original code computes, the way it computes it: the forward identity net
evaluates all 40 members on every point with batched matmuls (EnsembledLinear), the backward
model gathers the 8 nearest anchors + the extra member per point. Random weights, real-shaped
anchors, points uniform in the mesh-extraction box; fp32; `--threads` threads.

    scripts/bench_nphm_torch.py --points 25000 --repeats 3 --threads 2

`--fit-window 10 --fit-points 5000` also times one fitting iteration the way the fitting stage
runs it (Eq. 16 on a window of expression codes: posed SDF of the backward model at every
frame's points with autograd to the codes, L1 SDF + Huber temporal + L2 terms, one Adam step).
"""
import argparse
import statistics
import time

import torch
import torch.nn.functional as F

SQRT2 = 2.0**0.5


def softplus(x):
    return F.softplus(x, beta=100)


def mlp(layers, x, skip=None):
    inp = x
    for i, (w, b) in enumerate(layers):
        if i == skip:
            x = torch.cat([x, inp], -1) / SQRT2
        x = x @ w.transpose(-1, -2) + b.unsqueeze(-2)
        if i + 1 < len(layers):
            x = softplus(x)
    return x


def rand_layers(shapes, slots=None):
    out = []
    for d_in, d_out in shapes:
        lead = () if slots is None else (slots,)
        out.append((torch.randn(*lead, d_out, d_in) / d_in**0.5, torch.zeros(*lead, d_out)))
    return out


def shapes(d_in, hidden, n, skip, legacy, d_out):
    res = []
    for i in range(n):
        i_in = d_in if i == 0 else (hidden + d_in if (skip == i and not legacy) else hidden)
        i_out = d_out if i == n - 1 else (hidden - d_in if (legacy and skip == i + 1) else hidden)
        res.append((i_in, i_out))
    return res


def slot_of(m, n_symm=16):
    return m // 2 if m < 2 * n_symm else m - n_symm


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--points", type=int, default=25000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--fit-window", type=int, default=0, help="frames per fitting window (0: skip)")
    p.add_argument("--fit-points", type=int, default=5000, help="points per frame")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    n_pts = a.points
    lo, hi = torch.tensor([-0.55, -0.50, -0.95]), torch.tensor([0.55, 0.75, 0.40])
    x = lo + (hi - lo) * torch.rand(n_pts, 3)
    anchors = 0.3 * torch.randn(39, 3)
    z_glob, z_loc = 0.02 * torch.randn(64), 0.02 * torch.randn(40, 32)

    # Forward identity: all 40 members, slots shared by symmetric pairs, mirrored x.
    fwd_layers = rand_layers(shapes(99, 200, 5, 2, True, 1), slots=24)
    member_slot = torch.tensor([slot_of(m) for m in range(40)])
    mirror = torch.ones(40, 1, 3)
    mirror[1:32:2, :, 0] = -1

    def forward_identity():
        nodes = torch.cat([anchors, torch.zeros(1, 3)])
        local = (x.unsqueeze(0) - nodes.unsqueeze(1)) * mirror  # [40, P, 3]
        inp = torch.cat([local, z_glob.expand(40, n_pts, 64), z_loc.unsqueeze(1).expand(40, n_pts, 32)], -1)
        layers = [(w[member_slot], b[member_slot]) for w, b in fwd_layers]
        f = mlp(layers, inp, skip=2)[..., 0]  # [40, P]
        d = torch.cdist(x, anchors)
        logits = torch.cat([-((d + 1e-5) ** 2) / 0.01, torch.full((n_pts, 1), -20.0)], 1)
        w = logits.exp()
        w = w / (w.sum(1, keepdim=True) + 1e-6)
        return (w * f.T).sum(1)

    # Deformation nets: forward (legacy skip, 3 out) and backward (append skip, 5 out).
    def deformation(layers, points=x, cond=None):
        if cond is None:
            cond = torch.randn(232).expand(points.shape[0], 232)
        return mlp(layers, torch.cat([points, cond], 1), skip=3)

    fwd_def = rand_layers(shapes(235, 512, 7, 3, True, 3))
    bwd_def = rand_layers(shapes(235, 512, 7, 3, False, 5))
    knn_layers = rand_layers(shapes(101, 200, 5, None, False, 1), slots=24)
    node_type = torch.tensor([slot_of(m) for m in range(40)])

    def backward_sdf(points, cond=None):
        n = points.shape[0]
        out = deformation(bwd_def, points, cond)
        q = torch.cat([points + out[:, :3], out[:, 3:]], 1)  # [P, 5]
        d_all = torch.cdist(q[:, :3], anchors)
        d8, idx = d_all.topk(8, largest=False)
        nodes = torch.cat([idx, torch.full((n, 1), 39)], 1)  # [P, 9]
        pos = torch.cat([torch.cat([anchors, torch.zeros(39, 2)], 1), torch.zeros(1, 5)])
        delta = q.unsqueeze(1) - pos[nodes]
        odd = (nodes % 2 == 1) & (nodes < 32)
        flip = torch.ones_like(delta)
        flip[..., 0] = torch.where(odd, -1.0, 1.0)
        delta = delta * flip
        inp = torch.cat([z_glob.expand(n, 9, 64), z_loc[nodes], delta], -1)
        f = torch.zeros(n, 9)
        types = node_type[nodes]
        for t in range(24):
            sel = types == t
            if sel.any():
                f = f.index_put((sel,), mlp([(w[t], b[t]) for w, b in knn_layers], inp[sel])[:, 0])
        dist = torch.cat([d8, torch.full((n, 1), 0.75)], 1)
        sigma = d8.max(1, keepdim=True).values / 4.0
        w = torch.exp(-((dist / sigma) ** 2) / 2)
        w = w / (w.sum(1, keepdim=True) + 1e-8)
        return (w * f).sum(1)

    def backward_full():
        return backward_sdf(x)

    for name, fn, mflop in [
        ("forward identity, every member", forward_identity, 9.62),
        ("forward deformation", lambda: deformation(fwd_def), 2.62),
        ("backward posed SDF", backward_full, 5.64),
    ]:
        times = []
        with torch.inference_mode():
            fn()
            for _ in range(a.repeats):
                s = time.perf_counter()
                fn()
                times.append(time.perf_counter() - s)
        t = statistics.median(times)
        print(f"pytorch {name:<40} {t / n_pts * 1e6:8.2f} us/point  {mflop * n_pts / t / 1e3:6.1f} GFLOP/s")

    if a.fit_window > 0:
        window, per_frame = a.fit_window, a.fit_points
        fit_x = lo + (hi - lo) * torch.rand(window * per_frame, 3)
        frame = torch.arange(window).repeat_interleave(per_frame)
        codes = (0.02 * torch.randn(window, 232)).requires_grad_()
        opt = torch.optim.Adam([codes], lr=1e-3)

        def fit_iteration():
            sdf = backward_sdf(fit_x, codes[frame])
            loss = (
                10.0 * sdf.abs().mean()
                + 0.1 * F.huber_loss(codes[1:], codes[:-1], delta=1.0)
                + 0.0025 * codes.pow(2).sum(-1).mean()
            )
            opt.zero_grad()
            loss.backward()
            opt.step()

        fit_iteration()
        times = []
        for _ in range(a.repeats):
            s = time.perf_counter()
            fit_iteration()
            times.append(time.perf_counter() - s)
        print(
            f"pytorch fitting iteration, window of {window} frames x {per_frame} points: "
            f"{statistics.median(times):.2f} s per iteration"
        )


if __name__ == "__main__":
    main()
