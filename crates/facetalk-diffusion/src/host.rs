//! The denoiser's forward pass on host slices, for sampling and training on the CPU, and its
//! backward pass for training ([`training`]).
//!
//! The same network as [`Denoiser::denoise`] (model.rs; the block diagram is there), evaluated
//! without Burn ops: each linear layer is one gemm onto its bias with weights copied out once
//! (query, key and value side by side as one product), each head's attention reads its columns
//! of that product in place, FiLM and the residual are one pass, and every thread takes whole
//! sequences (a guided step has at least two: the conditional and the null pass), so a step
//! allocates nothing per op and hands nothing between threads. Through Burn ops the paper-size
//! denoiser spent more time around its matrix products than in them (docs/benchmarks.md).
//! Tests hold it equal to the Burn path to float rounding.

use std::collections::BTreeMap;

use facetalk_kernels::Precision;
use facetalk_kernels::attention::{Rows, RowsMut, head_attention};
use facetalk_kernels::host::{HostLayerNorm, HostLinear, Parallelism};
use facetalk_kernels::simd_math;
use facetalk_tensor::HostTensor;
use rayon::prelude::*;

use crate::DiffusionError;
use crate::config::DenoiserConfig;
use crate::model::{
    AudioContext, CrossContext, Denoiser, LAYER_NORM_EPSILON, timestep_embedding_values,
};

mod training;

pub use training::TrainingBatch;

/// One decoder block's parameters on the host.
#[derive(Debug, Clone)]
struct HostBlock {
    norm_self: HostLayerNorm,
    /// [W_q | W_k | W_v]: d -> 3d.
    query_key_value: HostLinear,
    attention_output: HostLinear,
    film_self: HostLinear,
    /// The aligned cross-attention's value and output projections (model.rs).
    cross_value: HostLinear,
    cross_output: HostLinear,
    film_cross: HostLinear,
    norm_ff: HostLayerNorm,
    ff_inner: HostLinear,
    ff_outer: HostLinear,
    film_ff: HostLinear,
}

/// A [`Denoiser`]'s parameters on the host, for [`HostDenoiser::denoise`] and
/// [`HostDenoiser::loss_and_gradients`]; a gradient has the same shape.
#[derive(Debug, Clone)]
pub struct HostDenoiser {
    expression_in: HostLinear,
    audio_in: HostLinear,
    /// The null condition Phi [d].
    null_audio: Vec<f32>,
    time_mlp_1: HostLinear,
    time_mlp_2: HostLinear,
    blocks: Vec<HostBlock>,
    expression_out: HostLinear,
    d_model: usize,
    n_heads: usize,
    alibi_period: usize,
}

/// An [`AudioContext`] on the host: per block [B, N, d], the self-attention bias [H, N, N].
#[derive(Debug, Clone)]
pub struct HostContext {
    per_block: Vec<Vec<f32>>,
    self_attention_bias: Vec<f32>,
    batch: usize,
    frames: usize,
}

/// What a block's forward pass computes, by stage. Sampling reuses one for every block and
/// keeps only what the next op reads; training keeps one per block for the backward pass.
#[derive(Debug, Default)]
struct BlockTape {
    y_self: Vec<f32>,
    query_key_value: Vec<f32>,
    /// Training: each (sequence, head)'s attention weights [N, N].
    probabilities: Vec<f32>,
    context: Vec<f32>,
    /// Dropout(W_o context + b_o).
    attention: Vec<f32>,
    /// Training: Dropout(cross-attention output).
    cross: Vec<f32>,
    /// Training: h after the two attention residuals, the input of LN_ff.
    h_mid: Vec<f32>,
    y_ff: Vec<f32>,
    /// Dropout(GELU(inner)).
    ff: Vec<f32>,
    /// Training: GELU' at the inner layer's output.
    slope: Vec<f32>,
    /// Dropout(outer).
    ff_out: Vec<f32>,
}

