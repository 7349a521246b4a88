//! wav2vec 2.0 (`transformers.Wav2Vec2Model`) in Burn, inference path.
//!
//! Follows [transformers](https://github.com/huggingface/transformers) v5.27.1,
//! `src/transformers/models/wav2vec2/modeling_wav2vec2.py`.
//!
//! Module and field names follow the Hugging Face state dict, so the loader's key for every
//! parameter is its path here (see `loader.rs`).

use burn::module::Param;
use burn::nn::conv::Conv1d;
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use facetalk_kernels::LinearRows;
use facetalk_kernels::activation::gelu;
use facetalk_kernels::attention::attention;

use super::config::Wav2Vec2Config;
use super::interpolate::interpolation_taps;

/// Per-channel statistics of the first conv layer's output over the whole utterance: the
/// GroupNorm(C, C) of wav2vec2-base normalises each channel over time, a global quantity that
/// chunked evaluation must compute before it can normalise any chunk.
#[derive(Debug, Clone)]
pub struct ChannelStats {
    pub count: f64,
    pub mean: Vec<f64>,
    /// Sum of squared deviations from the mean (Chan et al.'s M2).
    pub m2: Vec<f64>,
}

impl ChannelStats {
    /// Statistics of one chunk `h` [1, C, L].
    pub fn of(h: &Tensor<3>) -> Self {
        let [_, _, len] = h.dims();
        let mean_t = h.clone().mean_dim(2);
        let m2_t = (h.clone() - mean_t.clone()).powi_scalar(2).sum_dim(2);
        let host = |t: Tensor<3>| -> Vec<f64> {
            t.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32 after convert")
                .into_iter()
                .map(f64::from)
                .collect()
        };
        Self {
            count: len as f64,
            mean: host(mean_t),
            m2: host(m2_t),
        }
    }

    /// Statistics of one chunk `h` [L, C] (channels-last, on the host), in f64.
    pub fn of_rows(h: &[f32], channels: usize) -> Self {
        let len = h.len() / channels.max(1);
        let mut mean = vec![0.0f64; channels];
        for row in h.chunks_exact(channels) {
            mean.iter_mut()
                .zip(row)
                .for_each(|(m, &v)| *m += f64::from(v));
        }
        mean.iter_mut().for_each(|m| *m /= len.max(1) as f64);
        let mut m2 = vec![0.0f64; channels];
        for row in h.chunks_exact(channels) {
            for ((s, &m), &v) in m2.iter_mut().zip(&mean).zip(row) {
                *s += (f64::from(v) - m).powi(2);
            }
        }
        Self {
            count: len as f64,
            mean,
            m2,
        }
    }

    /// Chan's parallel combination: exact for any split of the time axis.
    pub fn merge(self, other: Self) -> Self {
        if self.count == 0.0 {
            return other;
        }
        let n = self.count + other.count;
        let (mut mean, mut m2) = (self.mean, self.m2);
        for c in 0..mean.len() {
            let delta = other.mean[c] - mean[c];
            mean[c] += delta * other.count / n;
            m2[c] += other.m2[c] + delta * delta * self.count * other.count / n;
        }
        Self { count: n, mean, m2 }
    }
}

/// Affine part of the feature encoder's GroupNorm (`conv_layers.0.layer_norm`).
#[derive(Module, Debug)]
pub struct GroupNormAffine {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
    pub epsilon: f64,
}

impl GroupNormAffine {
    fn forward(&self, h: Tensor<3>, stats: &ChannelStats) -> Tensor<3> {
        let device = h.device();
        let channels = stats.mean.len();
        let column = |v: Vec<f32>| {
            Tensor::<1>::from_data(TensorData::new(v, [channels]), &device)
                .reshape([1, channels, 1])
        };
        // Biased variance, as torch's GroupNorm.
        let mean = column(stats.mean.iter().map(|&m| m as f32).collect());
        let inv_std = column(
            stats
                .m2
                .iter()
                .map(|&m2| (1.0 / (m2 / stats.count + self.epsilon).sqrt()) as f32)
                .collect(),
        );
        self.affine(h - mean, inv_std)
    }

