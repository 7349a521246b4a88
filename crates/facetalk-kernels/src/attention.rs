//! Scaled dot-product attention for inference: softmax(q k^T / sqrt(d_head) + bias) v, with an
//! optional causal (look-ahead) mask.
//!
//! On the CPU (nothing recorded for autodiff) it runs on the host: per (batch, head) one gemm
//! for the scores, a vectorised row pass (bias, max, exp, sum, normalise; pairs a causal mask
//! blocks are never read and get weight 0), one gemm for the context. flex's fused kernel
//! handles every score with scalar code (option checks, libm `expf`): a third of a DDIM step on
//! the paper-size denoiser. Elsewhere, and on a tape, it is Burn's `module::attention`.

use burn::prelude::*;
use burn::tensor::ops::AttentionModuleOptions;
use rayon::prelude::*;

use crate::activation::{host_evaluable, host_values};
use crate::product::{Parallelism, View, product};
use crate::simd_math;

/// `q` [B, H, Nq, dh], `k` [B, H, Nk, dh], `v` [B, H, Nk, dv]; `bias` [1 or B, H, Nq, Nk] added
/// to the scaled scores; `causal` blocks key j for query i where j > i + Nk - Nq. -> [B, H, Nq, dv]
pub fn attention(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    bias: Option<Tensor<4>>,
    causal: bool,
) -> Tensor<4> {
    let host = host_evaluable(&q)
        && host_evaluable(&k)
        && host_evaluable(&v)
        && bias.as_ref().is_none_or(host_evaluable);
    if !host {
        let options = AttentionModuleOptions {
            is_causal: causal,
            ..Default::default()
        };
        return burn::tensor::module::attention(q, k, v, None, bias, options);
    }
    let [b, h, nq, dh] = q.dims();
    let [_, _, nk, dv] = v.dims();
    let device = q.device();
    let bias_batches = bias.as_ref().map_or(1, |t| t.dims()[0]);
    let bias = bias.map(host_values);
    let (q, k, v) = (host_values(q), host_values(k), host_values(v));
    let mut out = vec![0.0f32; b * h * nq * dv];
    out.par_chunks_mut(nq * dv).enumerate().for_each_init(
        || vec![0.0f32; nq * nk],
        |scores, (pair, out)| {
            let bias = bias.as_deref().map(|all| {
                // [1, H, ..] serves every sequence: its head's tile.
                let index = if bias_batches == 1 { pair % h } else { pair };
                &all[index * nq * nk..(index + 1) * nq * nk]
            });
            fn view(data: &[f32], pair: usize, rows: usize, cols: usize) -> Rows<'_> {
                Rows::packed(&data[pair * rows * cols..(pair + 1) * rows * cols], cols)
            }
            head_attention(
                view(&q, pair, nq, dh),
                view(&k, pair, nk, dh),
                view(&v, pair, nk, dv),
                bias,
                causal,
                scores,
                RowsMut::packed(out, dv),
            );
        },
    );
    Tensor::from_data(TensorData::new(out, [b, h, nq, dv]), &device)
}

/// A row-major matrix on the host whose rows lie `stride` values apart: one head's columns of
/// a fused projection are read in place.
#[derive(Debug, Clone, Copy)]
pub struct Rows<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    stride: usize,
}

impl<'a> Rows<'a> {
    /// Rows of `cols` values starting at `data[r * stride]`; `data` must hold the last row.
    pub fn new(data: &'a [f32], rows: usize, cols: usize, stride: usize) -> Self {
        assert!(cols <= stride && (rows == 0 || (rows - 1) * stride + cols <= data.len()));
        Self {
            data,
            rows,
            cols,
            stride,
        }
    }

    /// Rows stored back to back.
    pub fn packed(data: &'a [f32], cols: usize) -> Self {
        Self::new(data, data.len() / cols.max(1), cols, cols)
    }

    /// This matrix as an operand of a product.
    fn view(&self) -> View {
        View::rows(self.data.as_ptr(), self.stride)
    }

    /// Its transpose as an operand of a product (read in place).
    fn transposed(&self) -> View {
        View::transposed(self.data.as_ptr(), self.stride)
    }
}

/// The writable form of [`Rows`].
#[derive(Debug)]
pub struct RowsMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    stride: usize,
}

impl<'a> RowsMut<'a> {
    /// Rows of `cols` values starting at `data[r * stride]`; `data` must hold the last row.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize, stride: usize) -> Self {
        assert!(cols <= stride && (rows == 0 || (rows - 1) * stride + cols <= data.len()));
        Self {
            data,
            rows,
            cols,
            stride,
        }
    }

    /// Rows stored back to back.
    pub fn packed(data: &'a mut [f32], cols: usize) -> Self {
        let rows = data.len() / cols.max(1);
        Self::new(data, rows, cols, cols)
    }
}

