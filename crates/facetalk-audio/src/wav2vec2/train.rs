//! Training a wav2vec 2.0 model as a frame-level phoneme classifier: how the demo's audio
//! encoder is made.
//!
//! wav2vec2-base-960h is the pretrained model fine-tuned with CTC over characters, because
//! LibriSpeech has transcripts without timings. The synthetic corpus knows when every phoneme
//! starts (espeak-ng's events), so here every 50 Hz frame is labelled with the phoneme sounding at
//! its centre and the loss is cross-entropy (`Wav2Vec2ForCTC`'s `lm_head` on the last hidden
//! state): one target per frame instead of an alignment to infer, which converges in minutes, and
//! features that change where the phonemes change instead of CTC's peaks between blanks. The
//! diffusion model reads the last hidden state, as it reads wav2vec2-base-960h's.
//!
//! Training state (weights and Adam moments by parameter path, step) is host tensors, so a
//! checkpoint resumes exactly; [`hf_tensors`] writes the model in the Hugging Face layout that
//! [`super::loader::load`] reads, with `lm_head.*` beside it.

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use facetalk_core::optim::zeros_like;
use facetalk_core::{
    Adam, HostTensor, ParamSource, SeededRng, TensorFile, assign_params, named_grads, named_params,
    write_safetensors,
};
use serde::{Deserialize, Serialize};

use super::config::{FeatExtractNorm, Wav2Vec2Config};
use super::loader;
use super::model::{Wav2Vec2Model, normalize_waveform};
use crate::error::{AudioError, Result};

/// Every number of a training run (`[training]` of `configs/encoder.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderTrainingConfig {
    pub steps: usize,
    /// Clips per batch, each `clip_s` seconds cut at random from a random utterance.
    pub batch_size: usize,
    pub clip_s: f64,
    /// Adam step after a linear warm-up of `warmup_steps`, decayed by a half cosine to 10 %.
    pub learning_rate: f64,
    pub warmup_steps: usize,
    pub checkpoint_every: usize,
    pub seed: u64,
}

impl Default for EncoderTrainingConfig {
    fn default() -> Self {
        Self {
            steps: 1500,
            batch_size: 8,
            clip_s: 1.5,
            learning_rate: 1e-3,
            warmup_steps: 100,
            checkpoint_every: 250,
            seed: 0,
        }
    }
}

impl EncoderTrainingConfig {
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.steps == 0 || self.batch_size == 0 || self.checkpoint_every == 0 {
            return Err("steps, batch_size and checkpoint_every must be at least 1".into());
        }
        if !(self.clip_s.is_finite() && self.clip_s > 0.1) {
            return Err(format!("clip_s must be above 0.1 s, found {}", self.clip_s));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!(
                "learning_rate must be finite and positive, found {}",
                self.learning_rate
            ));
        }
        Ok(())
    }

    /// The step size at 1-based step `step`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        if step <= self.warmup_steps {
            return self.learning_rate * step as f64 / self.warmup_steps.max(1) as f64;
        }
        let span = self.steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let progress = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.learning_rate * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
    }
}

/// The file `configs/encoder.toml`: the architecture (Hugging Face `config.json` fields) and
/// the run.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderRunConfig {
    pub model: Wav2Vec2Config,
    #[serde(default)]
    pub training: EncoderTrainingConfig,
}

/// Phoneme symbols, index = class. Sorted, so the same corpus always gives the same classes.
#[derive(Debug, Clone, PartialEq)]
pub struct PhonemeVocab {
    pub symbols: Vec<String>,
}

impl PhonemeVocab {
    pub fn from_symbols<'a>(symbols: impl IntoIterator<Item = &'a str>) -> Self {
        let mut symbols: Vec<String> = symbols.into_iter().map(str::to_string).collect();
        symbols.sort();
        symbols.dedup();
        Self { symbols }
    }

    pub fn index(&self, symbol: &str) -> Option<usize> {
        self.symbols
            .binary_search_by(|s| s.as_str().cmp(symbol))
            .ok()
    }

    /// `vocab.json` of a Hugging Face CTC checkpoint: `{symbol: index}`.
    pub fn to_json(&self) -> String {
        let map: BTreeMap<&str, usize> = self
            .symbols
            .iter()
            .enumerate()
            .map(|(i, s)| (s.as_str(), i))
            .collect();
        serde_json::to_string_pretty(&map).expect("a map of strings serialises")
    }
}

/// One training utterance: the normalised 16 kHz waveform and the class of every native frame.
#[derive(Debug, Clone)]
pub struct LabelledUtterance {
    pub input_values: Vec<f32>,
    /// The class of the frame starting at sample `p * hop` (the phoneme at the centre of its
    /// receptive field), for every `p`: a crop starting at a multiple of `hop` reads its frames'
    /// labels directly.
    pub labels_per_hop: Vec<usize>,
}

