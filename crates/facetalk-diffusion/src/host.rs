//! The denoiser's forward pass on host slices, for sampling on the CPU.
//!
//! The same network as [`Denoiser::denoise`] (model.rs; the block diagram is there), evaluated
//! without Burn ops: each linear layer is one gemm onto its bias with weights copied out once
//! (query, key and value side by side as one product), each head's attention reads its columns
//! of that product in place, FiLM and the residual are one pass, and every thread takes whole
//! sequences (a guided step has at least two: the conditional and the null pass), so a step
//! allocates nothing per op and hands nothing between threads. Through Burn ops the paper-size
//! denoiser spent more time around its matrix products than in them (docs/benchmarks.md).
//! Tests hold it equal to the Burn path to float rounding.

use facetalk_core::attention::{Rows, RowsMut, head_attention};
use facetalk_core::host::{HostLayerNorm, HostLinear, Parallelism};
use facetalk_core::simd_math;
use rayon::prelude::*;

use crate::DiffusionError;
use crate::model::{AudioContext, Denoiser, LAYER_NORM_EPSILON, timestep_embedding_values};

/// One decoder block's parameters on the host.
#[derive(Debug)]
struct HostBlock {
    norm_self: HostLayerNorm,
    /// [W_q | W_k | W_v]: d -> 3d.
    query_key_value: HostLinear,
    attention_output: HostLinear,
    film_self: HostLinear,
    film_cross: HostLinear,
    norm_ff: HostLayerNorm,
    ff_inner: HostLinear,
    ff_outer: HostLinear,
    film_ff: HostLinear,
}

/// A [`Denoiser`]'s parameters on the host, for [`HostDenoiser::denoise`].
#[derive(Debug)]
pub struct HostDenoiser {
    expression_in: HostLinear,
    time_mlp_1: HostLinear,
    time_mlp_2: HostLinear,
    blocks: Vec<HostBlock>,
    expression_out: HostLinear,
    d_model: usize,
    n_heads: usize,
}

/// An [`AudioContext`] on the host: per block [B, N, d], the self-attention bias [H, N, N].
#[derive(Debug, Clone)]
pub struct HostContext {
    per_block: Vec<Vec<f32>>,
    self_attention_bias: Vec<f32>,
    batch: usize,
    frames: usize,
}

/// Buffers of one group of sequences, reused across blocks.
struct Scratch {
    h: Vec<f32>,
    y: Vec<f32>,
    query_key_value: Vec<f32>,
    context: Vec<f32>,
    ff: Vec<f32>,
    scores: Vec<f32>,
}

impl HostContext {
    /// Sequences in the batch.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

impl HostDenoiser {
    /// A copy of `model`'s parameters (on any device).
    pub fn new(model: &Denoiser) -> Self {
        let linear = HostLinear::from_linear;
        let norm = |n| HostLayerNorm::from_layer_norm(n, LAYER_NORM_EPSILON);
        let blocks = model
            .blocks
            .iter()
            .map(|b| {
                let attention = &b.self_attention;
                HostBlock {
                    norm_self: norm(&b.norm_self),
                    query_key_value: HostLinear::side_by_side(&[
                        linear(&attention.query),
                        linear(&attention.key),
                        linear(&attention.value),
                    ]),
                    attention_output: linear(&attention.output),
                    film_self: linear(&b.film_self.linear),
                    film_cross: linear(&b.film_cross.linear),
                    norm_ff: norm(&b.norm_ff),
                    ff_inner: linear(&b.feed_forward.inner),
                    ff_outer: linear(&b.feed_forward.outer),
                    film_ff: linear(&b.film_ff.linear),
                }
            })
            .collect();
        Self {
            expression_in: linear(&model.expression_in),
            time_mlp_1: linear(&model.time_mlp_1),
            time_mlp_2: linear(&model.time_mlp_2),
            blocks,
            expression_out: linear(&model.expression_out),
            d_model: model.d_model,
            n_heads: model.n_heads,
        }
    }

    /// The host copy of an audio context.
    pub fn context(&self, context: &AudioContext) -> HostContext {
        let values =
            |t: &burn::prelude::Tensor<3>| facetalk_core::HostTensor::from_tensor(t.clone()).data;
        HostContext {
            per_block: context.per_block.iter().map(values).collect(),
            self_attention_bias: values(&context.self_attention_bias),
            batch: context.batch,
            frames: context.frames,
        }
    }

