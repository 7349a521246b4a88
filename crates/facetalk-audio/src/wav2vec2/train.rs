//! Training a wav2vec 2.0 model as a frame-level phoneme classifier: how the demo's audio
//! encoder is made.
//!
//! wav2vec2-base-960h is the pretrained model fine-tuned with CTC over characters, because
//! LibriSpeech has transcripts without timings. The synthetic corpus knows when every phoneme
//! starts (espeak-ng's events), so here every frame (50 Hz, or the animation rate with `fps`) is
//! labelled with the phoneme sounding at its centre and the loss is cross-entropy
//! (`Wav2Vec2ForCTC`'s `lm_head` on the last hidden state): one target per frame instead of an
//! alignment to infer, which converges in minutes, and features that change where the phonemes
//! change instead of CTC's peaks between blanks. The diffusion model reads the last hidden state,
//! as it reads wav2vec2-base-960h's.
//!
//! Training state (weights and Adam moments by parameter path, step) is host tensors, so a
//! checkpoint resumes exactly; [`hf_tensors`] writes the model in the Hugging Face layout that
//! [`super::loader::load`] reads, with `lm_head.*` beside it.

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use facetalk_kernels::LinearRows;
use facetalk_optim::adam::{ema_update, zeros_like};
use facetalk_optim::{Adam, assign_params, named_grads, named_params};
use facetalk_tensor::{
    HostTensor, ParamSource, SeededRng, TensorError, TensorFile, write_safetensors,
};
use serde::{Deserialize, Serialize};

use super::augment::Augmentation;
use super::config::{FeatExtractNorm, Wav2Vec2Config};
use super::encode::FrameRate;
use super::loader;
use super::model::{Wav2Vec2Model, normalize_waveform};
use crate::error::{AudioError, Result};

/// Every number of a training run (`[training]` of `configs/encoder.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderTrainingConfig {
    pub steps: usize,
    /// Steps at which the half cosine restarts (SGDR's warm restarts, Loshchilov & Hutter
    /// 2017): up to the first, the rate follows the schedule of a run of that many steps; after
    /// each, that of a run ending at the next one (or at `steps`), so the rate jumps back up.
    /// A run continued with a larger `--steps` follows exactly this schedule, with its old
    /// `steps` as the restart. Empty: one cosine.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warm_restarts: Vec<usize>,
    /// Clips per batch, each `clip_s` seconds cut at random from a random utterance.
    pub batch_size: usize,
    pub clip_s: f64,
    /// Adam step after a linear warm-up of `warmup_steps`, decayed by a half cosine to 10 %
    /// (restarted at `warm_restarts`).
    pub learning_rate: f64,
    pub warmup_steps: usize,
    pub checkpoint_every: usize,
    pub seed: u64,
    /// Speed perturbation (Ko et al. 2015, as Kaldi recipes train): each clip is resampled
    /// by a factor drawn uniformly from `[low, high]`, which shifts pitch and formants together
    /// as another speaker's vocal tract would, and stretches the phonemes with them. `[1, 1]`
    /// turns it off.
    pub speed_perturbation: [f64; 2],
    /// The frame rate the transformer is trained at. With a rate, each clip's conv features are
    /// interpolated to `round(seconds * fps)` frames before the projection, as `facetalk
    /// features --fps` runs the encoder for the diffusion model (docs/audio.md, "Frame rate"),
    /// and each frame is labelled at the native position it is read from. Absent: the native
    /// 50 Hz frames, as wav2vec2-base-960h was fine-tuned.
    // Left out of the serialised settings at their defaults, so a run folder made before the
    // option existed still matches its fingerprint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Neighbouring frames each frame also learns to classify: one more linear head per offset
    /// `-k..=-1` and `1..=k` (frames at the training rate), each with its own cross-entropy,
    /// averaged and weighted by `context_weight` beside the centre frame's. The diffusion model
    /// hears each frame's own features only (the alignment mask, Eq. 7), while the mouth moves
    /// towards a phoneme before it sounds: this makes the features say what comes next. The
    /// heads are training-only; the export keeps `lm_head` (the centre) alone. 0: none.
    #[serde(skip_serializing_if = "is_zero")]
    pub context_frames: usize,
    /// The context heads' mean cross-entropy counts this much against the centre frame's.
    #[serde(skip_serializing_if = "is_one")]
    pub context_weight: f64,
    /// Decay of an exponential moving average of the weights (Polyak averaging, warmed up as
    /// `(1 + step) / (10 + step)` like the diffusion model's), which is what the validation
    /// scores and the export writes. Even at the schedule's lowest rate the last weights
    /// wander: the validation accuracy of consecutive checkpoints 250 steps apart differs by up
    /// to 0.06. 0: off, the last weights.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub ema_decay: f64,
    /// What real recordings do to speech (reverberation, the telephone band, noise, mu-law,
    /// clipping), each with its own probability per clip, after the speed perturbation
    /// ([`Augmentation`]). Off by default.
    #[serde(skip_serializing_if = "Augmentation::is_off")]
    pub augmentation: Augmentation,
}

