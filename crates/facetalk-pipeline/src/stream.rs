//! Live animation: expression codes for speech as it arrives, each frame emitted as soon as it
//! is final.
//!
//! The audio is cut into updates of `update_ms`. At each update boundary B (in samples) the
//! frames whose instant lies at least `lookahead_ms` before B are final. The update encodes the
//! window from `audio_context_s` before the oldest frame it samples up to B
//! ([`facetalk_audio::wav2vec2::FeatureStream`]) and samples the frames from
//! `motion_context_frames` before the first new one up to the last final one. The already
//! emitted frames among them are known: the sampler inpaints them at every
//! denoising step ([`facetalk_diffusion::sample::Continuation`]), so the new frames continue
//! the motion shown. The look-ahead reaches the motion through the encoder: with the paper's
//! alignment mask a frame's motion hears its own audio only and follows the frames before it,
//! so no frame past the final ones is drawn (without the mask they are drawn, for their audio,
//! and thrown away).
//!
//! Updates fall on fixed sample counts, whatever the sizes of the chunks the audio comes in,
//! so a stream's output depends on its audio, its settings and `--seed` only.
//!
//! Latency of a frame is the lookahead, the wait for its update's boundary (up to one update)
//! and the update's compute time.

use std::collections::VecDeque;
use std::time::Instant;

use facetalk_audio::WAV2VEC2_RATE;
use facetalk_audio::wav2vec2::FeatureStream;
use facetalk_diffusion::SampleConfig;
use facetalk_tensor::HostTensor;
use serde::{Deserialize, Serialize};

use crate::animate::{AnimateOptions, Animator};
use crate::error::{PipelineError, Result};

/// Every number that sets a stream's latency (`configs/stream.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamConfig {
    /// Audio after a frame's instant that must have arrived before the frame is drawn (ms).
    pub lookahead_ms: f64,
    /// Audio between two updates (ms): each update draws the frames its audio made final.
    pub update_ms: f64,
    /// Past audio each encoder window reaches back from its oldest frame (s).
    pub audio_context_s: f64,
    /// Emitted frames each update is conditioned on (the motion it continues).
    pub motion_context_frames: usize,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            lookahead_ms: 200.0,
            update_ms: 80.0,
            audio_context_s: 2.0,
            motion_context_frames: 12,
        }
    }
}

impl StreamConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| {
            Err(PipelineError::Invalid(format!(
                "stream setting {what} must be a finite non-negative number, found {v}"
            )))
        };
        for (what, v) in [
            ("lookahead_ms", self.lookahead_ms),
            ("audio_context_s", self.audio_context_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, v);
            }
        }
        if !(self.update_ms.is_finite() && self.update_ms >= 1.0) {
            return Err(PipelineError::Invalid(format!(
                "stream setting update_ms must be at least 1 ms, found {}",
                self.update_ms
            )));
        }
        Ok(())
    }

    fn samples(ms: f64) -> usize {
        (ms * WAV2VEC2_RATE as f64 / 1000.0).round() as usize
    }
}

/// One emitted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamFrame {
    pub index: usize,
    /// The frame's instant in the audio (s).
    pub time_s: f64,
    /// Expression code (the head model's).
    pub code: Vec<f32>,
    /// The update that drew it (0, 1, ...): frames of two updates meet at a seam.
    pub update: u64,
}

impl StreamFrame {
    /// The 16 kHz sample at the frame's instant.
    pub fn sample(&self) -> usize {
        (self.time_s * WAV2VEC2_RATE as f64).round() as usize
    }
}

/// A live animation of one voice: push audio, receive final frames.
pub struct Streamer<'a> {
    animator: &'a Animator,
    config: StreamConfig,
    sample: SampleConfig,
    features: FeatureStream<'a>,
    /// Audio received beyond the next boundary.
    pending: VecDeque<f32>,
    next_boundary: usize,
    emitted: usize,
    /// The last `motion_context_frames` emitted codes.
    recent: VecDeque<Vec<f32>>,
    updates: u64,
    finished: bool,
    /// Seconds of the updates not yet taken ([`Self::take_update_seconds`]).
    update_seconds: Vec<f64>,
}

impl<'a> Streamer<'a> {
    pub fn new(
        animator: &'a Animator,
        config: StreamConfig,
        options: &AnimateOptions,
    ) -> Result<Self> {
        config.validate()?;
        options.validate()?;
        let encoder = &animator.models.encoder.model;
        let features = FeatureStream::new(encoder, animator.fps(), config.audio_context_s)?;
        Ok(Self {
            animator,
            sample: animator.sample_config(options),
            features,
            pending: VecDeque::new(),
            next_boundary: StreamConfig::samples(config.update_ms),
            emitted: 0,
            recent: VecDeque::new(),
            updates: 0,
            finished: false,
            update_seconds: Vec::new(),
            config,
        })
    }

    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// Frames emitted so far.
    pub fn emitted(&self) -> usize {
        self.emitted
    }