    /// x0_hat [B, N, d_exp] from x_t [B, N, d_exp] (row-major) at timesteps `t`, one per
    /// sequence: [`Denoiser::denoise`] on the host.
    pub fn denoise(
        &self,
        x_t: &[f32],
        t: &[usize],
        context: &HostContext,
    ) -> Result<Vec<f32>, DiffusionError> {
        let (batch, frames) = (context.batch, context.frames);
        let width = self.expression_in.inputs();
        if t.len() != batch || x_t.len() != batch * frames * width {
            return Err(DiffusionError::Shape(format!(
                "{} expression values at {} timesteps against audio [{batch}, {frames}, _]: \
                 expected [{batch}, {frames}, {width}]",
                x_t.len(),
                t.len()
            )));
        }
        let threads = rayon::current_num_threads().max(1);
        // Whole sequences per thread; fewer sequences than threads share each product instead.
        let (groups, parallelism) = if batch >= threads {
            (threads, Parallelism::None)
        } else {
            (1, Parallelism::Rayon(threads))
        };
        let per_group = batch.div_ceil(groups).max(1);
        let mut out = vec![0.0f32; x_t.len()];
        let sequence = frames * width;
        out.par_chunks_mut(per_group * sequence)
            .zip(x_t.par_chunks(per_group * sequence))
            .enumerate()
            .for_each(|(g, (out, x))| {
                let first = g * per_group;
                let count = x.len() / sequence;
                self.denoise_group(
                    x,
                    &t[first..first + count],
                    first,
                    context,
                    parallelism,
                    out,
                );
            });
        Ok(out)
    }

    /// Sequences `first..first + t.len()` of the batch, `x` and `out` theirs alone.
    fn denoise_group(
        &self,
        x: &[f32],
        t: &[usize],
        first: usize,
        context: &HostContext,
        parallelism: Parallelism,
        out: &mut [f32],
    ) {
        let (d, n, count) = (self.d_model, context.frames, t.len());
        let rows = count * n;
        let ff_width = self.blocks.first().map_or(0, |b| b.ff_inner.outputs());
        let mut s = Scratch {
            h: vec![0.0; rows * d],
            y: vec![0.0; rows * d],
            query_key_value: vec![0.0; rows * 3 * d],
            context: vec![0.0; rows * d],
            ff: vec![0.0; rows * ff_width],
            scores: Vec::new(),
        };
        self.expression_in.forward(x, &mut s.h, parallelism);
        // temb = Linear(SiLU(Linear(PE(t)))); each FiLM reads Mish(temb).
        let mut temb = self
            .time_mlp_1
            .forward_vec(&timestep_embedding_values(t, d), Parallelism::None);
        temb.iter_mut().for_each(|v| *v = silu(*v));
        let mut temb = self.time_mlp_2.forward_vec(&temb, Parallelism::None);
        temb.iter_mut().for_each(|v| *v = mish(*v));
        let cross_range = first * n * d..(first + count) * n * d;
        for (block, cross) in self.blocks.iter().zip(&context.per_block) {
            let film = |f: &HostLinear| f.forward_vec(&temb, Parallelism::None);
            let (film_self, film_cross, film_ff) = (
                film(&block.film_self),
                film(&block.film_cross),
                film(&block.film_ff),
            );

            block.norm_self.forward(&s.h, &mut s.y);
            block
                .query_key_value
                .forward(&s.y, &mut s.query_key_value, parallelism);
            self.self_attention(&mut s, count, n, &context.self_attention_bias);
            block
                .attention_output
                .forward(&s.context, &mut s.y, parallelism);
            film_residual(&mut s.h, &s.y, &film_self, n, d);
            film_residual(&mut s.h, &cross[cross_range.clone()], &film_cross, n, d);

            block.norm_ff.forward(&s.h, &mut s.y);
            block.ff_inner.forward(&s.y, &mut s.ff, parallelism);
            simd_math::gelu(&mut s.ff);
            block.ff_outer.forward(&s.ff, &mut s.y, parallelism);
            film_residual(&mut s.h, &s.y, &film_ff, n, d);
        }
        self.expression_out.forward(&s.h, out, parallelism);
    }