/// One (sequence, head): q [Nq, dh], k [Nk, dh], v [Nk, dv], `bias` [Nq, Nk] row-major, and
/// `causal` blocking key j for query i where j > i + Nk - Nq -> `out` [Nq, dv]. `scores` is
/// scratch, resized as needed.
pub fn head_attention(
    q: Rows,
    k: Rows,
    v: Rows,
    bias: Option<&[f32]>,
    causal: bool,
    scores: &mut Vec<f32>,
    out: RowsMut,
) {
    let (nq, nk, dh, dv) = (q.rows, k.rows, q.cols, v.cols);
    assert!(k.cols == dh && v.rows == nk && out.rows == nq && out.cols == dv);
    assert!(bias.is_none_or(|b| b.len() >= nq * nk));
    scores.resize(nq * nk, 0.0);
    let scale = 1.0 / (dh as f32).sqrt();
    // SAFETY: `Rows::new` checked that every row of each view lies inside its slice, and
    // `scores` holds nq x nk values.
    unsafe {
        // scores = scale * q k^T
        product(
            (nq, nk, dh),
            scores.as_mut_ptr(),
            nk,
            false,
            q.view(),
            k.transposed(),
            scale,
            Parallelism::None,
        );
    }
    for (i, row) in scores.chunks_exact_mut(nk).enumerate() {
        let seen = if causal {
            (i + 1 + nk).saturating_sub(nq).min(nk)
        } else {
            nk
        };
        let bias_row = bias.map_or(&[][..], |b| &b[i * nk..i * nk + seen]);
        simd_math::softmax_with_bias(&mut row[..seen], bias_row);
        row[seen..].fill(0.0);
    }
    // SAFETY: as above.
    unsafe {
        // out = p v
        product(
            (nq, dv, nk),
            out.data.as_mut_ptr(),
            out.stride,
            false,
            View::rows(scores.as_ptr(), nk),
            v.view(),
            1.0,
            Parallelism::None,
        );
    }
}

