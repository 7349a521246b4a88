//! Encoding whole utterances: exact chunked convolutions, resampling of the conv features to the
//! animation frame rate (FaceFormer / FaceTalk), and windowed attention for long audio.

use std::path::Path;
use std::sync::OnceLock;

use burn::prelude::*;
use facetalk_kernels::Precision;
pub use facetalk_kernels::window_starts;
use facetalk_tensor::HostTensor;
use serde::{Deserialize, Serialize};

use super::config::Wav2Vec2Config;
use super::host::{HostEncoder, HostFeatureEncoder};
use super::interpolate::{interpolate_frames, interpolated_position};
use super::loader;
use super::model::{ChannelStats, Wav2Vec2Model, normalize_waveform};
use crate::error::{AudioError, Result};
use crate::wav::{WAV2VEC2_RATE, Waveform};

/// Output frame rate of [`Wav2Vec2::encode`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameRate {
    /// The encoder's own rate (50 Hz: one frame per 320 samples, `floor((n - 400) / 320) + 1`).
    Native,
    /// `round(seconds * fps)` frames, seconds = samples / 16000 (FaceTalk: 24 fps).
    Fps(f64),
    /// Exactly this many frames (training: the motion sequence's length).
    Frames(usize),
}

impl FrameRate {
    /// Frame count for a clip of `samples` 16 kHz samples.
    pub fn frames(self, config: &Wav2Vec2Config, samples: usize) -> usize {
        match self {
            Self::Native => config.num_frames(samples),
            Self::Fps(fps) => (samples as f64 * fps / WAV2VEC2_RATE as f64).round() as usize,
            Self::Frames(n) => n,
        }
    }

    /// Each frame of a clip of `samples` at this rate as the 16 kHz sample it stands for: the
    /// receptive-field centre of the native frame it is, or of the fractional one it is
    /// interpolated at. Phoneme labels are read there, in training and in evaluation alike.
    pub fn centres(self, config: &Wav2Vec2Config, samples: usize) -> Vec<f64> {
        let native = config.num_frames(samples);
        let hop = config.hop_samples() as f64;
        let centre = (config.receptive_field() / 2) as f64;
        match self {
            Self::Native => (0..native).map(|f| f as f64 * hop + centre).collect(),
            _ => {
                let n_out = self.frames(config, samples);
                (0..n_out)
                    .map(|j| interpolated_position(j, native, n_out) * hop + centre)
                    .collect()
            }
        }
    }
}

/// Long-audio policy. Attention cost and memory are quadratic in length, so clips longer than
/// `window_s` are encoded in overlapping windows whose outputs are cross-faded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindowConfig {
    /// Longest clip encoded in one pass, seconds.
    pub window_s: f64,
    /// Overlap of consecutive windows, seconds (must be below half the window).
    pub overlap_s: f64,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            window_s: 20.0,
            overlap_s: 4.0,
        }
    }
}

impl WindowConfig {
    /// A window long enough that nothing is split (for references and tests).
    pub fn single_pass() -> Self {
        Self {
            window_s: f64::INFINITY,
            overlap_s: 0.0,
        }
    }
}

/// The audio stage's settings (`configs/audio.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AudioConfig {
    /// Animation frame rate of the features (the paper's 24 fps).
    pub fps: f64,
    pub window: WindowConfig,
}

impl Default for AudioConfig {
    fn default() -> Self {
        Self {
            fps: 24.0,
            window: WindowConfig::default(),
        }
    }
}

/// A loaded encoder with the device it runs on.
#[derive(Debug)]
pub struct Wav2Vec2 {
    pub config: Wav2Vec2Config,
    /// Read-only once loaded, so that the host copies below always match it.
    model: Wav2Vec2Model,
    pub device: Device,
    /// Whether the CPU runs the model on host slices ([`super::host`]).
    host_ops: bool,
    /// The host path's matrix products.
    precision: Precision,
    /// The host copies of the model, made on first use (wav2vec2-base: 360 MB).
    host: OnceLock<(HostFeatureEncoder, HostEncoder)>,
}