impl LabelledUtterance {
    /// `phonemes`: `(start_ms, symbol)`, in order; each lasts until the next starts, the last
    /// until the end of the audio. A frame's label is the phoneme at its receptive field's
    /// centre.
    pub fn new(
        samples_16k: &[f32],
        phonemes: &[(u32, String)],
        vocab: &PhonemeVocab,
        config: &Wav2Vec2Config,
    ) -> Result<Self> {
        if phonemes.is_empty() {
            return Err(AudioError::Invalid("an utterance without phonemes".into()));
        }
        let hop = config.hop_samples();
        let centre = config.receptive_field() / 2;
        let positions = samples_16k.len() / hop + 1;
        let mut labels_per_hop = Vec::with_capacity(positions);
        let mut k = 0;
        for p in 0..positions {
            let ms = ((p * hop + centre) as f64 / 16.0) as u32;
            while k + 1 < phonemes.len() && phonemes[k + 1].0 <= ms {
                k += 1;
            }
            let symbol = &phonemes[k].1;
            let class = vocab.index(symbol).ok_or_else(|| {
                AudioError::Invalid(format!("phoneme {symbol:?} is not in the vocabulary"))
            })?;
            labels_per_hop.push(class);
        }
        Ok(Self {
            input_values: normalize_waveform(samples_16k),
            labels_per_hop,
        })
    }
}

/// wav2vec 2.0 with the linear classifier of `Wav2Vec2ForCTC` (`lm_head`).
#[derive(Module, Debug)]
pub struct PhonemeClassifier {
    pub wav2vec2: Wav2Vec2Model,
    pub lm_head: Linear,
}

impl PhonemeClassifier {
    /// Normalised clips [B, S] -> log-probabilities [B, T, V].
    pub fn forward(&self, input_values: Tensor<2>) -> Tensor<3> {
        log_softmax(
            self.lm_head
                .forward(self.wav2vec2.forward_batch(input_values)),
            2,
        )
    }
}

/// A run in progress.
pub struct EncoderTrainer {
    pub model_config: Wav2Vec2Config,
    pub config: EncoderTrainingConfig,
    pub vocab: PhonemeVocab,
    pub step: usize,
    device: Device,
    model: PhonemeClassifier,
    weights: BTreeMap<String, HostTensor>,
    adam_m: BTreeMap<String, HostTensor>,
    adam_v: BTreeMap<String, HostTensor>,
}

/// Loss and frame accuracy of one batch.
#[derive(Debug, Clone, Copy)]
pub struct StepReport {
    pub loss: f64,
    pub accuracy: f64,
}

impl EncoderTrainer {
    /// Fresh seeded weights. `device` must be an autodiff device.
    pub fn new(
        model_config: Wav2Vec2Config,
        config: EncoderTrainingConfig,
        vocab: PhonemeVocab,
        device: &Device,
    ) -> Result<Self> {
        model_config.validate().map_err(AudioError::Invalid)?;
        config.validate().map_err(AudioError::Invalid)?;
        let (wav2vec2, _) = loader::random(&model_config, config.seed, device);
        let lm_head = ParamSource::random(config.seed ^ 0x6c_6d5f_6865_6164, device).linear(
            "lm_head",
            model_config.hidden_size,
            vocab.symbols.len(),
        );
        let model = PhonemeClassifier { wav2vec2, lm_head };
        let weights = named_params(&model);
        Ok(Self {
            adam_m: zeros_like(&weights),
            adam_v: zeros_like(&weights),
            weights,
            model,
            step: 0,
            device: device.clone(),
            model_config,
            config,
            vocab,
        })
    }

    /// Samples of one clip, a whole number of hops so that its frames start on hop positions.
    fn clip_samples(&self) -> usize {
        let hop = self.model_config.hop_samples();
        ((self.config.clip_s * 16_000.0) as usize / hop).max(1) * hop
            + self.model_config.receptive_field()
            - hop
    }