    /// `s.context` [count, N, d] from the fused projection `s.query_key_value` [count, N, 3d]:
    /// per sequence and head, causal attention with the head's bias [N, N].
    fn self_attention(&self, s: &mut Scratch, count: usize, n: usize, bias: &[f32]) {
        let (d, heads) = (self.d_model, self.n_heads);
        let dh = d / heads;
        for seq in 0..count {
            let qkv = &s.query_key_value[seq * n * 3 * d..(seq + 1) * n * 3 * d];
            let context = &mut s.context[seq * n * d..(seq + 1) * n * d];
            for head in 0..heads {
                let columns = |offset: usize| Rows::new(&qkv[offset + head * dh..], n, dh, 3 * d);
                head_attention(
                    columns(0),
                    columns(d),
                    columns(2 * d),
                    Some(&bias[head * n * n..(head + 1) * n * n]),
                    true,
                    &mut s.scores,
                    RowsMut::new(&mut context[head * dh..], n, dh, d),
                );
            }
        }
    }
}

/// h += (1 + gamma) y + beta per sequence of `n` rows of width `d`, [gamma | beta] the sequence's row of
/// `film` (in Burn's order of operations: h + (y * (gamma + 1) + beta)).
fn film_residual(h: &mut [f32], y: &[f32], film: &[f32], n: usize, d: usize) {
    let sequences = h.len() / (n * d);
    for seq in 0..sequences {
        let (gamma, beta) = film[seq * 2 * d..(seq + 1) * 2 * d].split_at(d);
        let range = seq * n * d..(seq + 1) * n * d;
        for (h, y) in h[range.clone()]
            .chunks_exact_mut(d)
            .zip(y[range].chunks_exact(d))
        {
            for j in 0..d {
                h[j] += y[j] * (gamma[j] + 1.0) + beta[j];
            }
        }
    }
}

/// x sigmoid(x).
fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

/// x tanh(softplus(x)).
fn mish(x: f32) -> f32 {
    x * x.exp().ln_1p().tanh()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DenoiserConfig;
    use burn::prelude::*;
    use facetalk_core::{HostTensor, SeededRng, assign_params, named_params};

    /// A small denoiser with every parameter random (LayerNorm and null condition included).
    fn denoiser() -> Denoiser {
        let config = DenoiserConfig {
            expression_dim: 7,
            audio_dim: 5,
            d_model: 16,
            n_layers: 2,
            n_heads: 4,
            d_ff: 24,
            dropout: 0.0,
            alibi_period: 2,
        };
        let mut rng = SeededRng::new(9);
        let values = named_params(&config.init(&Device::flex()))
            .into_iter()
            .map(|(name, t)| {
                let data = rng.normal_vec(t.data.len(), 0.4);
                (name, HostTensor::new(t.shape, data))
            })
            .collect();
        assign_params(config.init(&Device::flex()), &values).unwrap()
    }

    #[test]
    fn host_denoiser_equals_the_burn_network() {
        let device = Device::flex();
        let model = denoiser();
        let host = HostDenoiser::new(&model);
        let (batch, frames) = (3, 11);
        let mut rng = SeededRng::new(2);
        let audio = rng.normal_vec(batch * frames * 5, 1.0);
        let audio = Tensor::<3>::from_data(TensorData::new(audio, [batch, frames, 5]), &device);
        let context = model.audio_context(audio, &[true, false, true]);
        let x_t = rng.normal_vec(batch * frames * 7, 1.0);
        let t = [0, 500, 999];
        let input =
            Tensor::<3>::from_data(TensorData::new(x_t.clone(), [batch, frames, 7]), &device);
        let expected = HostTensor::from_tensor(model.denoise(input, &t, &context).unwrap()).data;
        let host_context = host.context(&context);
        // One thread (sequences in one group), two (groups of two and one), four (each
        // product shared by the threads).
        for threads in [1, 2, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let ours = pool.install(|| host.denoise(&x_t, &t, &host_context).unwrap());
            let max = ours
                .iter()
                .zip(&expected)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(
                max < 1e-5 * scale.max(1.0),
                "{threads} threads: {max} (values up to {scale})"
            );
        }
        let wrong = host.denoise(&x_t[1..], &t, &host_context);
        assert!(matches!(wrong, Err(DiffusionError::Shape(_))));
    }
}
