//! The feature encoder on the host, channels-last, for inference on the CPU.
//!
//! In a [T, C] layout the input of output frame t of a convolution with kernel k and stride s
//! is the k C contiguous values from row s t, so a layer is one gemm of a view of its input
//! (rows of k C values, s C apart, overlapping) by the weight laid out as [k C_in, C_out]: no
//! im2col copy and one large product per layer, where flex's tiled im2col (and per-tap products
//! over a [C, T] layout, whose time axis is strided) ran wav2vec 2.0's convolutions at about
//! half the gemm rate. GroupNorm statistics are per channel over time, in f64.
//!
//! The feature projection and the transformer layers run the same way ([`HostEncoder`]): each
//! linear layer one gemm onto its bias, query, key and value as one product whose columns each
//! head reads in place, LayerNorm and residuals in place, no per-op buffers. The positional
//! convolution (16 groups, kernel 128, padded) is one gemm per group over that group's channels
//! copied out with their padding: flex ran it at about 9 GFLOP/s, a fifth of the encoder's time.

use facetalk_kernels::Precision;
use facetalk_kernels::host::{HostLayerNorm, HostLinear, Parallelism};
use facetalk_kernels::simd_math;
use rayon::prelude::*;

use burn::nn::LayerNorm;
use burn::prelude::*;
use facetalk_kernels::attention::{Rows, RowsMut, head_attention};

use super::config::Wav2Vec2Config;
use super::model::{ChannelStats, EncoderLayer, FeatureEncoder, Wav2Vec2Model};

/// A Conv1d weight [C_out, C_in, k] as the product's [k C_in, C_out]: row j C_in + c holds tap
/// j of input channel c.
fn taps_major(w: &[f32], c_out: usize, c_in: usize, k: usize) -> Vec<f32> {
    let mut weight = vec![0.0; k * c_in * c_out];
    for o in 0..c_out {
        for c in 0..c_in {
            for j in 0..k {
                weight[(j * c_in + c) * c_out + o] = w[(o * c_in + c) * k + j];
            }
        }
    }
    weight
}

/// One convolution: kernel, stride and the product [k C_in] -> C_out.
#[derive(Debug)]
struct HostConv {
    kernel: usize,
    stride: usize,
    channels_in: usize,
    product: HostLinear,
}

impl HostConv {
    /// `x` [L, C_in] -> [T, C_out], T = (L - k) / s + 1 (L >= k).
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let len = x.len() / self.channels_in;
        let frames = (len - self.kernel) / self.stride + 1;
        let mut out = vec![0.0; frames * self.product.outputs()];
        self.product.forward_strided(
            x,
            frames,
            self.stride * self.channels_in,
            &mut out,
            Parallelism::Rayon(rayon::current_num_threads()),
        );
        out
    }
}

/// The GroupNorm(C, C) affine parameters of the first layer.
#[derive(Debug)]
struct HostGroupNorm {
    weight: Vec<f32>,
    bias: Vec<f32>,
    epsilon: f64,
}

/// A [`FeatureEncoder`]'s parameters on the host.
#[derive(Debug)]
pub struct HostFeatureEncoder {
    convs: Vec<HostConv>,
    group_norm: Option<HostGroupNorm>,
    layer_norms: Vec<HostLayerNorm>,
}