    /// Normalises each example of a batch [B, C, L] over its own time axis, on the tape: the
    /// training path, where the statistics are part of the function being differentiated.
    fn forward_batch(&self, h: Tensor<3>) -> Tensor<3> {
        let centred = h.clone() - h.mean_dim(2);
        let var = centred.clone().powi_scalar(2).mean_dim(2);
        let inv_std = (var + self.epsilon).sqrt().recip();
        self.affine(centred, inv_std)
    }

    fn affine(&self, centred: Tensor<3>, inv_std: Tensor<3>) -> Tensor<3> {
        let channels = self.weight.dims()[0];
        let gamma = self.weight.val().reshape([1, channels, 1]);
        let beta = self.bias.val().reshape([1, channels, 1]);
        centred * inv_std * gamma + beta
    }
}

/// Where the first layer's GroupNorm statistics come from.
#[derive(Clone, Copy)]
enum GroupStats<'a> {
    /// Utterance-wide statistics computed beforehand (chunked inference).
    Given(&'a ChannelStats),
    /// This chunk's statistics, in f64 on the host (single-pass inference).
    Host,
    /// Each example's statistics on the tape (training).
    Tape,
}

/// `feature_extractor`: the temporal convolutions on the raw waveform.
#[derive(Module, Debug)]
pub struct FeatureEncoder {
    pub conv_layers: Vec<Conv1d>,
    /// `feat_extract_norm = "group"`: GroupNorm after the first conv only.
    pub group_norm: Option<GroupNormAffine>,
    /// `feat_extract_norm = "layer"`: LayerNorm over channels after every conv.
    pub layer_norms: Vec<LayerNorm>,
}

impl FeatureEncoder {
    /// The first convolution before its norm: [1, 1, S] -> [1, C, L0].
    pub fn first_conv(&self, wave: Tensor<3>) -> Tensor<3> {
        self.conv_layers[0].forward(wave)
    }

    /// The whole encoder on one chunk of waveform [1, 1, S] -> [1, C, T].
    /// `stats` are the utterance-wide GroupNorm statistics (ignored by the "layer" variant).
    pub fn forward(&self, wave: Tensor<3>, stats: Option<&ChannelStats>) -> Tensor<3> {
        let norm = match stats {
            Some(stats) => GroupStats::Given(stats),
            None => GroupStats::Host,
        };
        self.forward_with(wave, norm)
    }

    /// A batch of whole clips [B, 1, S] -> [B, C, T], each normalised by its own statistics
    /// computed on the tape (training).
    pub fn forward_batch(&self, wave: Tensor<3>) -> Tensor<3> {
        self.forward_with(wave, GroupStats::Tape)
    }

    fn forward_with(&self, wave: Tensor<3>, norm: GroupStats) -> Tensor<3> {
        let mut h = self.first_conv(wave);
        for (i, conv) in self.conv_layers.iter().enumerate() {
            if i > 0 {
                h = conv.forward(h);
            }
            if let Some(ln) = self.layer_norms.get(i) {
                h = ln.forward(h.swap_dims(1, 2)).swap_dims(1, 2);
            } else if i == 0
                && let Some(gn) = &self.group_norm
            {
                h = match norm {
                    GroupStats::Given(stats) => gn.forward(h, stats),
                    GroupStats::Host => {
                        let own = ChannelStats::of(&h);
                        gn.forward(h, &own)
                    }
                    GroupStats::Tape => gn.forward_batch(h),
                };
            }
            h = gelu(h);
        }
        h
    }
}

/// `feature_projection`: LayerNorm then Linear, per frame.
#[derive(Module, Debug)]
pub struct FeatureProjection {
    pub layer_norm: LayerNorm,
    pub projection: Linear,
}

impl FeatureProjection {
    /// Returns `(hidden, extract_features)`: the projected frames and the LayerNorm-ed features
    /// (HF v5's `extract_features`).
    pub fn forward(&self, features: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        let normed = self.layer_norm.forward(features);
        (self.projection.forward_rows(normed.clone()), normed)
    }
}

/// `encoder.pos_conv_embed`: grouped convolution over time, weight norm folded at load.
#[derive(Module, Debug)]
pub struct PositionalConvEmbedding {
    pub conv: Conv1d,
}