fn is_zero(k: &usize) -> bool {
    *k == 0
}

fn is_one(w: &f64) -> bool {
    *w == 1.0
}

fn is_zero_f64(w: &f64) -> bool {
    *w == 0.0
}

impl Default for EncoderTrainingConfig {
    fn default() -> Self {
        Self {
            steps: 1500,
            warm_restarts: Vec::new(),
            batch_size: 8,
            clip_s: 1.5,
            learning_rate: 1e-3,
            warmup_steps: 100,
            checkpoint_every: 250,
            seed: 0,
            speed_perturbation: [0.9, 1.1],
            fps: None,
            context_frames: 0,
            context_weight: 1.0,
            ema_decay: 0.0,
            augmentation: Augmentation::default(),
        }
    }
}

impl EncoderTrainingConfig {
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.steps == 0 || self.batch_size == 0 || self.checkpoint_every == 0 {
            return Err("steps, batch_size and checkpoint_every must be at least 1".into());
        }
        let mut previous = self.warmup_steps;
        for &r in &self.warm_restarts {
            if r <= previous || r >= self.steps {
                return Err(format!(
                    "warm_restarts must increase, each after warmup_steps = {} and before \
                     steps = {}, found {:?}",
                    self.warmup_steps, self.steps, self.warm_restarts
                ));
            }
            previous = r;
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
        let [low, high] = self.speed_perturbation;
        if !(low.is_finite() && high.is_finite() && 0.5 <= low && low <= high && high <= 2.0) {
            return Err(format!(
                "speed_perturbation must be [low, high] with 0.5 <= low <= high <= 2, found \
                 [{low}, {high}]"
            ));
        }
        if let Some(fps) = self.fps {
            if !(fps.is_finite() && (1.0..=200.0).contains(&fps)) {
                return Err(format!("fps must be between 1 and 200, found {fps}"));
            }
            if (self.clip_s * fps).round() < 2.0 {
                return Err(format!(
                    "clip_s = {} s at fps = {fps} gives fewer than two frames; raise clip_s",
                    self.clip_s
                ));
            }
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return Err(format!(
                "ema_decay must be in [0, 1) (0: off), found {}",
                self.ema_decay
            ));
        }
        if !(self.context_weight.is_finite() && self.context_weight >= 0.0) {
            return Err(format!(
                "context_weight must be finite and non-negative, found {}",
                self.context_weight
            ));
        }
        self.augmentation.validate()
    }

    /// The step size at 1-based step `step`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        if step <= self.warmup_steps {
            return self.learning_rate * step as f64 / self.warmup_steps.max(1) as f64;
        }
        let end = self
            .warm_restarts
            .iter()
            .copied()
            .find(|&r| step <= r)
            .unwrap_or(self.steps);
        let span = end.saturating_sub(self.warmup_steps).max(1) as f64;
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

/// One labelled utterance: the normalised 16 kHz waveform and its phonemes.
#[derive(Debug, Clone)]
pub struct LabelledUtterance {
    pub input_values: Vec<f32>,
    /// `(start_ms, class)` in order; each phoneme lasts until the next starts, the last until
    /// the end of the audio. [`UNKNOWN_PHONEME`] in held-out speech only.
    pub phonemes: Vec<(u32, usize)>,
}

/// The class of a held-out phoneme that the training vocabulary lacks: never predicted, so it
/// counts as an error.
pub const UNKNOWN_PHONEME: usize = usize::MAX;

impl LabelledUtterance {
    /// Training speech: every phoneme must be in `vocab`.
    pub fn new(
        samples_16k: &[f32],
        phonemes: &[(u32, String)],
        vocab: &PhonemeVocab,
    ) -> Result<Self> {
        let classes = phonemes
            .iter()
            .map(|(ms, symbol)| match vocab.index(symbol) {
                Some(class) => Ok((*ms, class)),
                None => Err(AudioError::Invalid(format!(
                    "phoneme {symbol:?} is not in the vocabulary"
                ))),
            })
            .collect::<Result<_>>()?;
        Self::from_classes(samples_16k, classes)
    }

