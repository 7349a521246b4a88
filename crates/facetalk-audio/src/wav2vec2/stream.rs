//! Features of speech as it arrives: wav2vec 2.0 over a sliding window of the latest audio.
//!
//! wav2vec 2.0 attends over its whole input, so a frame's feature depends on the audio on both
//! sides of it. A stream encodes, for each request, the window from `left_context` before the
//! first requested frame to the newest sample: the requested frames see that much of the past
//! and whatever future has arrived (the caller's look-ahead). Frames sit on one absolute grid,
//! frame `f` at native position `f * native_fps / fps` (what [`super::encode`]'s interpolation
//! approaches on long clips), so features of different windows describe the same instants.
//! The normalisation and the first layer's GroupNorm take the window's statistics. Samples
//! older than the context of the frames still to come are dropped: memory stays constant.

use std::ops::Range;

use facetalk_tensor::HostTensor;

use super::encode::Wav2Vec2;
use super::interpolate::interpolate_at;
use super::model::normalize_waveform;
use crate::error::{AudioError, Result};
use crate::wav::WAV2VEC2_RATE;

/// A sliding window over 16 kHz speech that yields features at the animation's frame rate.
pub struct FeatureStream<'a> {
    model: &'a Wav2Vec2,
    fps: f64,
    /// Samples of past audio a frame's window reaches back.
    context: usize,
    /// Raw samples; `buffer[0]` is absolute sample `offset`, a multiple of the hop.
    buffer: Vec<f32>,
    offset: usize,
    ended: bool,
}

impl<'a> FeatureStream<'a> {
    /// Features at `fps` with `left_context_s` seconds of past audio in every window.
    pub fn new(model: &'a Wav2Vec2, fps: f64, left_context_s: f64) -> Result<Self> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(AudioError::Invalid(format!(
                "frame rate must be positive, found {fps}"
            )));
        }
        if !(left_context_s.is_finite() && left_context_s >= 0.0) {
            return Err(AudioError::Invalid(format!(
                "left context must be a non-negative number of seconds, found {left_context_s}"
            )));
        }
        Ok(Self {
            model,
            fps,
            context: (left_context_s * WAV2VEC2_RATE as f64).round() as usize,
            buffer: Vec::new(),
            offset: 0,
            ended: false,
        })
    }

    /// Appends samples (16 kHz, in [-1, 1]).
    pub fn push(&mut self, samples: &[f32]) {
        self.buffer.extend_from_slice(samples);
    }

    /// No more audio will come: the last frames may be computed without look-ahead.
    pub fn end(&mut self) {
        self.ended = true;
    }

    /// Samples received so far.
    pub fn received(&self) -> usize {
        self.offset + self.buffer.len()
    }

    /// Frames of the whole input once it has ended: `round(seconds * fps)`, as offline.
    pub fn total_frames(&self) -> Option<usize> {
        self.ended
            .then(|| (self.received() as f64 * self.fps / WAV2VEC2_RATE as f64).round() as usize)
    }

    /// Native (50 Hz) position of animation frame `f` on the absolute grid.
    fn native_position(&self, f: usize) -> f64 {
        f as f64 * self.model.config.native_fps() / self.fps
    }

    /// Native frames the samples received so far make.
    fn native_frames(&self) -> usize {
        self.model.config.num_frames(self.received())
    }

    /// Frames whose features can be computed now: those whose position lies within the native
    /// frames received, or, once the input ended, every frame of it.
    pub fn available(&self) -> usize {
        if let Some(total) = self.total_frames() {
            return total;
        }
        let native = self.native_frames();
        if native == 0 {
            return 0;
        }
        let last = (native - 1) as f64 * self.fps / self.model.config.native_fps();
        last.floor() as usize + 1
    }

    /// Features [len, hidden] of `frames`, from the window that reaches `left_context` before
    /// their first and ends at the newest sample. Samples older than that window are dropped,
    /// so later requests must not start before `frames.start`.
    pub fn features(&mut self, frames: Range<usize>) -> Result<HostTensor> {
        let available = self.available();
        if frames.is_empty() || frames.end > available {
            return Err(AudioError::Invalid(format!(
                "features of frames {frames:?} requested, {available} available"
            )));
        }
        let config = &self.model.config;
        let hop = config.hop_samples();
        let first_sample = (self.native_position(frames.start).floor() as usize) * hop;
        let start = first_sample.saturating_sub(self.context) / hop * hop;
        if start < self.offset {
            return Err(AudioError::Invalid(format!(
                "frame {} needs samples from {start}, which were dropped (kept from {})",
                frames.start, self.offset
            )));
        }
        self.buffer.drain(..start - self.offset);
        self.offset = start;
        let wave = normalize_waveform(&self.buffer);
        let native = self.model.conv_features(&wave, usize::MAX)?;
        let count = native.shape[0];
        // Every frame whose position lies in the window goes through the transformer, the
        // look-ahead beyond `frames.end` included; the last frames of an ended input read the
        // last native frame.
        let k0 = (start / hop) as f64;
        let first = (k0 * self.fps / config.native_fps()).ceil() as usize;
        let last_position = (count - 1) as f64;
        let mut positions = Vec::new();
        let mut f = first;
        loop {
            let p = self.native_position(f) - k0;
            if p > last_position && (f >= frames.end || !self.ended) {
                break;
            }
            positions.push(p.min(last_position));
            f += 1;
        }
        if first > frames.start || first + positions.len() < frames.end {
            return Err(AudioError::Invalid(format!(
                "the window from sample {start} covers frames {first}..{}, not {frames:?}",
                first + positions.len()
            )));
        }
        let hidden = self
            .model
            .encode_features(&interpolate_at(&native, &positions));
        let h = hidden.shape[1];
        let (a, b) = (frames.start - first, frames.end - first);
        Ok(HostTensor::new(
            vec![b - a, h],
            hidden.data[a * h..b * h].to_vec(),
        ))
    }
}
