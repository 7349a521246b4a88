//! The denoiser G(x_t, t, A) (paper Sec. 4, Fig. 2, suppl. B): a FiLM transformer decoder that
//! predicts clean expression codes x_0 from noisy ones.
//!
//! ```text
//! h     = Linear(d_exp -> d)(x_t)
//! temb  = Linear(d -> d)(SiLU(Linear(d -> d)(PE(t))))            PE: interleaved sinusoid
//! A     = Linear(d_audio -> d)(audio), or the learned null vector  (classifier-free guidance)
//! per block (pre-LN, EDGE's placement):
//!   h += FiLM_1(temb)(Dropout(SelfAttn(LN_1(h), look-ahead mask + ALiBi)))   (Eq. 6)
//!   h += FiLM_2(temb)(Dropout(CrossAttn(LN_2(h), A, alignment mask)))       (Eq. 7)
//!   h += FiLM_3(temb)(Dropout(FF(LN_3(h))))
//!   FiLM(temb)(y) = (1 + gamma) * y + beta,  [gamma | beta] = Linear(d -> 2d)(Mish(temb))
//! x0    = Linear(d -> d_exp)(h)
//! ```
//!
//! FiLM is EDGE's `(1 + gamma)` form of Eq. 19 (same expressiveness, starts near identity).
//! With the Kronecker-delta alignment mask each frame attends to exactly one audio frame, so the
//! softmax weight is exactly 1 and cross-attention is `W_o (W_v a_i + b_v) + b_o` whatever the
//! query: the block computes that directly (its query/key projections and LN_2 would receive no
//! gradient), once per sequence rather than once per denoising step ([`AudioContext`]). The
//! equivalence with masked attention is a test. Without the mask (`model.alignment_mask =
//! false`, the paper's ablation) the cross-attention is the full one, with LN_2 and the query
//! and key projections; the audio's keys and values are still computed once per sequence.
//!
//! FaceTalk's code is not released. The look-ahead mask with ALiBi biases and the alignment
//! mask follow [FaceFormer](https://github.com/EvelynFan/FaceFormer) at `dfaea81`,
//! `faceformer.py` (`init_biased_mask`, `enc_dec_mask`).

use burn::module::Param;
use std::cell::RefCell;
use std::collections::BTreeMap;

use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{mish, silu, softmax};
use facetalk_kernels::LinearRows;
use facetalk_kernels::activation::gelu;
use facetalk_optim::{assign_params, named_params};
use facetalk_tensor::{HostTensor, SeededRng};

use crate::DiffusionError;
use crate::config::DenoiserConfig;

/// Scores of blocked attention pairs; exp() of it is exactly 0 in f32.
const BLOCKED: f32 = -1e9;

/// The epsilon of every LayerNorm (PyTorch's default).
pub(crate) const LAYER_NORM_EPSILON: f64 = 1e-5;

/// Training-time dropout with masks from a host generator, so a training step is reproducible
/// from its seed whatever else draws from the device's generator (other threads included).
pub struct Dropout {
    probability: f32,
    rng: RefCell<SeededRng>,
}

impl Dropout {
    pub fn new(probability: f64, seed: u64) -> Self {
        Self {
            probability: probability as f32,
            rng: RefCell::new(SeededRng::new(seed)),
        }
    }

    /// The next mask of `len` elements: 0 with the probability, 1 / (1 - p) elsewhere (None
    /// when dropout is off: nothing is drawn).
    fn mask(&self, len: usize) -> Option<Vec<f32>> {
        let stream = self.reserve(len)?;
        let mut mask = vec![0.0f32; len];
        stream.part(0, &mut mask);
        Some(mask)
    }

    /// Reserves the next mask of `len` elements (as [`Self::mask`] would draw it), to be
    /// drawn in parts where they are used; None when dropout is off.
    pub(crate) fn reserve(&self, len: usize) -> Option<MaskStream> {
        if self.probability <= 0.0 {
            return None;
        }
        let mut rng = self.rng.borrow_mut();
        let stream = MaskStream {
            start: rng.clone(),
            probability: self.probability,
            keep: 1.0 / (1.0 - self.probability),
        };
        rng.skip(len);
        Some(stream)
    }

    /// Zeroes each element with the probability and scales the kept ones by 1 / (1 - p).
    fn apply<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (shape, device) = (x.shape(), x.device());
        match self.mask(shape.num_elements()) {
            Some(mask) => x * Tensor::from_data(TensorData::new(mask, shape), &device),
            None => x,
        }
    }
}