    /// Held-out speech: phonemes the training vocabulary lacks become [`UNKNOWN_PHONEME`].
    pub fn held_out(
        samples_16k: &[f32],
        phonemes: &[(u32, String)],
        vocab: &PhonemeVocab,
    ) -> Result<Self> {
        let classes = phonemes
            .iter()
            .map(|(ms, symbol)| (*ms, vocab.index(symbol).unwrap_or(UNKNOWN_PHONEME)))
            .collect();
        Self::from_classes(samples_16k, classes)
    }

    fn from_classes(samples_16k: &[f32], phonemes: Vec<(u32, usize)>) -> Result<Self> {
        if phonemes.is_empty() {
            return Err(AudioError::Invalid("an utterance without phonemes".into()));
        }
        if phonemes.windows(2).any(|w| w[1].0 < w[0].0) {
            return Err(AudioError::Invalid(
                "phoneme start times must not decrease".into(),
            ));
        }
        Ok(Self {
            input_values: normalize_waveform(samples_16k),
            phonemes,
        })
    }

    /// `len` samples read from `start` at `speed` source samples per output sample (linear
    /// interpolation): output sample `j` is the source at `start + j * speed`. The source must
    /// hold `ceil(len * speed) + 1` samples from `start`.
    pub fn resampled(&self, start: usize, speed: f64, len: usize) -> impl Iterator<Item = f32> {
        let source = &self.input_values[start..];
        (0..len).map(move |j| {
            let x = j as f64 * speed;
            let (k, t) = (x.floor() as usize, (x - x.floor()) as f32);
            source[k] + t * (source[k + 1] - source[k])
        })
    }

    /// The class sounding at `sample` (16 kHz, fractional).
    pub fn label_at(&self, sample: f64) -> usize {
        let ms = sample / 16.0;
        let next = self
            .phonemes
            .partition_point(|(start, _)| *start as f64 <= ms);
        self.phonemes[next.saturating_sub(1)].1
    }
}

/// wav2vec 2.0 with the linear classifier of `Wav2Vec2ForCTC` (`lm_head`), and the training-only
/// heads of the neighbouring frames (`context_frames`).
#[derive(Module, Debug)]
pub struct PhonemeClassifier {
    pub wav2vec2: Wav2Vec2Model,
    pub lm_head: Linear,
    /// Offsets `-k..=-1`, then `1..=k`.
    pub context_heads: Vec<Linear>,
}

impl PhonemeClassifier {
    /// Normalised clips [B, S] -> last hidden states [B, T, H], at `frames` frames
    /// ([`Wav2Vec2Model::forward_batch_at`]).
    pub fn hidden(&self, input_values: Tensor<2>, frames: Option<usize>) -> Tensor<3> {
        self.wav2vec2.forward_batch_at(input_values, frames)
    }

    /// Hidden states -> log-probabilities [B, T, V] of one head.
    pub fn log_probs(head: &Linear, hidden: Tensor<3>) -> Tensor<3> {
        log_softmax(head.forward_rows(hidden), 2)
    }
}

/// The frame offsets of `context_frames = k`: `-k..=-1`, then `1..=k`.
fn context_offsets(k: usize) -> Vec<i64> {
    let k = k as i64;
    (-k..0).chain(1..=k).collect()
}

/// Frames classified right, of all frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameAccuracy {
    pub correct: usize,
    pub frames: usize,
}

impl FrameAccuracy {
    pub fn fraction(&self) -> f64 {
        self.correct as f64 / self.frames.max(1) as f64
    }
}

/// The accuracy over the frames of both together.
impl std::ops::Add for FrameAccuracy {
    type Output = Self;

