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
    let dims = HeadDims {
        queries: nq,
        keys: nk,
        head_dim: dh,
        value_dim: dv,
        causal,
    };
    out.par_chunks_mut(nq * dv).enumerate().for_each_init(
        || vec![0.0f32; nq * nk],
        |scores, (pair, out)| {
            let bias = bias.as_deref().map(|all| {
                // [1, H, ..] serves every sequence: its head's tile.
                let index = if bias_batches == 1 { pair % h } else { pair };
                &all[index * nq * nk..(index + 1) * nq * nk]
            });
            head_attention(
                &q[pair * nq * dh..(pair + 1) * nq * dh],
                &k[pair * nk * dh..(pair + 1) * nk * dh],
                &v[pair * nk * dv..(pair + 1) * nk * dv],
                bias,
                &dims,
                scores,
                out,
            );
        },
    );
    Tensor::from_data(TensorData::new(out, [b, h, nq, dv]), &device)
}

/// The sizes of one (sequence, head) problem.
struct HeadDims {
    queries: usize,
    keys: usize,
    head_dim: usize,
    value_dim: usize,
    causal: bool,
}

/// One (batch, head): row-major q [Nq, dh], k [Nk, dh], v [Nk, dv], bias [Nq, Nk] -> out [Nq, dv].
fn head_attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    bias: Option<&[f32]>,
    s: &HeadDims,
    scores: &mut [f32],
    out: &mut [f32],
) {
    let (nq, nk, dh, dv) = (s.queries, s.keys, s.head_dim, s.value_dim);
    let scale = 1.0 / (dh as f32).sqrt();
    // SAFETY: every pointer covers the rows and strides given (slices of these exact sizes).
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
            q.as_ptr(),
            1,
            dh as isize,
            k.as_ptr(),
            dh as isize,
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
        let seen = if s.causal {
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
            out.as_mut_ptr(),
            1,
            dv as isize,
            false,
            scores.as_ptr(),
            1,
            nk as isize,
            v.as_ptr(),
            1,
            dv as isize,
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
