//! Builds [`Wav2Vec2Model`] from a Hugging Face checkpoint folder, or from seeded random values.
//!
//! The builder asks for every parameter by its Hugging Face key (`encoder.layers.3.attention
//! .q_proj.weight`, ...) with the shape the config implies. Reading the file:
//! - a `wav2vec2.` prefix (the `Wav2Vec2ForCTC` hub checkpoints) is stripped;
//! - keys outside `feature_extractor.`, `feature_projection.` and `encoder.` (`lm_head.*`,
//!   `masked_spec_embed`, quantizer and `project_*` pretraining heads) are ignored;
//! - the pos-conv weight norm is accepted as `weight_g`/`weight_v` or
//!   `parametrizations.weight.original0/1`, and folded into a plain weight;
//! - torch Linear weights `[out, in]` are transposed to Burn's `[in, out]`.
//!
//! Every missing, mis-shaped or unexpected model key is collected and reported in one error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, PaddingConfig1d};
use burn::prelude::*;
use facetalk_tensor::{HostTensor, Init, ParamSource, TensorFile, write_safetensors};

use super::config::{FeatExtractNorm, Wav2Vec2Config};
use super::model::*;
use crate::error::{AudioError, Result};

const MODEL_PREFIXES: [&str; 3] = ["feature_extractor.", "feature_projection.", "encoder."];
const POS_CONV: &str = "encoder.pos_conv_embed.conv";

struct Builder<'a> {
    params: ParamSource<'a>,
}