impl Wav2Vec2 {
    /// Loads a Hugging Face checkpoint folder (`config.json` + `model.safetensors`).
    pub fn load(dir: impl AsRef<Path>, device: &Device) -> Result<Self> {
        let (config, model) = loader::load(dir.as_ref(), device)?;
        Ok(Self::new(config, model, device))
    }

    pub fn new(config: Wav2Vec2Config, model: Wav2Vec2Model, device: &Device) -> Self {
        Self {
            config,
            model,
            device: device.clone(),
            host_ops: true,
            precision: Precision::F32,
            host: OnceLock::new(),
        }
    }

    /// The model (read-only: the host copies are made from it once).
    pub fn model(&self) -> &Wav2Vec2Model {
        &self.model
    }

    /// Whether encoding runs on the host copies (the CPU, unless Burn ops were asked for).
    fn runs_on_host(&self) -> bool {
        self.host_ops && facetalk_kernels::activation::is_flex(&self.device)
    }

    /// The host copies, where the model runs on the CPU.
    fn host(&self) -> Option<&(HostFeatureEncoder, HostEncoder)> {
        self.runs_on_host().then(|| {
            self.host.get_or_init(|| {
                (
                    HostFeatureEncoder::new(
                        &self.model.feature_extractor,
                        &self.config,
                        self.precision,
                    ),
                    HostEncoder::new(&self.model, &self.config, self.precision),
                )
            })
        })
    }

    /// Runs every stage through Burn ops on the CPU too (the reference for the host path), in
    /// f32.
    pub fn with_burn_ops(mut self) -> Self {
        self.host_ops = false;
        self.precision = Precision::F32;
        self
    }

