//! bfloat16 products for frozen models (`--precision bf16`): weights and activations rounded to
//! bf16 (round to nearest even), products summed in f32, as PyTorch's CPU autocast runs a
//! linear layer.
//!
//! With AVX512-BF16 (AMD Zen 4, Intel Cooper Lake / Sapphire Rapids and later) `vdpbf16ps`
//! multiplies and adds two bf16 pairs into each f32 lane: twice the multiply-adds of an f32 FMA
//! per instruction. The kernel here keeps a 6 x 64 block of the output in 24 registers; the
//! weight is packed once into panels of 64 columns whose consecutive rows are paired in one
//! 32-bit word (the instruction's operand layout), the activations are rounded and paired per
//! call. Elsewhere, and with `FACETALK_SIMD=portable`, the same rounded operands go through the
//! f32 gemm: the same numbers up to the order of the sums, no faster.

use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::product::{Parallelism, View, check_strided, product};

/// The number format of a frozen model's matrix products.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Full single precision: the parity tests' numbers.
    #[default]
    F32,
    /// Operands rounded to bfloat16 (8 significant bits), sums in f32.
    Bf16,
}

impl FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            other => Err(format!("precision is f32 or bf16, not {other:?}")),
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        })
    }
}

/// `x` rounded to the nearest bfloat16 (ties to even), as its 16 bits; NaN stays NaN.
pub fn to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) | 0x40) as u16;
    }
    let rounding = 0x7fff + ((bits >> 16) & 1);
    (bits.wrapping_add(rounding) >> 16) as u16
}

/// The f32 value of bfloat16 bits.
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// `x` rounded to bfloat16, as f32.
pub fn round_bf16(x: f32) -> f32 {
    from_bf16(to_bf16(x))
}

/// Whether this CPU runs the `vdpbf16ps` kernel (and `FACETALK_SIMD` does not turn it off).
pub fn hardware_bf16() -> bool {
    static HAVE: OnceLock<bool> = OnceLock::new();
    *HAVE.get_or_init(|| {
        crate::simd_math::level() != crate::simd_math::SimdLevel::Portable && detect()
    })
}