    fn add(self, other: Self) -> Self {
        Self {
            correct: self.correct + other.correct,
            frames: self.frames + other.frames,
        }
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
    /// The moving average of `weights` (`ema_decay`); None when it is off.
    ema: Option<BTreeMap<String, HostTensor>>,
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
        let context_heads = (0..2 * config.context_frames)
            .map(|i| {
                ParamSource::random(config.seed ^ (0x6374_7800 + i as u64), device).linear(
                    &format!("context_heads.{i}"),
                    model_config.hidden_size,
                    vocab.symbols.len(),
                )
            })
            .collect();
        let model = PhonemeClassifier {
            wav2vec2,
            lm_head,
            context_heads,
        };
        let weights = named_params(&model);
        Ok(Self {
            adam_m: zeros_like(&weights),
            adam_v: zeros_like(&weights),
            ema: (config.ema_decay > 0.0).then(|| weights.clone()),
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

    /// The frames of a clip of `samples` at the training rate, each as the 16 kHz sample its
    /// label is read at ([`FrameRate::centres`]).
    pub fn frame_centres(&self, samples: usize) -> Vec<f64> {
        let rate = self.config.fps.map_or(FrameRate::Native, FrameRate::Fps);
        rate.centres(&self.model_config, samples)
    }

    /// Samples between consecutive frames at the training rate (the context heads' unit).
    fn frame_spacing(&self, centres: &[f64]) -> f64 {
        match centres {
            [first, .., last] => (last - first) / (centres.len() - 1) as f64,
            _ => self.model_config.hop_samples() as f64,
        }
    }

    /// The frame count to interpolate to, if the training rate is not the native one.
    fn interpolated_frames(&self, samples: usize) -> Option<usize> {
        self.config
            .fps
            .map(|fps| FrameRate::Fps(fps).frames(&self.model_config, samples))
    }

    /// One optimiser step on a batch cut from `utterances` (seeded by the step).
    pub fn train_step(&mut self, utterances: &[LabelledUtterance]) -> Result<StepReport> {
        let len = self.clip_samples();
        let centres = self.frame_centres(len);
        let frames = centres.len();
        let frame_step = self.frame_spacing(&centres);
        let offsets = context_offsets(self.config.context_frames);
        let [slowest, fastest] = self.config.speed_perturbation;
        // Source samples a clip reads at the fastest speed, the last one's right neighbour
        // included for the interpolation.
        let longest = (len as f64 * fastest).ceil() as usize + 1;
        let usable: Vec<&LabelledUtterance> = utterances
            .iter()
            .filter(|u| u.input_values.len() >= longest)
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
        // A stream of its own, so that turning augmentation on leaves the clips' draws alone.
        let mut augment_rng = SeededRng::new(
            !self.config.seed ^ (self.step as u64 + 1).wrapping_mul(0xd1b5_4a32_d192_ed03),
        );
        let augmentation = &self.config.augmentation;
        let b = self.config.batch_size;
        let v = self.vocab.symbols.len();
        let mut wave = Vec::with_capacity(b * len);
        let mut one_hot = vec![0.0f32; b * frames * v];
        let mut context_hot = vec![vec![0.0f32; b * frames * v]; offsets.len()];
        let mut labels = Vec::with_capacity(b * frames);
        for i in 0..b {
            let u = usable[(rng.next_u64() % usable.len() as u64) as usize];
            let speed = slowest + (fastest - slowest) * rng.uniform();
            let start = (rng.next_u64() % (u.input_values.len() - longest + 1) as u64) as usize;
            if augmentation.is_off() {
                wave.extend(u.resampled(start, speed, len));
            } else {
                let clip: Vec<f32> = u.resampled(start, speed, len).collect();
                wave.extend(augmentation.apply(&clip, &mut augment_rng));
            }
            for (f, centre) in centres.iter().enumerate() {
                let class = u.label_at(start as f64 + centre * speed);
                one_hot[(i * frames + f) * v + class] = 1.0;
                labels.push(class);
                // Neighbours are read from the whole utterance, past the clip's edges too.
                for (hot, &k) in context_hot.iter_mut().zip(&offsets) {
                    let at = start as f64 + (centre + k as f64 * frame_step) * speed;
                    hot[(i * frames + f) * v + u.label_at(at)] = 1.0;
                }
            }
        }
        let wave = Tensor::<2>::from_data(TensorData::new(wave, [b, len]), &self.device);
        let target = |hot: Vec<f32>| {
            Tensor::<3>::from_data(TensorData::new(hot, [b, frames, v]), &self.device)
        };
        let hidden = self.model.hidden(wave, self.interpolated_frames(len));
        let log_probs = PhonemeClassifier::log_probs(&self.model.lm_head, hidden.clone());
        let predicted = HostTensor::from_tensor(log_probs.clone().argmax(2).float());
        let mut loss = -(log_probs * target(one_hot)).sum() / (b * frames) as f64;
        if !offsets.is_empty() {
            let weight = self.config.context_weight / (offsets.len() * b * frames) as f64;
            for (head, hot) in self.model.context_heads.iter().zip(context_hot) {
                let log_probs = PhonemeClassifier::log_probs(head, hidden.clone());
                loss = loss - (log_probs * target(hot)).sum() * weight;
            }
        }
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
        self.ema_update();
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

    fn ema_update(&mut self) {
        if let Some(ema) = &mut self.ema {
            ema_update(self.step, self.config.ema_decay, ema, &self.weights);
        }
    }

    /// The model that is validated and exported: the moving average where there is one, else
    /// the last weights.
    pub fn exported_model(&self) -> PhonemeClassifier {
        match &self.ema {
            Some(ema) => {
                assign_params(self.model.clone(), ema).expect("same structure as the weights")
            }
            None => self.model.clone(),
        }
    }

    /// Frame accuracy on whole utterances (held-out speech), no speed perturbation, at the
    /// training rate: the fraction of frames whose most likely class is the phoneme at their
    /// receptive field's centre ([`Self::frame_centres`]).
    pub fn accuracy(&self, utterances: &[LabelledUtterance]) -> FrameAccuracy {
        self.accuracy_at(utterances, 0)
            .expect("offset 0 is the centre head, always present")
    }

    /// [`Self::accuracy`] of the head of frame offset `offset` (0: `lm_head`; else one of the
    /// `context_frames` heads) against the phoneme `offset` frames away.
    pub fn accuracy_at(
        &self,
        utterances: &[LabelledUtterance],
        offset: i64,
    ) -> Result<FrameAccuracy> {
        let model = self.exported_model().valid();
        let head = if offset == 0 {
            &model.lm_head
        } else {
            context_offsets(self.config.context_frames)
                .iter()
                .position(|&k| k == offset)
                .map(|i| &model.context_heads[i])
                .ok_or_else(|| {
                    AudioError::Invalid(format!(
                        "no head for frame offset {offset} (context_frames = {})",
                        self.config.context_frames
                    ))
                })?
        };
        let device = model.lm_head.weight.device();
        let (mut correct, mut frames) = (0, 0);
        for u in utterances {
            let n = u.input_values.len();
            if n < self.model_config.receptive_field() {
                continue;
            }
            let wave =
                Tensor::<2>::from_data(TensorData::new(u.input_values.clone(), [1, n]), &device);
            let hidden = model.hidden(wave, self.interpolated_frames(n));
            let predicted = HostTensor::from_tensor(
                PhonemeClassifier::log_probs(head, hidden).argmax(2).float(),
            );
            let centres = self.frame_centres(n);
            let step = self.frame_spacing(&centres);
            for (p, centre) in predicted.data.iter().zip(centres) {
                correct += usize::from(*p as usize == u.label_at(centre + offset as f64 * step));
            }
            frames += predicted.data.len();
        }
        Ok(FrameAccuracy { correct, frames })
    }

    /// Writes weights, Adam moments, the moving average and the step (safetensors; metadata
    /// `step`).
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, &HostTensor)> = Vec::new();
        let groups = [
            ("weights", Some(&self.weights)),
            ("adam.m", Some(&self.adam_m)),
            ("adam.v", Some(&self.adam_v)),
            ("ema", self.ema.as_ref()),
        ];
        for (group, map) in groups.iter().filter_map(|(g, m)| m.map(|m| (g, m))) {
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
        let problem = |message: String| {
            AudioError::from(TensorError::Weights {
                path: path.into(),
                problems: vec![message],
            })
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
        let read = |prefix: &str| -> Result<BTreeMap<String, HostTensor>> {
            let mut group = BTreeMap::new();
            for (key, like) in &self.weights {
                let t = file.get(&format!("{prefix}/{key}"), &like.shape)?;
                group.insert(key.clone(), t.clone());
            }
            Ok(group)
        };
        let (weights, m, v) = (read("weights")?, read("adam.m")?, read("adam.v")?);
        // The run's fingerprint holds ema_decay, so a checkpoint of this run has the average
        // exactly when the configuration asks for it.
        let ema = self.ema.as_ref().map(|_| read("ema")).transpose()?;
        self.model = assign_params(self.model.clone(), &weights).map_err(|problems| {
            AudioError::from(TensorError::Weights {
                path: path.into(),
                problems,
            })
        })?;
        (self.weights, self.adam_m, self.adam_v, self.ema, self.step) = (weights, m, v, ema, step);
        Ok(())
    }

    /// Writes `config.json`, `model.safetensors` (Hugging Face keys, `lm_head.*` included) and
    /// `vocab.json` into `dir`: a folder every `--wav2vec2` flag reads. With `ema_decay` the
    /// weights are the moving average.
    pub fn export(&self, dir: &Path) -> Result<()> {
        let model = self.exported_model();
        let mut tensors = hf_tensors(&model.wav2vec2, &self.model_config);
        tensors.insert(
            "lm_head.weight".into(),
            HostTensor::from_tensor(model.lm_head.weight.val().transpose()),
        );
        if let Some(bias) = &model.lm_head.bias {
            tensors.insert("lm_head.bias".into(), HostTensor::from_tensor(bias.val()));
        }
        loader::save_hf(dir, &self.model_config, &tensors)?;
        let json = self.vocab.to_json();
        facetalk_tensor::atomic_write(dir.join("vocab.json"), |w| {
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