/// The backward pass of [`head_attention`] for one (sequence, head), given its inputs, the
/// attention weights `p` [Nq, Nk] it left in `scores` (0 where the mask blocks) and the
/// output's gradient `d_out` [Nq, dv]: writes dq, dk and dv into the columns `columns` of
/// `d_fused` (a fused projection's gradient rows; the bias is a constant).
/// With S the scaled scores: dV = P^T dO, dP = dO V^T, dS = P (dP - rowsum(dP P)),
/// dQ = scale dS K, dK = scale dS^T Q. `scratch` is resized as needed.
#[allow(clippy::too_many_arguments)]
pub fn head_attention_backward(
    q: Rows,
    k: Rows,
    v: Rows,
    p: &[f32],
    d_out: Rows,
    scratch: &mut Vec<f32>,
    d_fused: RowsMut,
    columns: [usize; 3],
) {
    let (nq, nk, dh, dvw) = (q.rows, k.rows, q.cols, v.cols);
    assert!(k.cols == dh && v.rows == nk && p.len() == nq * nk);
    assert!(d_out.rows == nq && d_out.cols == dvw && nq == nk && d_fused.rows == nq);
    let [cq, ck, cv] = columns;
    assert!(cq + dh <= d_fused.cols && ck + dh <= d_fused.cols && cv + dvw <= d_fused.cols);
    let (fused, fused_rs) = (d_fused.data.as_mut_ptr(), d_fused.stride);
    let scale = 1.0 / (dh as f32).sqrt();
    scratch.resize(nq * nk, 0.0);
    let ds = scratch.as_mut_slice();
    // SAFETY (all four products): each view lies inside its slice (`Rows::new` and the asserts
    // above), each gradient in its columns of `d_fused`.
    unsafe {
        // dV [nk, dv] = P^T [nk, nq] dO [nq, dv]
        product(
            (nk, dvw, nq),
            fused.add(cv),
            fused_rs,
            false,
            View::transposed(p.as_ptr(), nk),
            d_out.view(),
            1.0,
            Parallelism::None,
        );
        // dP [nq, nk] = dO [nq, dv] V^T [dv, nk]
        product(
            (nq, nk, dvw),
            ds.as_mut_ptr(),
            nk,
            false,
            d_out.view(),
            v.transposed(),
            1.0,
            Parallelism::None,
        );
    }
    // dS = P (dP - sum_j P dP), row by row (0 where P is).
    for (row, p_row) in ds.chunks_exact_mut(nk).zip(p.chunks_exact(nk)) {
        let dot: f32 = row.iter().zip(p_row).map(|(a, b)| a * b).sum();
        for (d, &w) in row.iter_mut().zip(p_row) {
            *d = w * (*d - dot);
        }
    }
    unsafe {
        // dQ [nq, dh] = scale dS [nq, nk] K [nk, dh]
        product(
            (nq, dh, nk),
            fused.add(cq),
            fused_rs,
            false,
            View::rows(ds.as_ptr(), nk),
            k.view(),
            scale,
            Parallelism::None,
        );
        // dK [nk, dh] = scale dS^T [nk, nq] Q [nq, dh]
        product(
            (nk, dh, nq),
            fused.add(ck),
            fused_rs,
            false,
            View::transposed(ds.as_ptr(), nk),
            q.view(),
            scale,
            Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use burn::tensor::activation::softmax;

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec().unwrap()
    }

    /// The host kernel against the formula in Burn ops: causal or not, with a per-head or a
    /// per-sequence bias or none, more keys than queries (a causal offset), odd sizes.
    #[test]
    fn host_attention_equals_the_formula() {
        let device = Device::flex();
        device.seed(11);
        for (causal, bias_batches, nq, nk) in [
            (false, 0, 13, 13),
            (true, 1, 37, 37),
            (true, 3, 9, 21),
            (false, 3, 17, 5),
        ] {
            let (b, h, dh, dv) = (3, 2, 8, 5);
            let random =
                |shape: [usize; 4]| Tensor::<4>::random(shape, Distribution::Default, &device);
            let (q, k, v) = (
                random([b, h, nq, dh]),
                random([b, h, nk, dh]),
                random([b, h, nk, dv]),
            );
            let bias = (bias_batches > 0).then(|| random([bias_batches, h, nq, nk]));
            let mut scores = q.clone().matmul(k.clone().swap_dims(2, 3)) / (dh as f64).sqrt();
            if let Some(bias) = &bias {
                scores = scores + bias.clone();
            }
            if causal {
                let blocked: Vec<bool> = (0..nq * nk)
                    .map(|p| (p % nk) as isize > (p / nk) as isize + nk as isize - nq as isize)
                    .collect();
                let mask =
                    Tensor::<2, Bool>::from_data(TensorData::new(blocked, [nq, nk]), &device);
                scores = scores.mask_fill(
                    mask.unsqueeze::<4>().expand([b, h, nq, nk]),
                    f32::NEG_INFINITY,
                );
            }
            let expected = values(softmax(scores, 3).matmul(v.clone()));
            let ours = values(attention(q, k, v, bias, causal));
            let max = expected
                .iter()
                .zip(&ours)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(
                max < 1e-6,
                "causal {causal}, bias {bias_batches}: max difference {max}"
            );
        }
    }

    /// The host backward pass against Burn's autodiff of the formula, causal with a bias,
    /// the views strided as in a fused projection.
    #[test]
    fn host_attention_backward_equals_autodiff() {
        let device = Device::flex().autodiff();
        device.seed(12);
        let (n, dh, stride) = (13, 6, 20);
        let random = |shape: [usize; 2]| {
            Tensor::<2>::random(shape, Distribution::Default, &device).require_grad()
        };
        let (q, k, v, target) = (
            random([n, dh]),
            random([n, dh]),
            random([n, dh]),
            random([n, dh]),
        );
        let bias = Tensor::<2>::random([n, n], Distribution::Default, &device);
        let blocked: Vec<bool> = (0..n * n).map(|p| p % n > p / n).collect();
        let mask = Tensor::<2, Bool>::from_data(TensorData::new(blocked, [n, n]), &device);
        let scores = (q.clone().matmul(k.clone().transpose()) / (dh as f64).sqrt() + bias.clone())
            .mask_fill(mask, f32::NEG_INFINITY);
        let out = softmax(scores, 1).matmul(v.clone());
        let grads = (out * target.clone()).sum().backward();
        let host = |t: &Tensor<2>| t.clone().into_data().try_to_vec::<f32>().unwrap();
        // q, k, v side by side in rows of `stride` values, as the fused projection holds them.
        let mut joint = vec![0.0f32; n * stride];
        for (offset, t) in [(0, &q), (dh, &k), (2 * dh, &v)] {
            for (r, row) in host(t).chunks_exact(dh).enumerate() {
                joint[r * stride + offset..r * stride + offset + dh].copy_from_slice(row);
            }
        }
        let columns = |offset: usize| Rows::new(&joint[offset..], n, dh, stride);
        let (mut scores, mut out) = (Vec::new(), vec![0.0; n * dh]);
        head_attention(
            columns(0),
            columns(dh),
            columns(2 * dh),
            Some(&host(&bias)),
            true,
            &mut scores,
            RowsMut::packed(&mut out, dh),
        );
        let mut d_joint = vec![0.0f32; n * stride];
        let target = host(&target);
        head_attention_backward(
            columns(0),
            columns(dh),
            columns(2 * dh),
            &scores,
            Rows::packed(&target, dh),
            &mut Vec::new(),
            RowsMut::new(&mut d_joint, n, stride, stride),
            [0, dh, 2 * dh],
        );
        for (offset, t, what) in [(0, &q, "dq"), (dh, &k, "dk"), (2 * dh, &v, "dv")] {
            let expected = host(&t.grad(&grads).unwrap());
            let max = (0..n * dh)
                .map(|i| (d_joint[i / dh * stride + offset + i % dh] - expected[i]).abs())
                .fold(0.0f32, f32::max);
            assert!(max < 1e-5, "{what}: max difference {max}");
        }
    }
}