    /// The convolutions' and linear layers' products in `precision` (`bf16`: operands rounded
    /// to bfloat16, sums in f32; [`facetalk_kernels::bf16`]). bf16 runs on the CPU's host path
    /// only: on another device, or with Burn ops, it is an error.
    pub fn with_precision(mut self, precision: Precision) -> Result<Self> {
        if precision != Precision::F32 && !self.runs_on_host() {
            return Err(AudioError::Invalid(format!(
                "precision {precision} runs on the CPU (flex) device only, not {:?}",
                self.device
            )));
        }
        self.precision = precision;
        self.host = OnceLock::new();
        Ok(self)
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Conv features of a normalised waveform, [T, C] at the native rate (after the last GELU,
    /// before `feature_projection`). The waveform is processed in chunks of `chunk_frames`
    /// output frames; each chunk gets the samples its frames see, and the first layer's
    /// GroupNorm uses statistics of the whole utterance, so any chunking gives the single-pass
    /// result up to float rounding.
    pub fn conv_features(&self, input_values: &[f32], chunk_frames: usize) -> Result<HostTensor> {
        self.conv_features_reporting(input_values, chunk_frames, &mut |_| {})
    }

    /// [`Self::conv_features`], calling `done(chunks)` after each chunk.
    fn conv_features_reporting(
        &self,
        input_values: &[f32],
        chunk_frames: usize,
        done: &mut dyn FnMut(usize),
    ) -> Result<HostTensor> {
        let c = &self.config;
        let total = c.num_frames(input_values.len());
        if total == 0 {
            return Err(AudioError::Invalid(format!(
                "{} samples give no wav2vec 2.0 frame (at least {} needed)",
                input_values.len(),
                c.receptive_field()
            )));
        }
        let chunk_frames = chunk_frames.clamp(1, total);
        let fe = &self.model.feature_extractor;
        let host = self.host().map(|(features, _)| features);
        let stats = match fe.group_norm {
            Some(_) if chunk_frames < total => {
                Some(self.first_layer_stats(input_values, chunk_frames, host))
            }
            _ => None,
        };
        let (hop, field) = (c.hop_samples(), c.receptive_field());
        let channels = *c.conv_dim.last().expect("validated non-empty");
        let mut data = Vec::with_capacity(total * channels);
        for start in (0..total).step_by(chunk_frames) {
            let end = (start + chunk_frames).min(total);
            // The last chunk takes the tail too: those samples make no frame, but in a single
            // pass they enter the first layer's GroupNorm statistics.
            let stop = if end == total {
                input_values.len()
            } else {
                hop * (end - 1) + field
            };
            let samples = &input_values[hop * start..stop];
            match &host {
                Some(host) => data.extend(host.forward(samples, stats.as_ref())),
                None => {
                    let h = fe.forward(self.wave_tensor(samples), stats.as_ref());
                    // [1, C, T] -> [T, C]
                    data.extend(HostTensor::from_tensor(h.squeeze_dim::<2>(0).transpose()).data);
                }
            }
            debug_assert_eq!(data.len(), end * channels);
            done(1);
        }
        Ok(HostTensor::new(vec![total, channels], data))
    }

    /// GroupNorm statistics of the first conv layer over the whole utterance, in chunks.
    fn first_layer_stats(
        &self,
        input_values: &[f32],
        chunk_frames: usize,
        host: Option<&HostFeatureEncoder>,
    ) -> ChannelStats {
        let c = &self.config;
        let (k, s) = (c.conv_kernel[0], c.conv_stride[0]);
        let positions = (input_values.len() - k) / s + 1;
        // Same memory per chunk as the main pass: `hop / s` first-layer positions per frame.
        let chunk = chunk_frames * (c.hop_samples() / s).max(1);
        let mut stats: Option<ChannelStats> = None;
        for p in (0..positions).step_by(chunk) {
            let q = (p + chunk).min(positions);
            let wave = &input_values[s * p..s * (q - 1) + k];
            let part = match host {
                Some(host) => ChannelStats::of_rows(&host.first_conv(wave), host.channels()),
                None => {
                    let fe = &self.model.feature_extractor;
                    ChannelStats::of(&fe.first_conv(self.wave_tensor(wave)))
                }
            };
            stats = Some(match stats {
                Some(acc) => acc.merge(part),
                None => part,
            });
        }
        stats.expect("at least one position")
    }

    fn wave_tensor(&self, samples: &[f32]) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(samples.to_vec(), [1, 1, samples.len()]),
            &self.device,
        )
    }

    /// Feature projection + encoder on conv features [T, C] -> [T, H] in one pass.
    pub fn encode_features(&self, features: &HostTensor) -> HostTensor {
        if let Some((_, host)) = self.host() {
            let hidden = host.forward(&features.data);
            let frames = features.shape[0];
            return HostTensor::new(vec![frames, hidden.len() / frames.max(1)], hidden);
        }
        let x = features
            .to_tensor::<2>(&self.device)
            .expect("features are [T, C]")
            .unsqueeze_dim(0);
        let (hidden, _) = self.model.feature_projection.forward(x);
        HostTensor::from_tensor(self.model.encoder.forward(hidden).squeeze_dim::<2>(0))
    }

    /// Encodes a 16 kHz waveform to features [N, H] at `rate`.
    ///
    /// Pipeline (FaceFormer's placement of the resampling): per-utterance normalisation -> conv
    /// features at 50 Hz -> linear interpolation (align_corners = true) to N frames -> feature
    /// projection -> encoder. Clips longer than `window.window_s` are encoded in overlapping
    /// windows (see [`WindowConfig`]); shorter ones in exactly one pass.
    pub fn encode(
        &self,
        wav: &Waveform,
        rate: FrameRate,
        window: &WindowConfig,
    ) -> Result<HostTensor> {
        self.encode_reporting(wav, rate, window, &mut |_, _| {})
    }