impl PositionalConvEmbedding {
    pub fn forward(&self, h: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = h.dims();
        // Padding k/2 on both sides gives T + 1 frames for an even kernel; HF's SamePad drops
        // the last one, then applies GELU.
        let p = self
            .conv
            .forward(h.swap_dims(1, 2))
            .slice([0..b, 0..d, 0..t]);
        gelu(p).swap_dims(1, 2)
    }
}

#[derive(Module, Debug)]
pub struct SelfAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub out_proj: Linear,
    pub num_heads: usize,
}

impl SelfAttention {
    pub fn forward(&self, h: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = h.dims();
        let heads = |x: Tensor<3>| {
            x.reshape([b, t, self.num_heads, d / self.num_heads])
                .swap_dims(1, 2)
        };
        let q = heads(self.q_proj.forward_rows(h.clone()));
        let k = heads(self.k_proj.forward_rows(h.clone()));
        let v = heads(self.v_proj.forward_rows(h));
        // softmax(q k^T / sqrt(head_dim)) v, no mask (base is used without attention masks).
        let context = attention(q, k, v, None, false);
        self.out_proj
            .forward_rows(context.swap_dims(1, 2).reshape([b, t, d]))
    }
}

#[derive(Module, Debug)]
pub struct FeedForward {
    pub intermediate_dense: Linear,
    pub output_dense: Linear,
}

impl FeedForward {
    pub fn forward(&self, h: Tensor<3>) -> Tensor<3> {
        self.output_dense
            .forward_rows(gelu(self.intermediate_dense.forward_rows(h)))
    }
}

#[derive(Module, Debug)]
pub struct EncoderLayer {
    pub attention: SelfAttention,
    pub layer_norm: LayerNorm,
    pub feed_forward: FeedForward,
    pub final_layer_norm: LayerNorm,
}

impl EncoderLayer {
    /// Post-LN layer of wav2vec2-base.
    pub fn forward_post_ln(&self, h: Tensor<3>) -> Tensor<3> {
        let h = self
            .layer_norm
            .forward(h.clone() + self.attention.forward(h));
        self.final_layer_norm
            .forward(h.clone() + self.feed_forward.forward(h))
    }

    /// Pre-LN ("stable layer norm") layer of wav2vec2-large.
    pub fn forward_pre_ln(&self, h: Tensor<3>) -> Tensor<3> {
        let h = h.clone() + self.attention.forward(self.layer_norm.forward(h));
        h.clone() + self.feed_forward.forward(self.final_layer_norm.forward(h))
    }
}

#[derive(Module, Debug)]
pub struct Encoder {
    pub pos_conv_embed: PositionalConvEmbedding,
    pub layer_norm: LayerNorm,
    pub layers: Vec<EncoderLayer>,
    pub stable_layer_norm: bool,
}

impl Encoder {
    /// Projected frames [1, T, H] -> hidden states [1, T, H].
    pub fn forward(&self, h: Tensor<3>) -> Tensor<3> {
        let h = h.clone() + self.pos_conv_embed.forward(h);
        if self.stable_layer_norm {
            let h = self
                .layers
                .iter()
                .fold(h, |h, layer| layer.forward_pre_ln(h));
            self.layer_norm.forward(h)
        } else {
            let h = self.layer_norm.forward(h);
            self.layers
                .iter()
                .fold(h, |h, layer| layer.forward_post_ln(h))
        }
    }
}

/// The whole model. Build it with [`super::loader::load`] (Hugging Face weights) or
/// [`super::loader::random`] (benchmarks, demo assets).
#[derive(Module, Debug)]
pub struct Wav2Vec2Model {
    pub feature_extractor: FeatureEncoder,
    pub feature_projection: FeatureProjection,
    pub encoder: Encoder,
}

impl Wav2Vec2Model {
    /// Single pass at the native rate: normalised waveform [1, S] -> last hidden state [1, T, H].
    pub fn forward(&self, input_values: Tensor<2>) -> Tensor<3> {
        let features = self
            .feature_extractor
            .forward(input_values.unsqueeze_dim(1), None)
            .swap_dims(1, 2);
        let (hidden, _) = self.feature_projection.forward(features);
        self.encoder.forward(hidden)
    }

    /// A batch of normalised clips of equal length [B, S] -> last hidden states [B, T, H],
    /// differentiable in every parameter (no attention mask: the clips are not padded).
    pub fn forward_batch(&self, input_values: Tensor<2>) -> Tensor<3> {
        self.forward_batch_at(input_values, None)
    }

