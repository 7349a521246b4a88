#!/usr/bin/env python3
"""Coefficients of the vectorised erf in crates/facetalk-kernels/src/simd_math.rs.

For |x| >= 0.75, erf(x) = 1 - exp(-x^2) erfcx(x), and erfcx is fitted by a polynomial Q(t) in
t = 1 / (1 + x / 2) on [0.75, 4] (beyond 4, erf is 1 in f32), weighted by exp(-x^2) so that
the error of erf itself is minimised; iteratively reweighted least squares moves the fit
towards minimax. Below 0.75 the kernel uses erf's Taylor series. Prints the Rust constants and
the error of the whole f32 evaluation against scipy's erf.

Usage: PYTHON scripts/fit_erf.py   (numpy and scipy)
"""
import math

import numpy as np
from scipy.special import erf, erfcx

SPLIT, CLAMP, DEGREE = 0.75, 4.0, 6

x = np.linspace(SPLIT, CLAMP, 20001)
t = 1 / (1 + 0.5 * x)
weight = np.exp(-x * x)
V = np.vander(t, DEGREE + 1, increasing=True)
lw = np.ones_like(x)
for _ in range(40):
    q, *_ = np.linalg.lstsq(V * (weight * lw)[:, None], erfcx(x) * weight * lw, rcond=None)
    err = np.abs(weight * (V @ q - erfcx(x)))
    lw *= (err / err.max() + 1e-3) ** 0.5
taylor = [2 / math.sqrt(math.pi) * (-1) ** n / (math.factorial(n) * (2 * n + 1)) for n in range(9)]


def horner(c, v):
    acc = np.zeros_like(v)
    for ci in np.asarray(c, np.float32)[::-1]:
        acc = acc * v + ci
    return acc


xs = np.linspace(0, 6, 600001).astype(np.float32)
a = np.minimum(xs, np.float32(CLAMP))
tt = np.float32(1) / (np.float32(1) + np.float32(0.5) * a)
ours = np.where(a < SPLIT, a * horner(taylor, a * a), 1 - np.exp(-a * a) * horner(q, tt))
print(f"// fit error {err.max():.2e}; f32 evaluation, max abs error {np.abs(ours - erf(xs.astype(np.float64))).max():.2e}")
print("const ERF_TAYLOR: [f32; 9] = [" + ", ".join(f"{c:.9e}" for c in taylor) + "];")
print("const ERFCX_IN_T: [f32; 7] = [" + ", ".join(f"{c:.9e}" for c in q) + "];")