    /// The compute time of each update since the last call, seconds.
    pub fn take_update_seconds(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.update_seconds)
    }

    /// Appends 16 kHz samples; returns the frames that became final, in order.
    pub fn push(&mut self, samples: &[f32]) -> Result<Vec<StreamFrame>> {
        if self.finished {
            return Err(PipelineError::Invalid(
                "audio pushed to a stream that has finished".into(),
            ));
        }
        self.pending.extend(samples);
        let mut out = Vec::new();
        while self.features.received() + self.pending.len() >= self.next_boundary {
            let take = self.next_boundary - self.features.received();
            let chunk: Vec<f32> = self.pending.drain(..take).collect();
            self.features.push(&chunk);
            let lookahead = StreamConfig::samples(self.config.lookahead_ms) as f64;
            let boundary = self.next_boundary as f64;
            // Frames whose instant lies `lookahead` before the boundary.
            let fps = self.animator.fps();
            let ready = if boundary >= lookahead {
                ((boundary - lookahead) * fps / WAV2VEC2_RATE as f64).floor() as usize + 1
            } else {
                0
            };
            out.extend(self.update(ready.min(self.features.available()))?);
            self.next_boundary += StreamConfig::samples(self.config.update_ms);
        }
        Ok(out)
    }

    /// No more audio: emits the frames still to come, up to `round(seconds * fps)` in all.
    pub fn finish(&mut self) -> Result<Vec<StreamFrame>> {
        if self.finished {
            return Ok(Vec::new());
        }
        let rest: Vec<f32> = self.pending.drain(..).collect();
        self.features.push(&rest);
        self.features.end();
        self.finished = true;
        let total = self.features.total_frames().unwrap_or(0);
        if total == 0 && self.emitted == 0 {
            return Err(PipelineError::Invalid(format!(
                "{} samples of audio make no frame at {} fps",
                self.features.received(),
                self.animator.fps()
            )));
        }
        self.update(total)
    }

    /// Samples the frames up to `ready` (up to the newest the audio reaches where every frame
    /// hears all the window's audio) and emits the new ones.
    fn update(&mut self, ready: usize) -> Result<Vec<StreamFrame>> {
        if ready <= self.emitted {
            return Ok(Vec::new());
        }
        let started = Instant::now();
        let known = self.recent.len();
        let first = self.emitted - known;
        // With the alignment mask (Eq. 7) a frame's motion depends on its own audio and the
        // frames before it only, so frames past the final ones would change nothing: the
        // look-ahead reaches the denoiser through the encoder alone. Without the mask every
        // frame hears the whole window's audio.
        let model = &self.animator.models.diffusion.model;
        let causal = model.config.model.alignment_mask;
        let end = if causal {
            ready
        } else {
            self.features.available().max(ready)
        };
        let audio = self.features.features(first..end)?;
        let d = model.config.model.expression_dim;
        let known_codes = HostTensor::new(
            vec![known, d],
            self.recent.iter().flatten().copied().collect(),
        );
        let mut config = self.sample.clone();
        // Each update draws its own noise, reproducibly.
        config.seed = self
            .sample
            .seed
            .wrapping_add(self.updates.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let update = self.updates;
        self.updates += 1;
        let codes =
            model.continue_sequence(&audio, &known_codes, &config, self.animator.device())?;
        let mut out = Vec::with_capacity(ready - self.emitted);
        for f in self.emitted..ready {
            let code = codes.data[(f - first) * d..(f - first + 1) * d].to_vec();
            self.recent.push_back(code.clone());
            if self.recent.len() > self.config.motion_context_frames {
                self.recent.pop_front();
            }
            out.push(StreamFrame {
                index: f,
                time_s: f as f64 / self.animator.fps(),
                code,
                update,
            });
        }
        self.update_seconds.push(started.elapsed().as_secs_f64());
        self.emitted = ready;
        Ok(out)
    }
}

/// When each stretch of audio arrived, to time the frames made from it.
#[derive(Debug, Default)]
pub struct Arrivals {
    /// (samples received in all, when they had arrived)
    marks: VecDeque<(usize, Instant)>,
    received: usize,
}

impl Arrivals {
    /// `samples` more samples arrived at `at`.
    pub fn record(&mut self, samples: usize, at: Instant) {
        self.received += samples;
        self.marks.push_back((self.received, at));
    }

    /// When sample `s` arrived (a sample past the end: when the last arrived). Asked in
    /// increasing order of `s`, so older marks are dropped.
    pub fn of(&mut self, s: usize) -> Option<Instant> {
        while self.marks.len() > 1 && self.marks[0].0 <= s {
            self.marks.pop_front();
        }
        self.marks.front().map(|m| m.1)
    }
}