/// One block's dropout masks for a group of sequences (0 or 1 / (1 - p) per element, Burn's
/// order of draws); empty slices where dropout is off.
#[derive(Debug, Clone, Copy, Default)]
struct BlockMasks<'a> {
    attention: &'a [f32],
    cross: &'a [f32],
    ff: &'a [f32],
    ff_out: &'a [f32],
}

impl BlockTape {
    /// Buffers for `count` sequences of `frames` frames (`training`: what the backward pass
    /// reads too).
    fn new(denoiser: &HostDenoiser, count: usize, frames: usize, training: bool) -> Self {
        let (d, rows) = (denoiser.d_model, count * frames);
        let ff = rows * denoiser.ff_width();
        let kept = |len: usize| vec![0.0; if training { len } else { 0 }];
        Self {
            y_self: vec![0.0; rows * d],
            query_key_value: vec![0.0; rows * 3 * d],
            probabilities: kept(count * denoiser.n_heads * frames * frames),
            context: vec![0.0; rows * d],
            attention: vec![0.0; rows * d],
            cross: kept(rows * d),
            h_mid: kept(rows * d),
            y_ff: vec![0.0; rows * d],
            ff: vec![0.0; ff],
            slope: kept(ff),
            ff_out: vec![0.0; rows * d],
        }
    }
}

impl HostContext {
    /// Sequences in the batch.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

impl HostDenoiser {
    /// A copy of `model`'s parameters (on any device); None for a model without the alignment
    /// mask, whose full cross-attention the host passes do not implement.
    pub fn new(model: &Denoiser) -> Option<Self> {
        model.is_aligned().then(|| {
            Self::build(
                &facetalk_optim::named_params(model),
                model.blocks.len(),
                model.n_heads,
                model.alibi_period,
            )
            .expect("a model's own parameters")
        })
    }

    /// The denoiser of `config` with the parameters `params` (by their path in [`Denoiser`],
    /// as training and checkpoints keep them).
    pub fn from_params(
        params: &BTreeMap<String, HostTensor>,
        config: &DenoiserConfig,
    ) -> Result<Self, DiffusionError> {
        if !config.alignment_mask {
            return Err(DiffusionError::Config(
                "the host passes implement the aligned cross-attention only \
                 (model.alignment_mask = false runs on Burn ops)"
                    .into(),
            ));
        }
        Self::build(
            params,
            config.n_layers,
            config.n_heads,
            config.alibi_period.max(1),
        )
    }