/// A dropout mask reserved by [`Dropout::reserve`].
#[derive(Debug, Clone)]
pub(crate) struct MaskStream {
    start: SeededRng,
    probability: f32,
    keep: f32,
}

impl MaskStream {
    /// Elements `offset..offset + out.len()` of the mask, into `out`.
    pub(crate) fn part(&self, offset: usize, out: &mut [f32]) {
        self.start
            .dropout_mask_at(offset as u64, self.probability, self.keep, out);
    }
}

/// Applies dropout when training, nothing otherwise.
fn drop<const D: usize>(dropout: Option<&Dropout>, x: Tensor<D>) -> Tensor<D> {
    match dropout {
        Some(d) => d.apply(x),
        None => x,
    }
}

#[derive(Module, Debug)]
pub struct Film {
    pub(crate) linear: Linear,
}

impl Film {
    /// (1 + gamma) * y + beta, with gamma and beta from the timestep embedding [B, d].
    fn forward(&self, y: Tensor<3>, temb: Tensor<2>) -> Tensor<3> {
        let [scale, shift]: [Tensor<2>; 2] = self
            .linear
            .forward(mish(temb))
            .chunk(2, 1)
            .try_into()
            .expect("two halves");
        y * (scale.unsqueeze_dim::<3>(1) + 1.0) + shift.unsqueeze_dim::<3>(1)
    }
}

#[derive(Module, Debug)]
pub struct SelfAttention {
    pub(crate) query: Linear,
    pub(crate) key: Linear,
    pub(crate) value: Linear,
    pub(crate) output: Linear,
    pub(crate) n_heads: usize,
}

impl SelfAttention {
    /// x [B, N, d]; `bias` [H, N, N] holds the look-ahead mask and the ALiBi distances.
    fn forward(&self, x: Tensor<3>, bias: Tensor<3>) -> Tensor<3> {
        let heads = |t: Tensor<3>| split_heads(t, self.n_heads);
        let (q, k, v) = (
            heads(self.query.forward_rows(x.clone())),
            heads(self.key.forward_rows(x.clone())),
            heads(self.value.forward_rows(x)),
        );
        let context = attend(q, k, v, Some(bias.unsqueeze_dim(0)), true);
        self.output.forward_rows(merge_heads(context))
    }
}

/// Cross-attention of the expression frames to the audio. Under the alignment mask frame i
/// sees audio frame i only and the output is `W_o (W_v a_i + b_v) + b_o` (see module docs):
/// `full` is None. Without the mask, `full` holds LN_2 and the query and key projections.
#[derive(Module, Debug)]
pub struct CrossAttention {
    pub(crate) value: Linear,
    pub(crate) output: Linear,
    pub(crate) full: Option<FullCrossAttention>,
}

/// What the cross-attention needs beyond the aligned form.
#[derive(Module, Debug)]
pub struct FullCrossAttention {
    pub(crate) norm: LayerNorm,
    pub(crate) query: Linear,
    pub(crate) key: Linear,
    pub(crate) n_heads: usize,
}

/// A block's audio side, computed once per sequence.
// One per block and batch: the variants' size difference costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub(crate) enum CrossContext {
    /// The aligned cross-attention's output [B, N, d] (it does not depend on the query).
    Aligned(Tensor<3>),
    /// The audio's keys and values by head [B, H, N, dh], for the unmasked attention.
    Full { key: Tensor<4>, value: Tensor<4> },
}

impl CrossAttention {
    /// The audio side for `audio` [B, N, d] (the projected condition).
    fn context(&self, audio: Tensor<3>) -> CrossContext {
        match &self.full {
            None => CrossContext::Aligned(self.output.forward_rows(self.value.forward_rows(audio))),
            Some(full) => CrossContext::Full {
                key: split_heads(full.key.forward_rows(audio.clone()), full.n_heads),
                value: split_heads(self.value.forward_rows(audio), full.n_heads),
            },
        }
    }

    /// The cross-attention output for the block's input `h` [B, N, d].
    fn forward(&self, h: Tensor<3>, context: &CrossContext) -> Tensor<3> {
        match (context, &self.full) {
            (CrossContext::Aligned(out), _) => out.clone(),
            (CrossContext::Full { key, value }, Some(full)) => {
                let q = split_heads(full.query.forward_rows(full.norm.forward(h)), full.n_heads);
                let context = attend(q, key.clone(), value.clone(), None, false);
                self.output.forward_rows(merge_heads(context))
            }
            (CrossContext::Full { .. }, None) => {
                unreachable!("full contexts are made by blocks with the full cross-attention")
            }
        }
    }
}