impl HostFeatureEncoder {
    /// A copy of `encoder`'s parameters, laid out for channels-last products in `precision`.
    pub fn new(encoder: &FeatureEncoder, config: &Wav2Vec2Config, precision: Precision) -> Self {
        let host = |t: Tensor<1>| facetalk_tensor::HostTensor::from_tensor(t).data;
        let convs = encoder
            .conv_layers
            .iter()
            .map(|conv| {
                let [c_out, c_in, k] = conv.weight.dims();
                let w = facetalk_tensor::HostTensor::from_tensor(conv.weight.val());
                let weight = taps_major(&w.data, c_out, c_in, k);
                let bias = conv.bias.as_ref().map(|b| host(b.val()));
                HostConv {
                    kernel: k,
                    stride: conv.stride,
                    channels_in: c_in,
                    product: HostLinear::new(k * c_in, c_out, weight, bias)
                        .with_precision(precision),
                }
            })
            .collect();
        Self {
            convs,
            group_norm: encoder.group_norm.as_ref().map(|g| HostGroupNorm {
                weight: host(g.weight.val()),
                bias: host(g.bias.val()),
                epsilon: g.epsilon,
            }),
            layer_norms: encoder
                .layer_norms
                .iter()
                .map(|n| HostLayerNorm::from_layer_norm(n, config.layer_norm_eps))
                .collect(),
        }
    }

    /// Output channels.
    pub fn channels(&self) -> usize {
        self.convs.last().map_or(0, |c| c.product.outputs())
    }

    /// The first convolution before its norm: waveform [S] -> [L0, C].
    pub fn first_conv(&self, wave: &[f32]) -> Vec<f32> {
        self.convs[0].forward(wave)
    }

    /// The whole encoder on one chunk of waveform [S] -> [T, C]; `stats` are the utterance's
    /// GroupNorm statistics (None: this chunk's own).
    pub fn forward(&self, wave: &[f32], stats: Option<&ChannelStats>) -> Vec<f32> {
        let mut h = self.first_conv(wave);
        for (i, conv) in self.convs.iter().enumerate() {
            if i > 0 {
                h = conv.forward(&h);
            }
            let channels = conv.product.outputs();
            if let Some(norm) = self.layer_norms.get(i) {
                let mut normed = vec![0.0; h.len()];
                norm.forward(&h, &mut normed);
                h = normed;
            } else if i == 0
                && let Some(gn) = &self.group_norm
            {
                let own;
                let stats = match stats {
                    Some(stats) => stats,
                    None => {
                        own = ChannelStats::of_rows(&h, channels);
                        &own
                    }
                };
                gn.apply(&mut h, stats);
            }
            h.par_chunks_mut(1 << 14).for_each(simd_math::gelu);
        }
        h
    }
}

impl HostGroupNorm {
    /// (h - mean) inv_std gamma + beta per channel of `h` [L, C], in GroupNormAffine's order.
    fn apply(&self, h: &mut [f32], stats: &ChannelStats) {
        let mean: Vec<f32> = stats.mean.iter().map(|&m| m as f32).collect();
        let inv_std: Vec<f32> = stats
            .m2
            .iter()
            .map(|&m2| (1.0 / (m2 / stats.count + self.epsilon).sqrt()) as f32)
            .collect();
        let c = mean.len();
        h.par_chunks_mut(c * 256).for_each(|rows| {
            for row in rows.chunks_exact_mut(c) {
                for j in 0..c {
                    row[j] = (row[j] - mean[j]) * inv_std[j] * self.weight[j] + self.bias[j];
                }
            }
        });
    }
}

/// One post-LN or pre-LN transformer layer's parameters on the host.
#[derive(Debug)]
struct HostEncoderLayer {
    /// [W_q | W_k | W_v]: H -> 3H.
    query_key_value: HostLinear,
    attention_output: HostLinear,
    layer_norm: HostLayerNorm,
    ff_inner: HostLinear,
    ff_outer: HostLinear,
    final_layer_norm: HostLayerNorm,
}

/// The grouped positional convolution (`encoder.pos_conv_embed`), then GELU.
#[derive(Debug)]
struct HostPositionalConv {
    kernel: usize,
    /// Per group: [k C_g] -> C_g, row j C_g + c holding tap j of the group's channel c.
    groups: Vec<HostLinear>,
}