    fn build(
        params: &BTreeMap<String, HostTensor>,
        n_layers: usize,
        n_heads: usize,
        alibi_period: usize,
    ) -> Result<Self, DiffusionError> {
        let tensor = |name: &str, dims: usize| {
            params
                .get(name)
                .filter(|t| t.shape.len() == dims)
                .ok_or_else(|| {
                    DiffusionError::Shape(format!("no {dims}-d parameter {name} in the denoiser"))
                })
        };
        let linear = |prefix: &str| -> Result<HostLinear, DiffusionError> {
            let weight = tensor(&format!("{prefix}.weight"), 2)?;
            let bias = tensor(&format!("{prefix}.bias"), 1)?;
            let (inputs, outputs) = (weight.shape[0], weight.shape[1]);
            if bias.shape[0] != outputs {
                return Err(DiffusionError::Shape(format!(
                    "{prefix}.bias: {} values for a weight [{inputs}, {outputs}]",
                    bias.shape[0]
                )));
            }
            Ok(HostLinear::new(
                inputs,
                outputs,
                weight.data.clone(),
                Some(bias.data.clone()),
            ))
        };
        let norm = |prefix: &str| -> Result<HostLayerNorm, DiffusionError> {
            let gamma = tensor(&format!("{prefix}.gamma"), 1)?;
            let beta = tensor(&format!("{prefix}.beta"), 1)?;
            Ok(HostLayerNorm::new(
                gamma.data.clone(),
                beta.data.clone(),
                LAYER_NORM_EPSILON as f32,
            ))
        };
        let blocks = (0..n_layers)
            .map(|i| {
                let name = |part: &str| format!("blocks.{i}.{part}");
                let attention = |part: &str| linear(&name(&format!("self_attention.{part}")));
                Ok(HostBlock {
                    norm_self: norm(&name("norm_self"))?,
                    query_key_value: HostLinear::side_by_side(&[
                        attention("query")?,
                        attention("key")?,
                        attention("value")?,
                    ]),
                    attention_output: attention("output")?,
                    film_self: linear(&name("film_self.linear"))?,
                    cross_value: linear(&name("cross_attention.value"))?,
                    cross_output: linear(&name("cross_attention.output"))?,
                    film_cross: linear(&name("film_cross.linear"))?,
                    norm_ff: norm(&name("norm_ff"))?,
                    ff_inner: linear(&name("feed_forward.inner"))?,
                    ff_outer: linear(&name("feed_forward.outer"))?,
                    film_ff: linear(&name("film_ff.linear"))?,
                })
            })
            .collect::<Result<Vec<_>, DiffusionError>>()?;
        let expression_in = linear("expression_in")?;
        let d_model = expression_in.outputs();
        let null_audio = tensor("null_audio", 3)?.data.clone();
        if null_audio.len() != d_model || !d_model.is_multiple_of(n_heads.max(1)) {
            return Err(DiffusionError::Shape(format!(
                "null_audio has {} values and the model width is {d_model} for {n_heads} heads",
                null_audio.len()
            )));
        }
        Ok(Self {
            expression_in,
            audio_in: linear("audio_in")?,
            null_audio,
            time_mlp_1: linear("time_mlp_1")?,
            time_mlp_2: linear("time_mlp_2")?,
            blocks,
            expression_out: linear("expression_out")?,
            d_model,
            n_heads,
            alibi_period,
        })
    }

    /// Runs every linear layer's forward products in `precision` (sampling; the backward
    /// passes of training stay f32).
    pub fn set_precision(&mut self, precision: Precision) {
        for linear in self.layers_mut().0 {
            linear.set_precision(precision);
        }
    }

    /// The parameters by their path in [`Denoiser`] and Burn's shapes (a gradient's: what
    /// Adam reads).
    pub fn to_params(&self) -> BTreeMap<String, HostTensor> {
        let mut out = BTreeMap::new();
        let mut linear = |prefix: String, l: &HostLinear| {
            let shape = vec![l.inputs(), l.outputs()];
            out.insert(
                format!("{prefix}.weight"),
                HostTensor::new(shape, l.weight().to_vec()),
            );
            out.insert(
                format!("{prefix}.bias"),
                HostTensor::new(vec![l.outputs()], l.bias().to_vec()),
            );
        };
        let d = self.d_model;
        linear("expression_in".into(), &self.expression_in);
        linear("audio_in".into(), &self.audio_in);
        linear("time_mlp_1".into(), &self.time_mlp_1);
        linear("time_mlp_2".into(), &self.time_mlp_2);
        linear("expression_out".into(), &self.expression_out);
        let mut norms = Vec::new();
        for (i, b) in self.blocks.iter().enumerate() {
            let name = |part: &str| format!("blocks.{i}.{part}");
            let parts = b.query_key_value.split_side_by_side(&[d, d, d]);
            for (part, l) in ["query", "key", "value"].iter().zip(&parts) {
                linear(name(&format!("self_attention.{part}")), l);
            }
            linear(name("self_attention.output"), &b.attention_output);
            linear(name("film_self.linear"), &b.film_self);
            linear(name("cross_attention.value"), &b.cross_value);
            linear(name("cross_attention.output"), &b.cross_output);
            linear(name("film_cross.linear"), &b.film_cross);
            linear(name("feed_forward.inner"), &b.ff_inner);
            linear(name("feed_forward.outer"), &b.ff_outer);
            linear(name("film_ff.linear"), &b.film_ff);
            norms.push((name("norm_self"), &b.norm_self));
            norms.push((name("norm_ff"), &b.norm_ff));
        }
        for (prefix, n) in norms {
            let vector = |v: &[f32]| HostTensor::new(vec![v.len()], v.to_vec());
            out.insert(format!("{prefix}.gamma"), vector(n.gamma()));
            out.insert(format!("{prefix}.beta"), vector(n.beta()));
        }
        out.insert(
            "null_audio".into(),
            HostTensor::new(vec![1, 1, d], self.null_audio.clone()),
        );
        out
    }