    /// One optimiser step on a batch cut from `utterances` (seeded by the step).
    pub fn train_step(&mut self, utterances: &[LabelledUtterance]) -> Result<StepReport> {
        let len = self.clip_samples();
        let frames = self.model_config.num_frames(len);
        let hop = self.model_config.hop_samples();
        let usable: Vec<&LabelledUtterance> = utterances
            .iter()
            .filter(|u| u.input_values.len() >= len)
            .collect();
        if usable.is_empty() {
            return Err(AudioError::Invalid(format!(
                "no utterance is {:.2} s long (clip_s); lower clip_s",
                len as f64 / 16_000.0
            )));
        }
        let mut rng = SeededRng::new(
            self.config.seed ^ (self.step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        let b = self.config.batch_size;
        let v = self.vocab.symbols.len();
        let mut wave = Vec::with_capacity(b * len);
        let mut one_hot = vec![0.0f32; b * frames * v];
        let mut labels = Vec::with_capacity(b * frames);
        for i in 0..b {
            let u = usable[(rng.next_u64() % usable.len() as u64) as usize];
            let start_hops =
                (rng.next_u64() % ((u.input_values.len() - len) / hop + 1) as u64) as usize;
            wave.extend_from_slice(&u.input_values[start_hops * hop..start_hops * hop + len]);
            for f in 0..frames {
                let class = u.labels_per_hop[(start_hops + f).min(u.labels_per_hop.len() - 1)];
                one_hot[(i * frames + f) * v + class] = 1.0;
                labels.push(class);
            }
        }
        let wave = Tensor::<2>::from_data(TensorData::new(wave, [b, len]), &self.device);
        let target = Tensor::<3>::from_data(TensorData::new(one_hot, [b, frames, v]), &self.device);
        let log_probs = self.model.forward(wave);
        let predicted = HostTensor::from_tensor(log_probs.clone().argmax(2).float());
        let loss = -(log_probs * target).sum() / (b * frames) as f64;
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(AudioError::Invalid(format!(
                "training loss became {value} at step {}; lower learning_rate",
                self.step
            )));
        }
        let grads = named_grads(&self.model, &loss.backward());
        self.step += 1;
        let adam = Adam {
            learning_rate: self.config.learning_rate_at(self.step) as f32,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        };
        adam.update(
            self.step,
            &mut self.weights,
            &mut self.adam_m,
            &mut self.adam_v,
            &grads,
        );
        self.model =
            assign_params(self.model.clone(), &self.weights).expect("same structure as before");
        let correct = predicted
            .data
            .iter()
            .zip(&labels)
            .filter(|(p, l)| **p as usize == **l)
            .count();
        Ok(StepReport {
            loss: value,
            accuracy: correct as f64 / labels.len() as f64,
        })
    }

    /// Writes weights, Adam moments and the step (safetensors; metadata `step`).
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, &HostTensor)> = Vec::new();
        for (group, map) in [
            ("weights", &self.weights),
            ("adam.m", &self.adam_m),
            ("adam.v", &self.adam_v),
        ] {
            named.extend(map.iter().map(|(k, t)| (format!("{group}/{k}"), t)));
        }
        let named: Vec<(&str, &HostTensor)> = named.iter().map(|(k, t)| (k.as_str(), *t)).collect();
        let meta = BTreeMap::from([
            ("step".to_string(), self.step.to_string()),
            ("vocab".to_string(), self.vocab.symbols.join(" ")),
        ]);
        write_safetensors(path, &named, meta)?;
        Ok(())
    }

    /// Continues a checkpoint of the same architecture and vocabulary.
    pub fn resume(&mut self, path: &Path) -> Result<()> {
        let file = TensorFile::open(path)?;
        let problem = |message: String| AudioError::Weights {
            path: path.into(),
            problems: vec![message],
        };
        let vocab = file.metadata.get("vocab").cloned().unwrap_or_default();
        if vocab != self.vocab.symbols.join(" ") {
            return Err(problem(
                "made for another phoneme vocabulary (another corpus)".into(),
            ));
        }
        let step: usize = file
            .metadata
            .get("step")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| problem("no `step` in the metadata".into()))?;
        let mut groups: [BTreeMap<String, HostTensor>; 3] = Default::default();
        for (g, prefix) in ["weights/", "adam.m/", "adam.v/"].iter().enumerate() {
            for (key, like) in &self.weights {
                let t = file.get(&format!("{prefix}{key}"), &like.shape)?;
                groups[g].insert(key.clone(), t.clone());
            }
        }
        let [weights, m, v] = groups;
        self.model = assign_params(self.model.clone(), &weights).map_err(|problems| {
            AudioError::Weights {
                path: path.into(),
                problems,
            }
        })?;
        (self.weights, self.adam_m, self.adam_v, self.step) = (weights, m, v, step);
        Ok(())
    }

    /// Writes `config.json`, `model.safetensors` (Hugging Face keys, `lm_head.*` included) and
    /// `vocab.json` into `dir`: a folder every `--wav2vec2` flag reads.
    pub fn export(&self, dir: &Path) -> Result<()> {
        let mut tensors = hf_tensors(&self.model.wav2vec2, &self.model_config);
        tensors.insert(
            "lm_head.weight".into(),
            HostTensor::from_tensor(self.model.lm_head.weight.val().transpose()),
        );
        if let Some(bias) = &self.model.lm_head.bias {
            tensors.insert("lm_head.bias".into(), HostTensor::from_tensor(bias.val()));
        }
        loader::save_hf(dir, &self.model_config, &tensors)?;
        let json = self.vocab.to_json();
        facetalk_core::atomic_write(dir.join("vocab.json"), |w| {
            std::io::Write::write_all(w, json.as_bytes())
        })?;
        Ok(())
    }
}