impl HostPositionalConv {
    fn new(conv: &burn::nn::conv::Conv1d, precision: Precision) -> Self {
        let [channels, per_group, kernel] = conv.weight.dims();
        let w = facetalk_tensor::HostTensor::from_tensor(conv.weight.val()).data;
        let bias = conv
            .bias
            .as_ref()
            .map(|b| facetalk_tensor::HostTensor::from_tensor(b.val()).data);
        let groups = (0..channels / per_group)
            .map(|g| {
                let group = per_group * per_group * kernel;
                let weight =
                    taps_major(&w[g * group..(g + 1) * group], per_group, per_group, kernel);
                let bias = bias
                    .as_ref()
                    .map(|b| b[g * per_group..(g + 1) * per_group].to_vec());
                HostLinear::new(kernel * per_group, per_group, weight, bias)
                    .with_precision(precision)
            })
            .collect();
        Self { kernel, groups }
    }

    /// GELU(conv(h)) for `h` [T, H], padded by k / 2 on both sides and cut to T frames (HF's
    /// SamePad for an even kernel).
    fn forward(&self, h: &[f32], frames: usize) -> Vec<f32> {
        let per_group = self.groups[0].outputs();
        let width = per_group * self.groups.len();
        let pad = self.kernel / 2;
        let outputs: Vec<Vec<f32>> = self
            .groups
            .par_iter()
            .enumerate()
            .map(|(g, product)| {
                let mut padded = vec![0.0; (frames + 2 * pad) * per_group];
                for t in 0..frames {
                    padded[(t + pad) * per_group..(t + pad + 1) * per_group].copy_from_slice(
                        &h[t * width + g * per_group..t * width + (g + 1) * per_group],
                    );
                }
                let mut out = vec![0.0; frames * per_group];
                product.forward_strided(&padded, frames, per_group, &mut out, Parallelism::None);
                out
            })
            .collect();
        let mut out = vec![0.0; frames * width];
        for (g, part) in outputs.iter().enumerate() {
            for (t, row) in part.chunks_exact(per_group).enumerate() {
                out[t * width + g * per_group..t * width + (g + 1) * per_group]
                    .copy_from_slice(row);
            }
        }
        out.par_chunks_mut(1 << 14).for_each(simd_math::gelu);
        out
    }
}

/// The feature projection and the transformer encoder of a [`Wav2Vec2Model`] on the host.
#[derive(Debug)]
pub struct HostEncoder {
    projection_norm: HostLayerNorm,
    projection: HostLinear,
    positional: HostPositionalConv,
    encoder_norm: HostLayerNorm,
    layers: Vec<HostEncoderLayer>,
    stable_layer_norm: bool,
    heads: usize,
}

/// Buffers of one pass, reused across layers.
struct Scratch {
    normed: Vec<f32>,
    query_key_value: Vec<f32>,
    context: Vec<f32>,
    sublayer: Vec<f32>,
    ff: Vec<f32>,
}

impl HostEncoder {
    /// A copy of `model`'s projection and encoder parameters, its products in `precision`
    /// (attention itself stays f32).
    pub fn new(model: &Wav2Vec2Model, config: &Wav2Vec2Config, precision: Precision) -> Self {
        let norm = |n: &LayerNorm| HostLayerNorm::from_layer_norm(n, config.layer_norm_eps);
        let linear = |l: &burn::nn::Linear| HostLinear::from_linear(l).with_precision(precision);
        let layer = |l: &EncoderLayer| HostEncoderLayer {
            query_key_value: HostLinear::side_by_side(&[
                HostLinear::from_linear(&l.attention.q_proj),
                HostLinear::from_linear(&l.attention.k_proj),
                HostLinear::from_linear(&l.attention.v_proj),
            ])
            .with_precision(precision),
            attention_output: linear(&l.attention.out_proj),
            layer_norm: norm(&l.layer_norm),
            ff_inner: linear(&l.feed_forward.intermediate_dense),
            ff_outer: linear(&l.feed_forward.output_dense),
            final_layer_norm: norm(&l.final_layer_norm),
        };
        let encoder = &model.encoder;
        Self {
            projection_norm: norm(&model.feature_projection.layer_norm),
            projection: linear(&model.feature_projection.projection),
            positional: HostPositionalConv::new(&encoder.pos_conv_embed.conv, precision),
            encoder_norm: norm(&encoder.layer_norm),
            layers: encoder.layers.iter().map(layer).collect(),
            stable_layer_norm: encoder.stable_layer_norm,
            heads: config.num_attention_heads,
        }
    }