    /// The feed-forward layers' inner width.
    fn ff_width(&self) -> usize {
        self.blocks.first().map_or(0, |b| b.ff_inner.outputs())
    }

    /// Values per row of a block's four dropout masks, in [`BlockMasks`]' (and Burn's draw)
    /// order: attention, cross, ff, ff_out.
    fn mask_widths(&self) -> [usize; 4] {
        let d = self.d_model;
        [d, d, self.ff_width(), d]
    }

    /// Every layer, in a fixed order, and the null condition.
    fn layers_mut(&mut self) -> (Vec<&mut HostLinear>, Vec<&mut HostLayerNorm>, &mut [f32]) {
        let mut linears = vec![
            &mut self.expression_in,
            &mut self.audio_in,
            &mut self.time_mlp_1,
            &mut self.time_mlp_2,
            &mut self.expression_out,
        ];
        let mut norms = Vec::new();
        for b in &mut self.blocks {
            linears.extend([
                &mut b.query_key_value,
                &mut b.attention_output,
                &mut b.film_self,
                &mut b.cross_value,
                &mut b.cross_output,
                &mut b.film_cross,
                &mut b.ff_inner,
                &mut b.ff_outer,
                &mut b.film_ff,
            ]);
            norms.extend([&mut b.norm_self, &mut b.norm_ff]);
        }
        (linears, norms, &mut self.null_audio)
    }

    /// This shape with every value 0: the accumulator of a gradient.
    fn zeros_like(&self) -> Self {
        let blocks = self
            .blocks
            .iter()
            .map(|b| HostBlock {
                norm_self: b.norm_self.zeros_like(),
                query_key_value: b.query_key_value.zeros_like(),
                attention_output: b.attention_output.zeros_like(),
                film_self: b.film_self.zeros_like(),
                cross_value: b.cross_value.zeros_like(),
                cross_output: b.cross_output.zeros_like(),
                film_cross: b.film_cross.zeros_like(),
                norm_ff: b.norm_ff.zeros_like(),
                ff_inner: b.ff_inner.zeros_like(),
                ff_outer: b.ff_outer.zeros_like(),
                film_ff: b.film_ff.zeros_like(),
            })
            .collect();
        Self {
            expression_in: self.expression_in.zeros_like(),
            audio_in: self.audio_in.zeros_like(),
            null_audio: vec![0.0; self.null_audio.len()],
            time_mlp_1: self.time_mlp_1.zeros_like(),
            time_mlp_2: self.time_mlp_2.zeros_like(),
            blocks,
            expression_out: self.expression_out.zeros_like(),
            ..*self
        }
    }

    /// Adds `other`'s values (same shape): sums gradients.
    fn add_assign(&mut self, mut other: HostDenoiser) {
        let (linears, norms, null) = self.layers_mut();
        let (other_linears, other_norms, other_null) = other.layers_mut();
        linears
            .into_par_iter()
            .zip(other_linears)
            .for_each(|(a, b)| a.add_assign(b));
        norms
            .into_iter()
            .zip(other_norms)
            .for_each(|(a, b)| a.add_assign(b));
        null.iter_mut()
            .zip(other_null.iter())
            .for_each(|(a, b)| *a += b);
    }