#[derive(Module, Debug)]
pub struct FeedForward {
    pub(crate) inner: Linear,
    pub(crate) outer: Linear,
}

impl FeedForward {
    fn forward(&self, x: Tensor<3>, dropout: Option<&Dropout>) -> Tensor<3> {
        self.outer
            .forward_rows(drop(dropout, gelu(self.inner.forward_rows(x))))
    }
}

#[derive(Module, Debug)]
pub struct DecoderBlock {
    pub(crate) norm_self: LayerNorm,
    pub(crate) self_attention: SelfAttention,
    pub(crate) film_self: Film,
    pub(crate) cross_attention: CrossAttention,
    pub(crate) film_cross: Film,
    pub(crate) norm_ff: LayerNorm,
    pub(crate) feed_forward: FeedForward,
    pub(crate) film_ff: Film,
}

impl DecoderBlock {
    fn forward(
        &self,
        h: Tensor<3>,
        temb: Tensor<2>,
        cross: &CrossContext,
        bias: Tensor<3>,
        dropout: Option<&Dropout>,
    ) -> Tensor<3> {
        let a = self
            .self_attention
            .forward(self.norm_self.forward(h.clone()), bias);
        let h = h + self.film_self.forward(drop(dropout, a), temb.clone());
        let c = self.cross_attention.forward(h.clone(), cross);
        let h = h + self.film_cross.forward(drop(dropout, c), temb.clone());
        let f = self
            .feed_forward
            .forward(self.norm_ff.forward(h.clone()), dropout);
        h + self.film_ff.forward(drop(dropout, f), temb)
    }
}

#[derive(Module, Debug)]
pub struct Denoiser {
    pub(crate) expression_in: Linear,
    pub(crate) audio_in: Linear,
    /// The null condition Phi, one learned vector broadcast over time (never tied to a length).
    pub(crate) null_audio: Param<Tensor<3>>,
    pub(crate) time_mlp_1: Linear,
    pub(crate) time_mlp_2: Linear,
    pub(crate) blocks: Vec<DecoderBlock>,
    pub(crate) expression_out: Linear,
    pub(crate) d_model: usize,
    pub(crate) n_heads: usize,
    pub(crate) alibi_period: usize,
}

/// The audio side of the network for one batch of sequences: each block's cross-attention
/// output (or, without the alignment mask, the audio's keys and values), and the self-attention
/// bias of its length. Neither depends on x_t or t, so sampling computes them once.
#[derive(Debug, Clone)]
pub struct AudioContext {
    pub(crate) per_block: Vec<CrossContext>,
    pub(crate) self_attention_bias: Tensor<3>,
    pub batch: usize,
    pub frames: usize,
}

impl DenoiserConfig {
    /// A denoiser with seeded random weights: Linear weights and biases U(-1/sqrt(fan_in),
    /// 1/sqrt(fan_in)) (PyTorch's and Burn's default), LayerNorm 1 / 0, null condition 0. Drawn
    /// from a host generator, so the same seed gives the same weights on any device or thread.
    pub fn init_seeded(&self, seed: u64, device: &Device) -> Denoiser {
        let model = self.init(device);
        let mut rng = SeededRng::new(seed);
        let shapes = named_params(&model);
        let mut values = BTreeMap::new();
        for (name, t) in &shapes {
            let n = t.data.len();
            let data = if name.ends_with(".gamma") {
                vec![1.0; n]
            } else if name.ends_with(".beta") || name == "null_audio" {
                vec![0.0; n]
            } else {
                // Linear: weight [in, out], bias [out]; the fan-in is the weight's first dim.
                let prefix = name.rsplit_once('.').map_or("", |(p, _)| p);
                let fan_in = shapes[&format!("{prefix}.weight")].shape[0] as f64;
                let bound = 1.0 / fan_in.sqrt();
                (0..n)
                    .map(|_| ((2.0 * rng.uniform() - 1.0) * bound) as f32)
                    .collect()
            };
            values.insert(name.clone(), HostTensor::new(t.shape.clone(), data));
        }
        assign_params(model, &values).expect("the model's own parameter names")
    }