    /// Conv features [T, C] -> last hidden state [T, H].
    pub fn forward(&self, features: &[f32]) -> Vec<f32> {
        let parallelism = Parallelism::Rayon(rayon::current_num_threads());
        let frames = features.len() / self.projection.inputs();
        let mut normed = vec![0.0; features.len()];
        self.projection_norm.forward(features, &mut normed);
        let mut h = self.projection.forward_vec(&normed, parallelism);
        let positional = self.positional.forward(&h, frames);
        add(&mut h, &positional);

        let ff_width = self.layers.first().map_or(0, |l| l.ff_inner.outputs());
        let mut s = Scratch {
            normed: vec![0.0; h.len()],
            query_key_value: vec![0.0; 3 * h.len()],
            context: vec![0.0; h.len()],
            sublayer: vec![0.0; h.len()],
            ff: vec![0.0; frames * ff_width],
        };
        if !self.stable_layer_norm {
            self.encoder_norm.forward(&h, &mut s.normed);
            std::mem::swap(&mut h, &mut s.normed);
        }
        for layer in &self.layers {
            if self.stable_layer_norm {
                // h += attn(LN(h)); h += FF(LN_final(h))
                layer.layer_norm.forward(&h, &mut s.normed);
                self.attention(layer, &mut s, frames, parallelism);
                add(&mut h, &s.sublayer);
                layer.final_layer_norm.forward(&h, &mut s.normed);
                feed_forward(layer, &mut s, parallelism);
                add(&mut h, &s.sublayer);
            } else {
                // h = LN(h + attn(h)); h = LN_final(h + FF(h))
                s.normed.copy_from_slice(&h);
                self.attention(layer, &mut s, frames, parallelism);
                add(&mut h, &s.sublayer);
                layer.layer_norm.forward(&h, &mut s.normed);
                feed_forward(layer, &mut s, parallelism);
                add(&mut s.sublayer, &s.normed);
                layer.final_layer_norm.forward(&s.sublayer, &mut h);
            }
        }
        if self.stable_layer_norm {
            self.encoder_norm.forward(&h, &mut s.normed);
            std::mem::swap(&mut h, &mut s.normed);
        }
        h
    }

    /// `s.sublayer` = self-attention of `s.normed` [T, H] (no mask).
    fn attention(
        &self,
        layer: &HostEncoderLayer,
        s: &mut Scratch,
        frames: usize,
        parallelism: Parallelism,
    ) {
        layer
            .query_key_value
            .forward(&s.normed, &mut s.query_key_value, parallelism);
        let d = layer.attention_output.inputs();
        let dh = d / self.heads;
        let qkv = &s.query_key_value;
        let contexts: Vec<Vec<f32>> = (0..self.heads)
            .into_par_iter()
            .map_init(Vec::new, |scores, head| {
                let columns =
                    |offset: usize| Rows::new(&qkv[offset + head * dh..], frames, dh, 3 * d);
                let mut out = vec![0.0; frames * dh];
                head_attention(
                    columns(0),
                    columns(d),
                    columns(2 * d),
                    None,
                    false,
                    scores,
                    RowsMut::packed(&mut out, dh),
                );
                out
            })
            .collect();
        for (head, context) in contexts.iter().enumerate() {
            for (t, row) in context.chunks_exact(dh).enumerate() {
                s.context[t * d + head * dh..t * d + (head + 1) * dh].copy_from_slice(row);
            }
        }
        layer
            .attention_output
            .forward(&s.context, &mut s.sublayer, parallelism);
    }
}