    /// The host copy of an audio context.
    pub fn context(&self, context: &AudioContext) -> HostContext {
        let values = |t: &burn::prelude::Tensor<3>| HostTensor::from_tensor(t.clone()).data;
        let aligned = |c: &CrossContext| match c {
            CrossContext::Aligned(out) => values(out),
            CrossContext::Full { .. } => {
                unreachable!("host denoisers exist for aligned models only (HostDenoiser::new)")
            }
        };
        HostContext {
            per_block: context.per_block.iter().map(aligned).collect(),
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
        let mut tape = BlockTape::new(self, count, n, false);
        let mut scores = Vec::new();
        let mut h = self.expression_in.forward_vec(x, parallelism);
        let films = self.films(t);
        let cross_range = first * n * d..(first + count) * n * d;
        for ((block, cross), films) in self.blocks.iter().zip(&context.per_block).zip(&films) {
            self.block_forward(
                block,
                &mut h,
                &cross[cross_range.clone()],
                films,
                &context.self_attention_bias,
                n,
                &mut tape,
                None,
                &mut scores,
                parallelism,
            );
        }
        self.expression_out.forward(&h, out, parallelism);
    }

    /// Each block's three FiLM parameters [gamma | beta], [count, 2d] each, from the
    /// timesteps: temb = Linear(SiLU(Linear(PE(t)))), each FiLM reading Mish(temb).
    fn films(&self, t: &[usize]) -> Vec<[Vec<f32>; 3]> {
        let time = self.time_embedding(t);
        self.block_films(&time.mish)
    }

    fn block_films(&self, mish_temb: &[f32]) -> Vec<[Vec<f32>; 3]> {
        let film = |f: &HostLinear| f.forward_vec(mish_temb, Parallelism::None);
        self.blocks
            .iter()
            .map(|b| [film(&b.film_self), film(&b.film_cross), film(&b.film_ff)])
            .collect()
    }

    fn time_embedding(&self, t: &[usize]) -> TimeEmbedding {
        let encoding = timestep_embedding_values(t, self.d_model);
        let hidden = self.time_mlp_1.forward_vec(&encoding, Parallelism::None);
        let activated: Vec<f32> = hidden.iter().map(|&v| silu(v)).collect();
        let temb = self.time_mlp_2.forward_vec(&activated, Parallelism::None);
        let mish = temb.iter().map(|&v| mish(v)).collect();
        TimeEmbedding {
            encoding,
            hidden,
            activated,
            temb,
            mish,
        }
    }

    /// One block on `h` [count N, d] in place (`frames` N per sequence), with the block's
    /// cross-attention output `cross` and FiLM parameters; `masks` given when training (the
    /// tape then keeps what the backward pass reads).
    #[allow(clippy::too_many_arguments)]
    fn block_forward(
        &self,
        block: &HostBlock,
        h: &mut [f32],
        cross: &[f32],
        films: &[Vec<f32>; 3],
        bias: &[f32],
        frames: usize,
        tape: &mut BlockTape,
        masks: Option<&BlockMasks>,
        scores: &mut Vec<f32>,
        parallelism: Parallelism,
    ) {
        let (d, n) = (self.d_model, frames);
        let training = masks.is_some();
        let masks = masks.copied().unwrap_or_default();
        block.norm_self.forward(h, &mut tape.y_self);
        block
            .query_key_value
            .forward(&tape.y_self, &mut tape.query_key_value, parallelism);
        self.self_attention(tape, n, bias, scores, training);
        block
            .attention_output
            .forward(&tape.context, &mut tape.attention, parallelism);
        apply_mask(&mut tape.attention, masks.attention);
        film_residual(h, &tape.attention, &films[0], n, d);
        let cross = if training {
            tape.cross.copy_from_slice(cross);
            apply_mask(&mut tape.cross, masks.cross);
            &tape.cross
        } else {
            cross
        };
        film_residual(h, cross, &films[1], n, d);
        if training {
            tape.h_mid.copy_from_slice(h);
        }

        block.norm_ff.forward(h, &mut tape.y_ff);
        block
            .ff_inner
            .forward(&tape.y_ff, &mut tape.ff, parallelism);
        if training {
            simd_math::gelu_with_slope(&mut tape.ff, &mut tape.slope);
        } else {
            simd_math::gelu(&mut tape.ff);
        }
        apply_mask(&mut tape.ff, masks.ff);
        block
            .ff_outer
            .forward(&tape.ff, &mut tape.ff_out, parallelism);
        apply_mask(&mut tape.ff_out, masks.ff_out);
        film_residual(h, &tape.ff_out, &films[2], n, d);
    }

    /// `tape.context` [count, N, d] from the fused projection `tape.query_key_value`
    /// [count, N, 3d]: per sequence and head, causal attention with the head's bias [N, N];
    /// `keep` copies each head's weights into `tape.probabilities`.
    fn self_attention(
        &self,
        tape: &mut BlockTape,
        n: usize,
        bias: &[f32],
        scores: &mut Vec<f32>,
        keep: bool,
    ) {
        let (d, heads) = (self.d_model, self.n_heads);
        let dh = d / heads;
        let count = tape.context.len() / (n * d);
        for seq in 0..count {
            let qkv = &tape.query_key_value[seq * n * 3 * d..(seq + 1) * n * 3 * d];
            let context = &mut tape.context[seq * n * d..(seq + 1) * n * d];
            for head in 0..heads {
                let columns = |offset: usize| Rows::new(&qkv[offset + head * dh..], n, dh, 3 * d);
                head_attention(
                    columns(0),
                    columns(d),
                    columns(2 * d),
                    Some(&bias[head * n * n..(head + 1) * n * n]),
                    true,
                    scores,
                    RowsMut::new(&mut context[head * dh..], n, dh, d),
                );
                if keep {
                    let pair = seq * heads + head;
                    tape.probabilities[pair * n * n..(pair + 1) * n * n].copy_from_slice(scores);
                }
            }
        }
    }
}

/// The timestep path's values for a group of sequences, [count, d] each.
struct TimeEmbedding {
    encoding: Vec<f32>,
    /// Linear_1(PE(t)).
    hidden: Vec<f32>,
    /// SiLU of it.
    activated: Vec<f32>,
    temb: Vec<f32>,
    /// Mish(temb), every FiLM's input.
    mish: Vec<f32>,
}

/// x *= mask element by element (nothing for an empty mask: dropout off).
fn apply_mask(x: &mut [f32], mask: &[f32]) {
    if !mask.is_empty() {
        x.iter_mut().zip(mask).for_each(|(v, m)| *v *= m);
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
    use burn::prelude::*;
    use facetalk_optim::{assign_params, named_params};
    use facetalk_tensor::SeededRng;

    /// A small denoiser's config (odd sizes, two blocks, ALiBi period 2).
    pub(super) fn small_config(dropout: f64) -> DenoiserConfig {
        DenoiserConfig {
            expression_dim: 7,
            audio_dim: 5,
            d_model: 16,
            n_layers: 2,
            n_heads: 4,
            d_ff: 24,
            dropout,
            alibi_period: 2,
            alignment_mask: true,
        }
    }

    /// Every parameter of `config`'s denoiser random, LayerNorm and null condition included.
    pub(super) fn random_params(
        config: &DenoiserConfig,
        seed: u64,
        std: f64,
    ) -> BTreeMap<String, HostTensor> {
        let mut rng = SeededRng::new(seed);
        named_params(&config.init(&Device::flex()))
            .into_iter()
            .map(|(name, t)| {
                let data = rng.normal_vec(t.data.len(), std);
                (name, HostTensor::new(t.shape, data))
            })
            .collect()
    }

    fn denoiser() -> Denoiser {
        let config = small_config(0.0);
        assign_params(
            config.init(&Device::flex()),
            &random_params(&config, 9, 0.4),
        )
        .unwrap()
    }

    #[test]
    fn host_denoiser_equals_the_burn_network() {
        let device = Device::flex();
        let model = denoiser();
        let host = HostDenoiser::new(&model).unwrap();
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