    /// The module structure (weights to be assigned: a checkpoint, or [`Self::init_seeded`]).
    pub fn init(&self, device: &Device) -> Denoiser {
        let d = self.d_model;
        let linear = |i: usize, o: usize| LinearConfig::new(i, o).init(device);
        let norm = || {
            LayerNormConfig::new(d)
                .with_epsilon(LAYER_NORM_EPSILON)
                .init(device)
        };
        let film = || Film {
            linear: linear(d, 2 * d),
        };
        let blocks = (0..self.n_layers)
            .map(|_| DecoderBlock {
                norm_self: norm(),
                self_attention: SelfAttention {
                    query: linear(d, d),
                    key: linear(d, d),
                    value: linear(d, d),
                    output: linear(d, d),
                    n_heads: self.n_heads,
                },
                film_self: film(),
                cross_attention: CrossAttention {
                    value: linear(d, d),
                    output: linear(d, d),
                    full: (!self.alignment_mask).then(|| FullCrossAttention {
                        norm: norm(),
                        query: linear(d, d),
                        key: linear(d, d),
                        n_heads: self.n_heads,
                    }),
                },
                film_cross: film(),
                norm_ff: norm(),
                feed_forward: FeedForward {
                    inner: linear(d, self.d_ff),
                    outer: linear(self.d_ff, d),
                },
                film_ff: film(),
            })
            .collect();
        Denoiser {
            expression_in: linear(self.expression_dim, d),
            audio_in: linear(self.audio_dim, d),
            null_audio: Param::from_tensor(Tensor::zeros([1, 1, d], device)),
            time_mlp_1: linear(d, d),
            time_mlp_2: linear(d, d),
            blocks,
            expression_out: linear(d, self.expression_dim),
            d_model: d,
            n_heads: self.n_heads,
            alibi_period: self.alibi_period.max(1),
        }
    }

    /// Why this config cannot build a model, if it cannot.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("expression_dim", self.expression_dim),
            ("audio_dim", self.audio_dim),
            ("d_model", self.d_model),
            ("n_layers", self.n_layers),
            ("n_heads", self.n_heads),
            ("d_ff", self.d_ff),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("model.{name} must be positive"));
        }
        if !self.d_model.is_multiple_of(self.n_heads) || !self.d_model.is_multiple_of(2) {
            return Err(format!(
                "model.d_model ({}) must be even and divisible by model.n_heads ({})",
                self.d_model, self.n_heads
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!(
                "model.dropout must be in [0, 1), got {}",
                self.dropout
            ));
        }
        Ok(())
    }
}

impl Denoiser {
    /// Whether its cross-attention has the alignment mask (the host passes need it).
    pub fn is_aligned(&self) -> bool {
        self.blocks.iter().all(|b| b.cross_attention.full.is_none())
    }

    /// Floats per frame of an [`AudioContext`] (every block's cross-attention output, or its
    /// keys and values).
    pub fn context_width(&self) -> usize {
        let per_block = if self.is_aligned() { 1 } else { 2 };
        per_block * self.blocks.len() * self.d_model
    }

    /// The audio context of a batch: `audio` [B, N, audio_dim]; `keep[b]` false replaces
    /// sequence b's audio by the null condition.
    pub fn audio_context(&self, audio: Tensor<3>, keep: &[bool]) -> AudioContext {
        let [batch, frames, _] = audio.dims();
        debug_assert_eq!(keep.len(), batch);
        let device = audio.device();
        let keep_values: Vec<f32> = keep.iter().map(|&k| f32::from(u8::from(k))).collect();
        let keep = Tensor::<3>::from_data(TensorData::new(keep_values, [batch, 1, 1]), &device);
        let projected = self.audio_in.forward_rows(audio);
        let null = self.null_audio.val();
        let condition = projected * keep.clone() + null * (keep.neg() + 1.0);
        AudioContext {
            per_block: self
                .blocks
                .iter()
                .map(|b| b.cross_attention.context(condition.clone()))
                .collect(),
            self_attention_bias: self_attention_bias(
                frames,
                self.n_heads,
                self.alibi_period,
                &device,
            ),
            batch,
            frames,
        }
    }

    /// x0_hat [B, N, d_exp] from x_t [B, N, d_exp] at original timesteps `t` (one per sequence).
    pub fn denoise(
        &self,
        x_t: Tensor<3>,
        t: &[usize],
        context: &AudioContext,
    ) -> Result<Tensor<3>, DiffusionError> {
        self.denoise_with_dropout(x_t, t, context, None)
    }