    /// [`Self::forward_batch`] with the conv features interpolated to `frames` frames before
    /// the projection, as [`super::Wav2Vec2::encode`] places the resampling (FaceFormer): the
    /// encoder trained at the frame rate the diffusion model reads. `None`: native frames.
    pub fn forward_batch_at(&self, input_values: Tensor<2>, frames: Option<usize>) -> Tensor<3> {
        let mut features = self
            .feature_extractor
            .forward_batch(input_values.unsqueeze_dim(1))
            .swap_dims(1, 2);
        if let Some(n_out) = frames {
            let t_in = features.dims()[1];
            let mut weights = vec![0.0f32; n_out * t_in];
            for j in 0..n_out {
                let (i0, i1, a) = interpolation_taps(j, t_in, n_out);
                weights[j * t_in + i0] += 1.0 - a;
                weights[j * t_in + i1] += a;
            }
            let device = features.device();
            let map = Tensor::<2>::from_data(TensorData::new(weights, [n_out, t_in]), &device);
            features = map.unsqueeze_dim::<3>(0).matmul(features);
        }
        let (hidden, _) = self.feature_projection.forward(features);
        self.encoder.forward(hidden)
    }
}

/// Per-utterance input normalisation of `Wav2Vec2FeatureExtractor` (`do_normalize=True`):
/// (x - mean) / sqrt(var + 1e-7), biased variance.
pub fn normalize_waveform(samples: &[f32]) -> Vec<f32> {
    let n = samples.len().max(1) as f64;
    let mean = samples.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = samples
        .iter()
        .map(|&x| (x as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    let inv = 1.0 / (var + 1e-7).sqrt();
    samples
        .iter()
        .map(|&x| ((x as f64 - mean) * inv) as f32)
        .collect()
}

impl Wav2Vec2Config {
    /// Parameter count implied by the config (the HF model's, without `masked_spec_embed`).
    pub fn num_params(&self) -> usize {
        let h = self.hidden_size;
        let mut n = 0;
        let mut cin = 1;
        for (i, (&c, &k)) in self.conv_dim.iter().zip(&self.conv_kernel).enumerate() {
            n += c * cin * k + if self.conv_bias { c } else { 0 };
            let normed = match self.feat_extract_norm {
                super::config::FeatExtractNorm::Group => i == 0,
                super::config::FeatExtractNorm::Layer => true,
            };
            if normed {
                n += 2 * c;
            }
            cin = c;
        }
        n += 2 * cin + cin * h + h; // feature_projection
        let g = self.num_conv_pos_embedding_groups;
        n += h * (h / g) * self.num_conv_pos_embeddings + h; // pos conv (folded weight) + bias
        n += 2 * h; // encoder.layer_norm
        let f = self.intermediate_size;
        n += self.num_hidden_layers * (4 * (h * h + h) + 2 * h + h * f + f + f * h + h + 2 * h);
        n
    }

    /// Multiply-adds x 2 of one forward pass over `samples` input samples producing `frames`
    /// encoder frames (convolutions, projection, pos conv, attention and FFN matmuls).
    pub fn flops(&self, samples: usize, frames: usize) -> f64 {
        let mut flops = 0.0;
        let (mut len, mut cin) = (samples, 1);
        for ((&c, &k), &s) in self
            .conv_dim
            .iter()
            .zip(&self.conv_kernel)
            .zip(&self.conv_stride)
        {
            len = if len < k { 0 } else { (len - k) / s + 1 };
            flops += 2.0 * (len * c * cin * k) as f64;
            cin = c;
        }
        let (t, h, f) = (
            frames as f64,
            self.hidden_size as f64,
            self.intermediate_size as f64,
        );
        flops += 2.0 * t * cin as f64 * h;
        let g = self.num_conv_pos_embedding_groups as f64;
        flops += 2.0 * t * h * (h / g) * self.num_conv_pos_embeddings as f64;
        let per_layer = 2.0 * t * (4.0 * h * h + 2.0 * h * f) + 2.0 * 2.0 * t * t * h;
        flops + self.num_hidden_layers as f64 * per_layer
    }
}
