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
        gemm::gemm(
            nq,
            nk,
            dh,
            scores.as_mut_ptr(),
            1,
            nk as isize,
            false,
            q.data.as_ptr(),
            1,
            q.stride as isize,
            k.data.as_ptr(),
            k.stride as isize,
            1,
            0.0,
            scale,
            false,
            false,
            false,
            gemm::Parallelism::None,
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
        gemm::gemm(
            nq,
            dv,
            nk,
            out.data.as_mut_ptr(),
            1,
            out.stride as isize,
            false,
            scores.as_ptr(),
            1,
            nk as isize,
            v.data.as_ptr(),
            1,
            v.stride as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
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
}