    /// [`Self::denoise`] with training-time dropout.
    pub fn denoise_with_dropout(
        &self,
        x_t: Tensor<3>,
        t: &[usize],
        context: &AudioContext,
        dropout: Option<&Dropout>,
    ) -> Result<Tensor<3>, DiffusionError> {
        let [batch, frames, _] = x_t.dims();
        if frames != context.frames || batch != context.batch || t.len() != batch {
            return Err(DiffusionError::Shape(format!(
                "expression codes [{batch}, {frames}, _] at {} timesteps against audio [{}, {}, _]: \
                 the alignment mask needs one audio frame per expression frame",
                t.len(),
                context.batch,
                context.frames
            )));
        }
        let device = x_t.device();
        let temb = self
            .time_mlp_2
            .forward(silu(self.time_mlp_1.forward(timestep_embedding(
                t,
                self.d_model,
                &device,
            ))));
        let bias = &context.self_attention_bias;
        let mut h = self.expression_in.forward_rows(x_t);
        for (block, cross) in self.blocks.iter().zip(&context.per_block) {
            h = block.forward(h, temb.clone(), cross, bias.clone(), dropout);
        }
        Ok(self.expression_out.forward_rows(h))
    }
}

/// Sinusoidal embedding of timesteps (suppl. B): PE(t, 2i) = sin(t / 10000^(2i/d)),
/// PE(t, 2i + 1) = cos(t / 10000^(2i/d)), with t the original integer index. [B, d]
pub fn timestep_embedding(t: &[usize], d: usize, device: &Device) -> Tensor<2> {
    let values = timestep_embedding_values(t, d);
    Tensor::from_data(TensorData::new(values, [t.len(), d]), device)
}

/// The values of [`timestep_embedding`], row-major [B, d].
pub(crate) fn timestep_embedding_values(t: &[usize], d: usize) -> Vec<f32> {
    let mut values = Vec::with_capacity(t.len() * d);
    for &step in t {
        for i in 0..d / 2 {
            let angle = step as f64 / 10000f64.powf(2.0 * i as f64 / d as f64);
            values.push(angle.sin() as f32);
            values.push(angle.cos() as f32);
        }
    }
    values
}

/// Look-ahead mask (Eq. 6) in Burn's convention, true = blocked: frame i sees frames 0..=i.
pub fn look_ahead_mask(n: usize, device: &Device) -> Tensor<2, Bool> {
    let blocked: Vec<bool> = (0..n * n).map(|k| k % n > k / n).collect();
    Tensor::from_data(TensorData::new(blocked, [n, n]), device)
}

/// Expression-audio alignment mask (Eq. 7), true = blocked: frame i sees audio frame i only.
pub fn alignment_mask(n: usize, device: &Device) -> Tensor<2, Bool> {
    let blocked: Vec<bool> = (0..n * n).map(|k| k % n != k / n).collect();
    Tensor::from_data(TensorData::new(blocked, [n, n]), device)
}

/// ALiBi slopes 2^(-8 (h + 1) / H), one per head.
fn alibi_slopes(n_heads: usize) -> Vec<f32> {
    (0..n_heads)
        .map(|h| 2f32.powf(-8.0 * (h + 1) as f32 / n_heads as f32))
        .collect()
}

/// Additive self-attention scores [H, N, N]: `-slope_h * floor((i - j) / period)` where the
/// look-ahead mask allows (j <= i), blocked elsewhere.
pub fn self_attention_bias(n: usize, n_heads: usize, period: usize, device: &Device) -> Tensor<3> {
    let values = self_attention_bias_values(n, n_heads, period);
    Tensor::from_data(TensorData::new(values, [n_heads, n, n]), device)
}

/// The values of [`self_attention_bias`], row-major [H, N, N].
pub(crate) fn self_attention_bias_values(n: usize, n_heads: usize, period: usize) -> Vec<f32> {
    let slopes = alibi_slopes(n_heads);
    let mut values = Vec::with_capacity(n_heads * n * n);
    for slope in slopes {
        for i in 0..n {
            for j in 0..n {
                values.push(if j > i {
                    BLOCKED
                } else {
                    -slope * ((i - j) / period) as f32
                });
            }
        }
    }
    values
}