    /// [`Self::encode`], calling `progress(done, total)` as conv chunks and encoder windows
    /// finish (long audio takes minutes).
    pub fn encode_reporting(
        &self,
        wav: &Waveform,
        rate: FrameRate,
        window: &WindowConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<HostTensor> {
        if wav.sample_rate != WAV2VEC2_RATE {
            return Err(AudioError::Invalid(format!(
                "wav2vec 2.0 needs 16 kHz audio, got {} Hz (resample first)",
                wav.sample_rate
            )));
        }
        let n_out = rate.frames(&self.config, wav.samples.len());
        if n_out == 0 {
            return Err(AudioError::Invalid(format!(
                "{:.3} s of audio gives no output frame at {rate:?}",
                wav.duration_s()
            )));
        }
        let input_values = normalize_waveform(&wav.samples);
        let native_fps = self.config.native_fps();
        let chunk_frames = frames_in(window.window_s, native_fps);
        let out_fps = n_out as f64 / wav.duration_s();
        // At least two frames per window, so consecutive windows can overlap and still advance.
        let win = frames_in(window.window_s, out_fps).max(2);
        let overlap = frames_in(window.overlap_s, out_fps).min((win - 1) / 2);
        let total = self
            .config
            .num_frames(input_values.len())
            .div_ceil(chunk_frames)
            + window_starts(n_out, win, overlap.max(1)).len();
        let mut finished = 0;
        let mut done = |units: usize| {
            finished += units;
            progress(finished, total);
        };
        let native = self.conv_features_reporting(&input_values, chunk_frames, &mut done)?;
        let features = match rate {
            FrameRate::Native => native,
            _ => interpolate_frames(&native, n_out),
        };
        Ok(self.encode_windowed(&features, win, overlap, &mut done))
    }

    /// Encoder over windows of `win` frames overlapping by at least `overlap`, blended with
    /// weights that ramp linearly from 0 over the `overlap` frames at each interior window edge.
    fn encode_windowed(
        &self,
        features: &HostTensor,
        win: usize,
        overlap: usize,
        done: &mut dyn FnMut(usize),
    ) -> HostTensor {
        let (n, c) = (features.shape[0], features.shape[1]);
        if n <= win {
            let out = self.encode_features(features);
            done(1);
            return out;
        }
        let overlap = overlap.max(1);
        let starts = window_starts(n, win, overlap);
        let count = starts.len();
        tracing::debug!(
            frames = n,
            windows = count,
            win,
            overlap,
            "windowed encoding"
        );
        let mut acc: Vec<f32> = Vec::new();
        let mut weight_sum = vec![0.0f32; n];
        for (i, &s) in starts.iter().enumerate() {
            let slice = HostTensor::new(vec![win, c], features.data[s * c..(s + win) * c].to_vec());
            let out = self.encode_features(&slice);
            done(1);
            let h = out.shape[1];
            if acc.is_empty() {
                acc = vec![0.0; n * h];
            }
            for t in 0..win {
                let from_left = if i == 0 {
                    f32::INFINITY
                } else {
                    (t + 1) as f32
                };
                let from_right = if i + 1 == count {
                    f32::INFINITY
                } else {
                    (win - t) as f32
                };
                let w = (from_left.min(from_right) / overlap as f32).min(1.0);
                weight_sum[s + t] += w;
                for (a, &y) in acc[(s + t) * h..(s + t + 1) * h]
                    .iter_mut()
                    .zip(&out.data[t * h..(t + 1) * h])
                {
                    *a += w * y;
                }
            }
        }
        let h = acc.len() / n;
        for (t, w) in weight_sum.iter().enumerate() {
            acc[t * h..(t + 1) * h].iter_mut().for_each(|a| *a /= w);
        }
        HostTensor::new(vec![n, h], acc)
    }
}

/// Frames in `seconds` at `fps` (at least one; infinite windows stay unbounded).
pub fn frames_in(seconds: f64, fps: f64) -> usize {
    let f = seconds * fps;
    if f.is_finite() {
        f.round().max(1.0) as usize
    } else {
        usize::MAX
    }
}