/// `s.sublayer` = FF(`s.normed`): Linear, GELU, Linear.
fn feed_forward(layer: &HostEncoderLayer, s: &mut Scratch, parallelism: Parallelism) {
    layer.ff_inner.forward(&s.normed, &mut s.ff, parallelism);
    s.ff.par_chunks_mut(1 << 14).for_each(simd_math::gelu);
    layer.ff_outer.forward(&s.ff, &mut s.sublayer, parallelism);
}

/// x += y.
fn add(x: &mut [f32], y: &[f32]) {
    x.iter_mut().zip(y).for_each(|(x, y)| *x += y);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wav2vec2::config::FeatExtractNorm;
    use crate::wav2vec2::loader;
    use facetalk_tensor::HostTensor;

    /// The host encoder against the Burn one on random weights (biased convolutions), both
    /// norm variants, with its own and with given GroupNorm statistics.
    #[test]
    fn host_feature_encoder_equals_the_burn_encoder() {
        let device = Device::flex();
        let wave: Vec<f32> = (0..5_000)
            .map(|i| (i as f32 * 0.031).sin() + 0.3 * (i as f32 * 0.17).cos())
            .collect();
        for norm in [FeatExtractNorm::Group, FeatExtractNorm::Layer] {
            let config = Wav2Vec2Config {
                conv_dim: vec![24, 24, 24, 24, 24, 24, 32],
                conv_bias: true,
                feat_extract_norm: norm,
                hidden_size: 16,
                num_hidden_layers: 1,
                num_attention_heads: 2,
                intermediate_size: 32,
                num_conv_pos_embeddings: 16,
                num_conv_pos_embedding_groups: 4,
                ..Wav2Vec2Config::base()
            };
            let (model, _) = loader::random(&config, 7, &device);
            let fe = &model.feature_extractor;
            let host = HostFeatureEncoder::new(fe, &config, Precision::F32);
            let tensor =
                Tensor::<3>::from_data(TensorData::new(wave.clone(), [1, 1, 5_000]), &device);
            let stats = ChannelStats::of(&fe.first_conv(tensor.clone()));
            for given in [None, Some(&stats)] {
                let burn = fe.forward(tensor.clone(), given);
                let expected = HostTensor::from_tensor(burn.squeeze_dim::<2>(0).transpose());
                let ours = host.forward(&wave, given);
                assert_eq!(ours.len(), expected.data.len());
                assert_eq!(expected.shape[1], host.channels());
                let max = ours
                    .iter()
                    .zip(&expected.data)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    max < 1e-5,
                    "{norm:?}, stats given {}: {max}",
                    given.is_some()
                );
            }
        }
    }

    /// The host projection and transformer against Burn's, post-LN (base) and pre-LN (large).
    #[test]
    fn host_encoder_equals_the_burn_encoder() {
        let device = Device::flex();
        for stable_layer_norm in [false, true] {
            let config = Wav2Vec2Config {
                conv_dim: vec![24; 7],
                hidden_size: 16,
                num_hidden_layers: 2,
                num_attention_heads: 2,
                intermediate_size: 32,
                num_conv_pos_embeddings: 16,
                num_conv_pos_embedding_groups: 4,
                do_stable_layer_norm: stable_layer_norm,
                ..Wav2Vec2Config::base()
            };
            let (model, _) = loader::random(&config, 8, &device);
            let frames = 37;
            let features: Vec<f32> = (0..frames * 24).map(|i| (i as f32 * 0.29).sin()).collect();
            let tensor =
                Tensor::<3>::from_data(TensorData::new(features.clone(), [1, frames, 24]), &device);
            let (hidden, _) = model.feature_projection.forward(tensor);
            let expected = HostTensor::from_tensor(model.encoder.forward(hidden)).data;
            let ours = HostEncoder::new(&model, &config, Precision::F32).forward(&features);
            assert_eq!(ours.len(), expected.len());
            let max = ours
                .iter()
                .zip(&expected)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(max < 1e-5, "stable layer norm {stable_layer_norm}: {max}");
        }
    }
}