/// Scaled dot-product attention over heads: q [B, H, Nq, dh], k, v [B, H, Nk, dh], `bias`
/// broadcastable to [B, H, Nq, Nk] (blocked pairs carry a large negative score).
pub fn attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, bias: Option<Tensor<4>>) -> Tensor<4> {
    let dh = q.dims()[3];
    let scores = q.matmul(k.swap_dims(2, 3)) / (dh as f64).sqrt();
    let scores = match bias {
        Some(bias) => scores + bias,
        None => scores,
    };
    softmax(scores, 3).matmul(v)
}

/// [`attention`] on the tape (what autodiff differentiates); off it the host kernel, which with
/// `causal` never reads the pairs above the diagonal (the bias blocks them).
fn attend(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    bias: Option<Tensor<4>>,
    causal: bool,
) -> Tensor<4> {
    if q.is_tracked() {
        attention(q, k, v, bias)
    } else {
        facetalk_kernels::attention::attention(q, k, v, bias, causal)
    }
}

/// Additive form of a Burn-convention boolean mask (true = blocked), [1, 1, N, N].
pub fn mask_bias(blocked: Tensor<2, Bool>) -> Tensor<4> {
    let [n, m] = blocked.dims();
    Tensor::<2>::zeros([n, m], &blocked.device())
        .mask_fill(blocked, BLOCKED)
        .unsqueeze::<4>()
}

/// [B, N, d] -> [B, H, N, d / H]
pub fn split_heads(x: Tensor<3>, n_heads: usize) -> Tensor<4> {
    let [b, n, d] = x.dims();
    x.reshape([b, n, n_heads, d / n_heads]).swap_dims(1, 2)
}

/// [B, H, N, dh] -> [B, N, H * dh]
fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, n, dh] = x.dims();
    x.swap_dims(1, 2).reshape([b, n, h * dh])
}

#[cfg(test)]
mod tests {
    use super::*;
    use facetalk_tensor::HostTensor;

    fn small() -> DenoiserConfig {
        DenoiserConfig {
            expression_dim: 6,
            audio_dim: 5,
            d_model: 16,
            n_layers: 2,
            n_heads: 4,
            d_ff: 32,
            dropout: 0.0,
            alibi_period: 1,
            alignment_mask: true,
        }
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        HostTensor::from_tensor(t).data
    }