/// The model's parameters under their Hugging Face keys and layouts (torch Linear `[out, in]`,
/// the pos conv as `weight_g` / `weight_v` with `g` = the per-tap norm, so loading folds it back
/// to the same kernel): the inverse of [`super::loader::load`].
pub fn hf_tensors(model: &Wav2Vec2Model, config: &Wav2Vec2Config) -> BTreeMap<String, HostTensor> {
    let mut out = BTreeMap::new();
    let mut put = |key: String, t: HostTensor| {
        out.insert(key, t);
    };
    let linear = |put: &mut dyn FnMut(String, HostTensor), prefix: &str, l: &Linear| {
        put(
            format!("{prefix}.weight"),
            HostTensor::from_tensor(l.weight.val().transpose()),
        );
        if let Some(b) = &l.bias {
            put(format!("{prefix}.bias"), HostTensor::from_tensor(b.val()));
        }
    };
    let norm = |put: &mut dyn FnMut(String, HostTensor), prefix: &str, ln: &burn::nn::LayerNorm| {
        put(
            format!("{prefix}.weight"),
            HostTensor::from_tensor(ln.gamma.val()),
        );
        if let Some(b) = &ln.beta {
            put(format!("{prefix}.bias"), HostTensor::from_tensor(b.val()));
        }
    };
    let fe = &model.feature_extractor;
    for (i, conv) in fe.conv_layers.iter().enumerate() {
        let prefix = format!("feature_extractor.conv_layers.{i}");
        put(
            format!("{prefix}.conv.weight"),
            HostTensor::from_tensor(conv.weight.val()),
        );
        if let Some(b) = &conv.bias {
            put(
                format!("{prefix}.conv.bias"),
                HostTensor::from_tensor(b.val()),
            );
        }
        if config.feat_extract_norm == FeatExtractNorm::Layer {
            norm(
                &mut put,
                &format!("{prefix}.layer_norm"),
                &fe.layer_norms[i],
            );
        }
    }
    if let Some(gn) = &fe.group_norm {
        let prefix = "feature_extractor.conv_layers.0.layer_norm";
        put(
            format!("{prefix}.weight"),
            HostTensor::from_tensor(gn.weight.val()),
        );
        put(
            format!("{prefix}.bias"),
            HostTensor::from_tensor(gn.bias.val()),
        );
    }
    let fp = &model.feature_projection;
    norm(&mut put, "feature_projection.layer_norm", &fp.layer_norm);
    linear(&mut put, "feature_projection.projection", &fp.projection);
    let enc = &model.encoder;
    let conv = &enc.pos_conv_embed.conv;
    let kernel = HostTensor::from_tensor(conv.weight.val());
    let k = kernel.shape[2];
    let g: Vec<f32> = loader::tap_norms(&kernel)
        .into_iter()
        .map(|n| n as f32)
        .collect();
    put(
        "encoder.pos_conv_embed.conv.weight_g".into(),
        HostTensor::new(vec![1, 1, k], g),
    );
    put("encoder.pos_conv_embed.conv.weight_v".into(), kernel);
    if let Some(b) = &conv.bias {
        put(
            "encoder.pos_conv_embed.conv.bias".into(),
            HostTensor::from_tensor(b.val()),
        );
    }
    norm(&mut put, "encoder.layer_norm", &enc.layer_norm);
    for (i, layer) in enc.layers.iter().enumerate() {
        let p = format!("encoder.layers.{i}");
        let a = &layer.attention;
        for (name, l) in [
            ("q_proj", &a.q_proj),
            ("k_proj", &a.k_proj),
            ("v_proj", &a.v_proj),
            ("out_proj", &a.out_proj),
        ] {
            linear(&mut put, &format!("{p}.attention.{name}"), l);
        }
        norm(&mut put, &format!("{p}.layer_norm"), &layer.layer_norm);
        let ff = &layer.feed_forward;
        linear(
            &mut put,
            &format!("{p}.feed_forward.intermediate_dense"),
            &ff.intermediate_dense,
        );
        linear(
            &mut put,
            &format!("{p}.feed_forward.output_dense"),
            &ff.output_dense,
        );
        norm(
            &mut put,
            &format!("{p}.final_layer_norm"),
            &layer.final_layer_norm,
        );
    }
    out
}
