//! Inference: a trained model read from its checkpoint, sampling expression sequences for
//! speech (paper Sec. 3.3, Eq. 10 guidance; samplers in [`crate::sample`]).

use std::path::Path;

use burn::prelude::*;
use facetalk_optim::assign_params;
use facetalk_tensor::{HostTensor, TensorFile};

use crate::checkpoint::{Checkpoint, Normalization};
use crate::config::{DiffusionConfig, SampleConfig};
use crate::data::AudioEncoderId;
use crate::model::Denoiser;
use crate::sample::{Continuation, GuidedDenoiser, run_sampler};
use crate::schedule::CosineSchedule;
use crate::{DiffusionError, Result};

/// A trained model ready to sample: the denoiser (EMA weights), its schedule and normalisation.
#[derive(Debug)]
pub struct DiffusionModel {
    pub config: DiffusionConfig,
    pub denoiser: Denoiser,
    pub schedule: CosineSchedule,
    pub normalization: Normalization,
    pub head_model: Option<String>,
    pub audio_encoder: Option<AudioEncoderId>,
    pub fps: f64,
    pub step: usize,
}

impl DiffusionModel {
    /// Loads a checkpoint for sampling, with its EMA weights (or the raw ones if it has none).
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<Self> {
        Self::from_file(&TensorFile::open(path)?, device)
    }

    pub fn from_file(file: &TensorFile, device: &Device) -> Result<Self> {
        Self::from_checkpoint(&Checkpoint::from_file(file)?, device)
    }

    pub fn from_checkpoint(checkpoint: &Checkpoint, device: &Device) -> Result<Self> {
        let config = checkpoint.config.clone();
        config.model.validate().map_err(DiffusionError::Config)?;
        let weights = if checkpoint.ema.is_empty() {
            &checkpoint.weights
        } else {
            &checkpoint.ema
        };
        let denoiser = assign_params(config.model.init(device), weights)
            .map_err(|problems| checkpoint.weights_error(problems))?
            .valid();
        Ok(Self {
            schedule: CosineSchedule::new(&config.schedule),
            denoiser,
            normalization: checkpoint.normalization.clone(),
            head_model: checkpoint.head_model.clone(),
            audio_encoder: checkpoint.audio_encoder.clone(),
            fps: checkpoint.fps,
            step: checkpoint.step,
            config,
        })
    }

    fn check_audio(&self, audio: &HostTensor) -> Result<()> {
        let expected = self.config.model.audio_dim;
        if audio.shape.len() != 2 || audio.shape[1] != expected || audio.shape[0] == 0 {
            return Err(DiffusionError::Shape(format!(
                "audio features are {:?}, the model expects [frames, {expected}]",
                audio.shape
            )));
        }
        Ok(())
    }

    /// `samples` expression sequences [N, d_exp] for audio features [N, d_audio].
    pub fn sample(
        &self,
        audio: &HostTensor,
        samples: usize,
        config: &SampleConfig,
        device: &Device,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<HostTensor>> {
        self.check_audio(audio)?;
        let d = self.config.model.expression_dim;
        let guided = GuidedDenoiser::new(&self.denoiser, audio, d, samples, config, device)?;
        let mut x0 = run_sampler(&guided, &self.schedule, config, progress)?;
        self.normalization.denormalize(&mut x0);
        let n = audio.shape[0];
        Ok(x0
            .chunks_exact(n * d)
            .map(|c| HostTensor::new(vec![n, d], c.to_vec()))
            .collect())
    }

    /// One expression sequence [N, d_exp] for audio features [N, d_audio] whose first frames
    /// are `known` [P, d_exp] (codes already shown): the rest is drawn as their continuation
    /// ([`Continuation`]); the first P frames of the result are `known`.
    pub fn continue_sequence(
        &self,
        audio: &HostTensor,
        known: &HostTensor,
        config: &SampleConfig,
        device: &Device,
    ) -> Result<HostTensor> {
        self.check_audio(audio)?;
        let (n, d) = (audio.shape[0], self.config.model.expression_dim);
        let known_frames = known.shape.first().copied().unwrap_or(0);
        if known.shape.len() != 2 || known.shape[1] != d || known_frames > n {
            return Err(DiffusionError::Shape(format!(
                "known codes are {:?}, expected [at most {n}, {d}]",
                known.shape
            )));
        }
        let mut prefix = known.data.clone();
        self.normalization.normalize(&mut prefix);
        let guided = GuidedDenoiser::new(&self.denoiser, audio, d, 1, config, device)?;
        let continued = Continuation::new(&guided, &prefix, known_frames, n, d)?;
        let mut x0 = run_sampler(&continued, &self.schedule, config, &mut |_, _| {})?;
        self.normalization.denormalize(&mut x0);
        // Exactly the codes given, not their round trip through the normalisation.
        x0[..known.data.len()].copy_from_slice(&known.data);
        Ok(HostTensor::new(vec![n, d], x0))
    }
}