#[cfg(target_arch = "x86_64")]
fn detect() -> bool {
    is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bf16")
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> bool {
    false
}

/// Output rows of one register block.
const MR: usize = 6;
/// Output columns of one register block and of a weight panel: four 16-lane vectors.
const NR: usize = 64;
/// Row pairs of the weight per pass over a panel (a 64 KB slice, in L2).
const KC: usize = 256;

/// A weight [in, out] in bfloat16, packed for [`Bf16Weight::accumulate`].
#[derive(Debug, Clone)]
pub struct Bf16Weight {
    inputs: usize,
    outputs: usize,
    packed: Packed,
}

/// The weight as the path this CPU runs reads it.
#[derive(Debug, Clone)]
enum Packed {
    /// For the kernel: panel p, row pair q, column c at `(p * pairs + q) * NR + c`, rows 2q
    /// (low half) and 2q + 1 (high half) of column p NR + c; zero past the last row and column.
    Panels(Vec<u32>),
    /// For the f32 gemm: the rounded weight [in, out].
    Rounded(Vec<f32>),
}

impl Bf16Weight {
    /// Rounds and packs `weight` [inputs, outputs] (row-major) for this CPU.
    pub fn new(inputs: usize, outputs: usize, weight: &[f32]) -> Self {
        Self::packed_for(inputs, outputs, weight, hardware_bf16())
    }

    /// [`Self::new`] for the kernel (`kernel`) or for the f32 gemm.
    fn packed_for(inputs: usize, outputs: usize, weight: &[f32], kernel: bool) -> Self {
        assert_eq!(
            weight.len(),
            inputs * outputs,
            "weight [{inputs}, {outputs}]"
        );
        if !kernel {
            let rounded = weight.iter().copied().map(round_bf16).collect();
            return Self {
                inputs,
                outputs,
                packed: Packed::Rounded(rounded),
            };
        }
        let pairs = inputs.div_ceil(2);
        let mut panels = vec![0u32; outputs.div_ceil(NR) * pairs * NR];
        let bits = |row: usize, col: usize| {
            if row < inputs {
                to_bf16(weight[row * outputs + col]) as u32
            } else {
                0
            }
        };
        for col in 0..outputs {
            let (p, c) = (col / NR, col % NR);
            for q in 0..pairs {
                panels[(p * pairs + q) * NR + c] = bits(2 * q, col) | bits(2 * q + 1, col) << 16;
            }
        }
        Self {
            inputs,
            outputs,
            packed: Packed::Panels(panels),
        }
    }

    /// `out` [rows, out] += `x` W, the rows of `x` starting `stride` values apart (they may
    /// overlap: a convolution's windows), each rounded to bf16.
    pub fn accumulate(
        &self,
        x: &[f32],
        rows: usize,
        stride: usize,
        out: &mut [f32],
        parallelism: Parallelism,
    ) {
        check_strided((rows, stride), (self.inputs, self.outputs), x, out);
        if rows == 0 || self.inputs == 0 {
            return;
        }
        match &self.packed {
            Packed::Panels(panels) => {
                self.accumulate_kernel(panels, x, rows, stride, out, parallelism)
            }
            Packed::Rounded(weight) => {
                self.accumulate_rounded(weight, x, rows, stride, out, parallelism)
            }
        }
    }

    /// The portable path: rounded operands through the f32 gemm.
    fn accumulate_rounded(
        &self,
        weight: &[f32],
        x: &[f32],
        rows: usize,
        stride: usize,
        out: &mut [f32],
        parallelism: Parallelism,
    ) {
        let used = (rows - 1) * stride + self.inputs;
        let rounded: Vec<f32> = x[..used].iter().copied().map(round_bf16).collect();
        // SAFETY: every row of `rounded` lies inside it, the weight holds in x out values and
        // `out` rows x out (checked in `accumulate` and `new`).
        unsafe {
            product(
                (rows, self.outputs, self.inputs),
                out.as_mut_ptr(),
                self.outputs,
                true,
                View::rows(rounded.as_ptr(), stride),
                View::rows(weight.as_ptr(), self.outputs),
                1.0,
                parallelism,
            );
        }
    }

    /// The `vdpbf16ps` path: blocks of rows split over the threads, each block's rows rounded
    /// and paired once, then every panel of the weight swept over them.
    fn accumulate_kernel(
        &self,
        panels: &[u32],
        x: &[f32],
        rows: usize,
        stride: usize,
        out: &mut [f32],
        parallelism: Parallelism,
    ) {
        let threads = match parallelism {
            Parallelism::None => 1,
            Parallelism::Rayon(0) => rayon::current_num_threads(),
            Parallelism::Rayon(n) => n,
        };
        // Four blocks per thread balance the rows; at most 192 rows keep a block's pairs in L2.
        let block = rows
            .div_ceil(4 * threads)
            .next_multiple_of(MR)
            .clamp(MR, 192);
        let pairs = self.inputs.div_ceil(2);
        let run = |buffer: &mut Vec<u32>, (b, out): (usize, &mut [f32])| {
            let first = b * block;
            let n = out.len() / self.outputs;
            buffer.clear();
            buffer.resize(n.next_multiple_of(MR) * pairs, 0);
            for (r, paired) in buffer.chunks_exact_mut(pairs).take(n).enumerate() {
                let start = (first + r) * stride;
                pair_row(&x[start..start + self.inputs], paired);
            }
            // SAFETY: the CPU has AVX512-BF16 (`hardware_bf16`); `buffer` holds the block's
            // rows padded to MR, `out` its n rows of the layer's outputs.
            unsafe { self.block_kernel(panels, buffer, n, out) };
        };
        if threads == 1 {
            let mut buffer = Vec::new();
            out.chunks_mut(block * self.outputs)
                .enumerate()
                .for_each(|item| run(&mut buffer, item));
        } else {
            out.par_chunks_mut(block * self.outputs)
                .enumerate()
                .for_each_init(Vec::new, run);
        }
    }

    /// `out` [n, outputs] += the paired rows `a` [n padded to MR, pairs] times the weight's
    /// `panels`.
    ///
    /// # Safety
    /// The CPU has AVX-512F and AVX512-BF16.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn block_kernel(&self, panels: &[u32], a: &[u32], n: usize, out: &mut [f32]) {
        let pairs = self.inputs.div_ceil(2);
        for (p, panel) in panels.chunks_exact(pairs * NR).enumerate() {
            let columns = NR.min(self.outputs - p * NR);
            for k0 in (0..pairs).step_by(KC) {
                let depth = KC.min(pairs - k0);
                for r0 in (0..n).step_by(MR) {
                    let tile = Tile {
                        a: &a[r0 * pairs + k0..],
                        a_stride: pairs,
                        b: &panel[k0 * NR..(k0 + depth) * NR],
                        rows: MR.min(n - r0),
                        columns,
                    };
                    let at = r0 * self.outputs + p * NR;
                    // SAFETY: the caller's CPU features; the tile's rows and columns lie in
                    // `out` (rows below n, columns below outputs).
                    unsafe { tile.accumulate(&mut out[at..], self.outputs) };
                }
            }
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    unsafe fn block_kernel(&self, _: &[u32], _: &[u32], _: usize, _: &mut [f32]) {
        unreachable!("hardware_bf16 is false off x86-64")
    }
}

/// Rounds `row` to bf16 and pairs consecutive values into `paired` (low half first); an odd
/// last value is paired with zero.
fn pair_row(row: &[f32], paired: &mut [u32]) {
    let mut values = row.chunks_exact(2);
    for (p, v) in paired.iter_mut().zip(&mut values) {
        *p = to_bf16(v[0]) as u32 | (to_bf16(v[1]) as u32) << 16;
    }
    if let [last] = values.remainder() {
        paired[row.len() / 2] = to_bf16(*last) as u32;
    }
}

/// One register block: up to MR rows of paired activations against one weight panel's slice.
#[cfg(target_arch = "x86_64")]
struct Tile<'a> {
    /// Row r's pairs at `a[r * a_stride..]`.
    a: &'a [u32],
    a_stride: usize,
    /// The panel's pairs [depth, NR].
    b: &'a [u32],
    /// Rows and columns of the output to update (at most MR and NR).
    rows: usize,
    columns: usize,
}

#[cfg(target_arch = "x86_64")]
impl Tile<'_> {
    /// `out` (rows `stride` apart) += the block's product.
    ///
    /// # Safety
    /// The CPU has AVX-512F and AVX512-BF16; `out` holds `rows` rows of `stride` values, the
    /// last one at least `columns` long; `a` holds MR rows of the panel's depth.
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn accumulate(&self, out: &mut [f32], stride: usize) {
        use std::arch::x86_64::*;
        let depth = self.b.len() / NR;
        assert!(self.a.len() >= (MR - 1) * self.a_stride + depth);
        assert!(self.rows <= MR && self.columns <= NR);
        assert!(out.len() >= (self.rows - 1) * stride + self.columns);
        let mask = |j: usize| -> __mmask16 {
            let left = self.columns.saturating_sub(16 * j).min(16);
            ((1u32 << left) - 1) as __mmask16
        };
        let mut acc = [[_mm512_setzero_ps(); 4]; MR];
        let vectors = self.columns.div_ceil(16);
        for (r, row) in acc.iter_mut().enumerate().take(self.rows) {
            for (j, v) in row.iter_mut().enumerate().take(vectors) {
                // SAFETY: the mask keeps the load inside the row's columns.
                *v = unsafe {
                    _mm512_maskz_loadu_ps(mask(j), out.as_ptr().add(r * stride + 16 * j))
                };
            }
        }
        let (a, b) = (self.a.as_ptr(), self.b.as_ptr());
        for q in 0..depth {
            // SAFETY: q < depth: inside the panel slice and every row of `a` (asserted).
            unsafe {
                let b = |j: usize| -> __m512bh {
                    std::mem::transmute(_mm512_loadu_si512(b.add(q * NR + 16 * j).cast()))
                };
                let bs = [b(0), b(1), b(2), b(3)];
                for (r, row) in acc.iter_mut().enumerate() {
                    let pair: __m512bh = std::mem::transmute(_mm512_set1_epi32(
                        *a.add(r * self.a_stride + q) as i32,
                    ));
                    for (v, b) in row.iter_mut().zip(bs) {
                        *v = _mm512_dpbf16_ps(*v, pair, b);
                    }
                }
            }
        }
        for (r, row) in acc.iter().enumerate().take(self.rows) {
            for (j, v) in row.iter().enumerate().take(vectors) {
                // SAFETY: as the load.
                unsafe {
                    _mm512_mask_storeu_ps(out.as_mut_ptr().add(r * stride + 16 * j), mask(j), *v)
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_the_nearest_even_bfloat16() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: to the even one, 1.
        assert_eq!(round_bf16(1.0 + 1.0 / 256.0), 1.0);
        // 1 + 3 2^-8 lies halfway between 1 + 2^-7 and 1 + 2^-6: to the even one, 1 + 2^-6.
        assert_eq!(round_bf16(1.0 + 3.0 / 256.0), 1.0 + 1.0 / 64.0);
        assert_eq!(round_bf16(-2.5), -2.5);
        assert!(round_bf16(f32::NAN).is_nan());
        assert_eq!(round_bf16(f32::INFINITY), f32::INFINITY);
        // Eight significant bits: a relative error of at most 2^-8.
        for i in 1..1000 {
            let x = i as f32 * 0.7133 - 300.0;
            assert!((round_bf16(x) - x).abs() <= x.abs() / 256.0, "{x}");
        }
    }

    /// The product of the rounded operands in f64, for `rows` rows `stride` apart.
    fn reference(x: &[f32], rows: usize, stride: usize, w: &[f32], k: usize, n: usize) -> Vec<f64> {
        let mut out = vec![0.0f64; rows * n];
        for r in 0..rows {
            for i in 0..k {
                let a = round_bf16(x[r * stride + i]) as f64;
                for c in 0..n {
                    out[r * n + c] += a * round_bf16(w[i * n + c]) as f64;
                }
            }
        }
        out
    }

    #[test]
    fn the_product_is_the_rounded_operands_summed_in_f32() {
        let mut rng = facetalk_tensor::SeededRng::new(7);
        // Odd depths, rows and columns off the block sizes, overlapping rows, one thread and two.
        for (rows, k, n, stride, parallelism) in [
            (1, 1, 1, 1, Parallelism::None),
            (7, 5, 70, 5, Parallelism::None),
            (13, 601, 129, 601, Parallelism::Rayon(2)),
            (50, 24, 64, 8, Parallelism::Rayon(2)),
        ] {
            let x: Vec<f32> = (0..(rows - 1) * stride + k)
                .map(|_| rng.normal() as f32)
                .collect();
            let w: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let start: Vec<f32> = (0..rows * n).map(|i| i as f32 * 0.01).collect();
            let want = reference(&x, rows, stride, &w, k, n);
            // The kernel where this CPU has it, the f32 gemm everywhere.
            let paths = [hardware_bf16(), false].map(|kernel| {
                let mut got = start.clone();
                Bf16Weight::packed_for(k, n, &w, kernel).accumulate(
                    &x,
                    rows,
                    stride,
                    &mut got,
                    parallelism,
                );
                (if kernel { "kernel" } else { "portable" }, got)
            });
            for (name, got) in &paths {
                for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                    let w = w + start[i] as f64;
                    // f32 sums of k terms of size ~1: a few ulp of sqrt(k).
                    let tol = 1e-6 * (k as f64).sqrt().max(1.0) * (1.0 + w.abs());
                    assert!(
                        (*g as f64 - w).abs() <= tol,
                        "{name} {rows}x{k}x{n} [{i}]: {g} vs {w}"
                    );
                }
            }
        }
    }
}