impl Builder<'_> {
    fn tensor<const D: usize>(&mut self, key: &str, shape: [usize; D], init: Init) -> Tensor<D> {
        self.params.tensor(key, shape, init)
    }

    fn linear(&mut self, prefix: &str, d_in: usize, d_out: usize) -> Linear {
        self.params.linear(prefix, d_in, d_out)
    }

    fn layer_norm(&mut self, prefix: &str, d: usize, eps: f64) -> LayerNorm {
        let mut ln = LayerNormConfig::new(d)
            .with_epsilon(eps)
            .init(&self.params.device);
        ln.gamma = Param::from_tensor(self.tensor(&format!("{prefix}.weight"), [d], Init::Ones));
        ln.beta = Some(Param::from_tensor(self.tensor(
            &format!("{prefix}.bias"),
            [d],
            Init::Zeros,
        )));
        ln
    }

    fn conv1d(&mut self, prefix: &str, config: Conv1dConfig, weight: Option<Tensor<3>>) -> Conv1d {
        let (cin, cout, k) = (config.channels_in, config.channels_out, config.kernel_size);
        let cin_g = cin / config.groups;
        let bias = config.bias;
        let mut conv = config.init(&self.params.device);
        conv.weight = Param::from_tensor(weight.unwrap_or_else(|| {
            self.tensor(
                &format!("{prefix}.weight"),
                [cout, cin_g, k],
                Init::FanIn(cin_g * k),
            )
        }));
        conv.bias = bias.then(|| {
            Param::from_tensor(self.tensor(&format!("{prefix}.bias"), [cout], Init::Zeros))
        });
        conv
    }

    /// The pos conv's weight-normed kernel w = g v / |v|, norm over the out and in axes per tap
    /// (torch `weight_norm(dim=2)`).
    fn weight_norm_kernel(&mut self, shape: [usize; 3]) -> Tensor<3> {
        let [cout, cin_g, k] = shape;
        let spellings = [
            (
                "parametrizations.weight.original0",
                "parametrizations.weight.original1",
            ),
            ("weight_g", "weight_v"),
        ];
        // A file may carry either spelling, or both: the pair not read is not "unexpected".
        let key = |s: &str| format!("{POS_CONV}.{s}");
        let chosen = spellings
            .into_iter()
            .find(|(g, v)| {
                self.params.file_has(&key(g)) == Some(true)
                    && self.params.file_has(&key(v)) == Some(true)
            })
            .unwrap_or(spellings[0]);
        for (g, v) in spellings {
            if (g, v) != chosen {
                self.params.mark_used(&key(g));
                self.params.mark_used(&key(v));
            }
        }
        let (g_key, v_key) = chosen;
        let v = self
            .params
            .host(&key(v_key), &[cout, cin_g, k], Init::FanIn(1));
        let norms = tap_norms(&v);
        let g = if self.params.file_has(&key(g_key)).is_some() {
            self.params.host(&key(g_key), &[1, 1, k], Init::Ones)
        } else {
            // Random: g = |v| / sqrt(fan_in), so the folded weight is N(0, 1/fan_in).
            let fan_in = (cin_g * k) as f64;
            let g = HostTensor::new(
                vec![1, 1, k],
                norms.iter().map(|n| (n / fan_in.sqrt()) as f32).collect(),
            );
            self.params.record(&key(g_key), g.clone());
            g
        };
        let folded: Vec<f32> = v
            .data
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let tap = i % k;
                let n = norms[tap].max(f64::MIN_POSITIVE);
                (g.data[tap] as f64 * x as f64 / n) as f32
            })
            .collect();
        Tensor::from_data(TensorData::new(folded, shape), &self.params.device)
    }

    fn build(&mut self, c: &Wav2Vec2Config) -> Wav2Vec2Model {
        let eps = c.layer_norm_eps;
        let mut conv_layers = Vec::new();
        let mut layer_norms = Vec::new();
        let mut cin = 1;
        for (i, ((&cout, &k), &s)) in c
            .conv_dim
            .iter()
            .zip(&c.conv_kernel)
            .zip(&c.conv_stride)
            .enumerate()
        {
            let prefix = format!("feature_extractor.conv_layers.{i}");
            let config = Conv1dConfig::new(cin, cout, k)
                .with_stride(s)
                .with_bias(c.conv_bias)
                .with_padding(PaddingConfig1d::Valid);
            conv_layers.push(self.conv1d(&format!("{prefix}.conv"), config, None));
            if c.feat_extract_norm == FeatExtractNorm::Layer {
                layer_norms.push(self.layer_norm(&format!("{prefix}.layer_norm"), cout, eps));
            }
            cin = cout;
        }
        let group_norm = (c.feat_extract_norm == FeatExtractNorm::Group).then(|| {
            let ch = c.conv_dim[0];
            let prefix = "feature_extractor.conv_layers.0.layer_norm";
            GroupNormAffine {
                weight: Param::from_tensor(self.tensor(
                    &format!("{prefix}.weight"),
                    [ch],
                    Init::Ones,
                )),
                bias: Param::from_tensor(self.tensor(&format!("{prefix}.bias"), [ch], Init::Zeros)),
                // torch.nn.GroupNorm's default; HF passes none.
                epsilon: 1e-5,
            }
        });
        let h = c.hidden_size;
        let feature_projection = FeatureProjection {
            layer_norm: self.layer_norm("feature_projection.layer_norm", cin, eps),
            projection: self.linear("feature_projection.projection", cin, h),
        };
        let (k, groups) = (c.num_conv_pos_embeddings, c.num_conv_pos_embedding_groups);
        let kernel = self.weight_norm_kernel([h, h / groups, k]);
        let pos_config = Conv1dConfig::new(h, h, k)
            .with_groups(groups)
            .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
            .with_bias(true);
        let pos_conv_embed = PositionalConvEmbedding {
            conv: self.conv1d(POS_CONV, pos_config, Some(kernel)),
        };
        let layer_norm = self.layer_norm("encoder.layer_norm", h, eps);
        let layers = (0..c.num_hidden_layers)
            .map(|i| {
                let p = format!("encoder.layers.{i}");
                EncoderLayer {
                    attention: SelfAttention {
                        q_proj: self.linear(&format!("{p}.attention.q_proj"), h, h),
                        k_proj: self.linear(&format!("{p}.attention.k_proj"), h, h),
                        v_proj: self.linear(&format!("{p}.attention.v_proj"), h, h),
                        out_proj: self.linear(&format!("{p}.attention.out_proj"), h, h),
                        num_heads: c.num_attention_heads,
                    },
                    layer_norm: self.layer_norm(&format!("{p}.layer_norm"), h, eps),
                    feed_forward: FeedForward {
                        intermediate_dense: self.linear(
                            &format!("{p}.feed_forward.intermediate_dense"),
                            h,
                            c.intermediate_size,
                        ),
                        output_dense: self.linear(
                            &format!("{p}.feed_forward.output_dense"),
                            c.intermediate_size,
                            h,
                        ),
                    },
                    final_layer_norm: self.layer_norm(&format!("{p}.final_layer_norm"), h, eps),
                }
            })
            .collect();
        Wav2Vec2Model {
            feature_extractor: FeatureEncoder {
                conv_layers,
                group_norm,
                layer_norms,
            },
            feature_projection,
            encoder: Encoder {
                pos_conv_embed,
                layer_norm,
                layers,
                stable_layer_norm: c.do_stable_layer_norm,
            },
        }
    }
}