    fn max_difference(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The count docs/diffusion.md quotes for the paper's size (configs/diffusion.toml).
    #[test]
    fn paper_size_denoiser_has_the_documented_parameter_count() {
        let model = DenoiserConfig::default().init(&Device::flex());
        assert_eq!(model.num_params(), 5_695_944);
    }

    #[test]
    fn masks_are_exactly_as_specified() {
        let device = Device::flex();
        let n = 5;
        let look_ahead: Vec<bool> = look_ahead_mask(n, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        let alignment: Vec<bool> = alignment_mask(n, &device).into_data().try_to_vec().unwrap();
        for i in 0..n {
            for j in 0..n {
                // Frame i may attend to j exactly when j <= i (Eq. 6) / j == i (Eq. 7).
                assert_eq!(look_ahead[i * n + j], j > i, "look-ahead ({i}, {j})");
                assert_eq!(alignment[i * n + j], j != i, "alignment ({i}, {j})");
            }
        }
        // Burn's own causal mask agrees.
        let burn_mask: Vec<bool> = burn::nn::attention::generate_autoregressive_mask(1, n, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        assert_eq!(burn_mask, look_ahead);
        // The bias blocks exactly the look-ahead pairs and is otherwise -slope * distance.
        let bias = values(self_attention_bias(n, 2, 1, &device));
        let slopes = alibi_slopes(2);
        for h in 0..2 {
            for i in 0..n {
                for j in 0..n {
                    let b = bias[(h * n + i) * n + j];
                    if j > i {
                        assert_eq!(b, BLOCKED);
                    } else {
                        assert_eq!(b, -slopes[h] * (i - j) as f32);
                    }
                }
            }
        }
        let periodic = values(self_attention_bias(n, 1, 2, &device));
        assert_eq!(periodic[4 * n], -alibi_slopes(1)[0] * 2.0); // floor(4 / 2)
        assert_eq!(periodic[3 * n], -alibi_slopes(1)[0]); // floor(3 / 2)
    }

    #[test]
    fn inference_attention_equals_the_taped_composition() {
        let device = Device::flex();
        device.seed(5);
        let (b, h, n, dh) = (3, 4, 37, 8);
        let random =
            || Tensor::<4>::random([b, h, n, dh], burn::tensor::Distribution::Default, &device);
        let (q, k, v) = (random(), random(), random());
        let bias = self_attention_bias(n, h, 2, &device).unsqueeze_dim::<4>(0);
        let composed = values(attention(
            q.clone(),
            k.clone(),
            v.clone(),
            Some(bias.clone()),
        ));
        let fused = values(facetalk_kernels::attention::attention(
            q,
            k,
            v,
            Some(bias),
            true,
        ));
        let max = max_difference(&composed, &fused);
        assert!(max < 1e-6, "max difference {max}");
    }

    #[test]
    fn aligned_cross_attention_equals_masked_attention() {
        // Full multi-head attention under the alignment mask, with arbitrary queries and keys,
        // gives W_o (W_v a + b_v) + b_o: the shortcut the model uses.
        let device = Device::flex();
        device.seed(3);
        let (b, n, d, h) = (2, 7, 8, 2);
        let lin = |i, o| LinearConfig::new(i, o).init(&device);
        let (query, key, value, output) = (lin(d, d), lin(d, d), lin(d, d), lin(d, d));
        let x = Tensor::<3>::random([b, n, d], burn::tensor::Distribution::Default, &device);
        let audio = Tensor::<3>::random([b, n, d], burn::tensor::Distribution::Default, &device);
        let context = attention(
            split_heads(query.forward(x.clone()), h),
            split_heads(key.forward(audio.clone()), h),
            split_heads(value.forward(audio.clone()), h),
            Some(mask_bias(alignment_mask(n, &device))),
        );
        let full = output.forward(merge_heads(context));
        let cross = CrossAttention {
            value,
            output,
            full: None,
        };
        let shortcut = cross.forward(x.clone(), &cross.context(audio));
        let (a, s) = (values(full), values(shortcut));
        let max = max_difference(&a, &s);
        assert!(max < 1e-6, "max difference {max}");
    }

    #[test]
    fn self_attention_does_not_look_ahead() {
        // Changing frames >= k leaves outputs of frames < k unchanged.
        let device = Device::flex();
        device.seed(1);
        let config = small();
        let model = config.init(&device);
        let n = 12;
        let audio = Tensor::<3>::random([1, n, 5], burn::tensor::Distribution::Default, &device);
        let ctx = model.audio_context(audio, &[true]);
        let x = Tensor::<3>::random([1, n, 6], burn::tensor::Distribution::Default, &device);
        let changed = x.clone().slice_assign(
            [0..1, 8..n, 0..6],
            Tensor::ones([1, n - 8, 6], &device) * 3.0,
        );
        let a = values(model.denoise(x, &[500], &ctx).unwrap());
        let b = values(model.denoise(changed, &[500], &ctx).unwrap());
        assert_eq!(a[..8 * 6], b[..8 * 6]);
        assert_ne!(a[8 * 6..], b[8 * 6..]);
    }

    /// Without the alignment mask a frame's output depends on later audio, which the aligned
    /// model (frame i's cross-attention sees audio frame i, self-attention looks back only) never
    /// reads; only then does the model have LN_2 and the cross query and key projections.
    #[test]
    fn without_the_alignment_mask_frames_hear_the_whole_clip() {
        let device = Device::flex();
        device.seed(4);
        let n = 12;
        let x = Tensor::<3>::random([1, n, 6], burn::tensor::Distribution::Default, &device);
        let audio = Tensor::<3>::random([1, n, 5], burn::tensor::Distribution::Default, &device);
        let later = audio.clone().slice_assign(
            [0..1, 8..n, 0..5],
            Tensor::ones([1, n - 8, 5], &device) * 3.0,
        );
        for aligned in [true, false] {
            let config = DenoiserConfig {
                alignment_mask: aligned,
                ..small()
            };
            let model = config.init_seeded(2, &device);
            assert_eq!(model.is_aligned(), aligned);
            let params = named_params(&model);
            for name in ["norm.gamma", "query.weight", "key.bias"] {
                let name = format!("blocks.1.cross_attention.full.{name}");
                assert_eq!(params.contains_key(&name), !aligned, "{name}");
            }
            let run = |a: Tensor<3>| {
                let context = model.audio_context(a, &[true]);
                values(model.denoise(x.clone(), &[300], &context).unwrap())
            };
            let (a, b) = (run(audio.clone()), run(later.clone()));
            assert_eq!(a[..8 * 6] == b[..8 * 6], aligned, "aligned {aligned}");
            assert_ne!(a[8 * 6..], b[8 * 6..]);
        }
    }

    /// The full cross-attention on the tape (Burn's composition, what training runs) and off it
    /// (the host attention kernel, what sampling runs) agree.
    #[test]
    fn full_cross_attention_is_the_same_on_and_off_the_tape() {
        let config = DenoiserConfig {
            alignment_mask: false,
            ..small()
        };
        let run = |device: &Device| {
            let model = config.init_seeded(3, device);
            let mut rng = SeededRng::new(9);
            let (b, n) = (2, 10);
            let mut tensor = |dim: usize| {
                let data = TensorData::new(rng.normal_vec(b * n * dim, 1.0), [b, n, dim]);
                Tensor::<3>::from_data(data, device)
            };
            let audio = tensor(5);
            let context = model.audio_context(audio, &[true, false]);
            let out = model.denoise(tensor(6), &[10, 700], &context).unwrap();
            assert_eq!(out.is_tracked(), device.is_autodiff());
            values(out)
        };
        let (off, on) = (run(&Device::flex()), run(&Device::flex().autodiff()));
        let max = max_difference(&off, &on);
        assert!(max < 1e-5, "max difference {max}");
    }

    #[test]
    fn any_length_works_and_mismatched_lengths_are_errors() {
        let device = Device::flex();
        let model = small().init(&device);
        for n in [1, 17, 48, 100] {
            let audio = Tensor::<3>::zeros([3, n, 5], &device);
            let ctx = model.audio_context(audio, &[true, false, true]);
            let out = model
                .denoise(Tensor::zeros([3, n, 6], &device), &[0, 10, 999], &ctx)
                .unwrap();
            assert_eq!(out.dims(), [3, n, 6]);
        }
        let ctx = model.audio_context(Tensor::zeros([1, 48, 5], &device), &[true]);
        let err = model
            .denoise(Tensor::zeros([1, 47, 6], &device), &[3], &ctx)
            .unwrap_err();
        assert!(
            err.to_string()
                .contains("one audio frame per expression frame"),
            "{err}"
        );
    }

    #[test]
    fn null_condition_ignores_the_audio() {
        let device = Device::flex();
        device.seed(5);
        let model = small().init(&device);
        let x = Tensor::<3>::random([1, 9, 6], burn::tensor::Distribution::Default, &device);
        let run = |audio: Tensor<3>, keep: bool| {
            values(
                model
                    .denoise(x.clone(), &[200], &model.audio_context(audio, &[keep]))
                    .unwrap(),
            )
        };
        let a1 = Tensor::<3>::random([1, 9, 5], burn::tensor::Distribution::Default, &device);
        let a2 = Tensor::<3>::random([1, 9, 5], burn::tensor::Distribution::Default, &device);
        assert_eq!(run(a1.clone(), false), run(a2.clone(), false));
        assert_ne!(run(a1, true), run(a2, true));
    }

    #[test]
    fn seeded_weights_do_not_depend_on_the_device_generator() {
        let device = Device::flex();
        device.seed(1);
        let a = named_params(&small().init_seeded(7, &device));
        device.seed(2);
        let b = named_params(&small().init_seeded(7, &device));
        assert_eq!(a, b);
        assert_ne!(a, named_params(&small().init_seeded(8, &device)));
        // Linear weights within +-1/sqrt(fan_in); LayerNorm starts as the identity.
        let w = &a["blocks.0.feed_forward.outer.weight"];
        let bound = 1.0 / (32f32).sqrt();
        assert!(
            w.data.iter().all(|v| v.abs() <= bound) && w.data.iter().any(|v| v.abs() > 0.5 * bound)
        );
        assert!(a["blocks.1.norm_ff.gamma"].data.iter().all(|&v| v == 1.0));
        assert!(a["null_audio"].data.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn timestep_embedding_interleaves_sin_and_cos() {
        let e = values(timestep_embedding(&[0, 7], 8, &Device::flex()));
        assert_eq!(&e[..8], &[0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        let f = 10000f64.powf(2.0 * 1.0 / 8.0);
        assert!((e[8 + 2] as f64 - (7.0 / f).sin()).abs() < 1e-6);
        assert!((e[8 + 3] as f64 - (7.0 / f).cos()).abs() < 1e-6);
    }
}