/// Reads `config.json` of a Hugging Face checkpoint folder.
pub fn read_config(dir: &Path) -> Result<Wav2Vec2Config> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|source| AudioError::Open {
        path: path.clone(),
        source,
    })?;
    Wav2Vec2Config::from_json(&text).map_err(|message| AudioError::Config { path, message })
}

/// Loads `config.json` + `model.safetensors` from `dir` (a Hub folder as published).
pub fn load(dir: &Path, device: &Device) -> Result<(Wav2Vec2Config, Wav2Vec2Model)> {
    let config = read_config(dir)?;
    let path: PathBuf = dir.join("model.safetensors");
    let file = TensorFile::open(&path)?;
    let model = from_tensor_file(&config, &file, device)?;
    Ok((config, model))
}

/// Builds the model from the tensors of an open checkpoint file.
pub fn from_tensor_file(
    config: &Wav2Vec2Config,
    file: &TensorFile,
    device: &Device,
) -> Result<Wav2Vec2Model> {
    let prefix = if file.tensors.keys().any(|k| k.starts_with("wav2vec2.")) {
        "wav2vec2."
    } else {
        ""
    };
    let mut builder = Builder {
        params: ParamSource::file(file, prefix, device),
    };
    let model = builder.build(config);
    builder.params.finish(&MODEL_PREFIXES)?;
    Ok(model)
}

/// A model with seeded random weights (N(0, 1/fan_in), LayerNorms at 1/0), and the same
/// weights as Hugging Face-layout tensors so they can be saved with [`save_hf`].
pub fn random(
    config: &Wav2Vec2Config,
    seed: u64,
    device: &Device,
) -> (Wav2Vec2Model, BTreeMap<String, HostTensor>) {
    let mut builder = Builder {
        params: ParamSource::random(seed, device),
    };
    let model = builder.build(config);
    (model, builder.params.into_record())
}

/// Writes a checkpoint folder in the Hub layout (`config.json`, `model.safetensors`).
pub fn save_hf(
    dir: &Path,
    config: &Wav2Vec2Config,
    tensors: &BTreeMap<String, HostTensor>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| AudioError::Open {
        path: dir.into(),
        source,
    })?;
    let mut json = serde_json::to_value(config).expect("config serialises");
    // What `transformers` needs to load the folder as the model it is.
    json["model_type"] = "wav2vec2".into();
    json["architectures"] = if let Some(head) = tensors.get("lm_head.weight") {
        json["vocab_size"] = head.shape[0].into();
        serde_json::json!(["Wav2Vec2ForCTC"])
    } else {
        serde_json::json!(["Wav2Vec2Model"])
    };
    let json = serde_json::to_string_pretty(&json).expect("a JSON value serialises");
    facetalk_tensor::atomic_write(dir.join("config.json"), |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
    })?;
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
    write_safetensors(dir.join("model.safetensors"), &named, meta)?;
    Ok(())
}

/// Per kernel tap, the norm of a conv kernel [out, in, k] over its out and in axes: torch
/// `weight_norm(dim=2)`'s |v|, the pos conv's `weight_g` of a folded kernel.
pub(super) fn tap_norms(kernel: &HostTensor) -> Vec<f64> {
    let k = kernel.shape[2];
    let mut norms = vec![0.0f64; k];
    for (i, x) in kernel.data.iter().enumerate() {
        norms[i % k] += (*x as f64).powi(2);
    }
    norms.into_iter().map(f64::sqrt).collect()
}
