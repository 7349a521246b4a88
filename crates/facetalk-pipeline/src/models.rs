//! The three models of the pipeline, each with where it came from, and the checks that they
//! belong together: the encoder the diffusion model was trained on, the code size the head
//! model takes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::*;
use facetalk_audio::{FrameRate, Wav2Vec2, WindowConfig, load_wav_16k};
use facetalk_diffusion::{AudioEncoderId, DiffusionModel, SampleConfig};
use facetalk_kernels::Precision;
use facetalk_nphm::{HeadModel as _, NphmModel};
use facetalk_tensor::HostTensor;

use crate::codes::{CodeKind, ExpressionSequence, read_code};
use crate::error::{Context, PipelineError, Result};
use crate::progress::{Progress, Stage};
use crate::sampling::provenance;
use crate::source::{Source, sha256};

/// A head model (NPHM, DPHM or the parametric head).
pub struct Head {
    pub model: NphmModel,
    pub source: Source,
}

impl Head {
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let model = facetalk_nphm::load(path, device)
            .context(|| format!("loading head model {}", path.display()))?;
        Ok(Self {
            model,
            source: Source::File(path.into()),
        })
    }
}

impl Head {
    /// A latent code file of the length this head model takes, as a tensor on `device`.
    pub fn code(&self, path: &Path, kind: CodeKind, device: &Device) -> Result<Tensor<1>> {
        let info = self.model.info();
        let len = match kind {
            CodeKind::Identity => info.identity_dim,
            CodeKind::Expression => info.expression_dim,
        };
        let v = read_code(path, kind, len)?;
        Ok(Tensor::from_data(TensorData::new(v, [len]), device))
    }
}

/// A diffusion model trained with `facetalk train`.
pub struct Diffusion {
    pub model: DiffusionModel,
    pub source: Source,
}

impl Diffusion {
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let model = DiffusionModel::load(path, device)
            .context(|| format!("loading diffusion model {}", path.display()))?;
        tracing::info!(
            step = model.step,
            expression_dim = model.config.model.expression_dim,
            head_model = model.head_model.as_deref().unwrap_or("unknown"),
            "diffusion model"
        );
        Ok(Self {
            model,
            source: Source::File(path.into()),
        })
    }
}

impl Diffusion {
    /// `samples` expression sequences for `features` [N, hidden] with `config`, recording
    /// `source` and `producer` (docs/formats.md).
    #[allow(clippy::too_many_arguments)]
    pub fn sample(
        &self,
        features: &HostTensor,
        source: &str,
        config: &SampleConfig,
        samples: usize,
        producer: &str,
        device: &Device,
        progress: &dyn Progress,
    ) -> Result<Vec<ExpressionSequence>> {
        let started = Instant::now();
        let codes = self
            .model
            .sample(features, samples, config, device, &mut |done, total| {
                progress.update(Stage::Sample, done, total)
            })
            .context(|| format!("sampling with {}", self.source.name()))?;
        progress.finish(Stage::Sample);
        tracing::info!(
            frames = features.shape[0],
            sampler = ?config.sampler,
            seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
            "sampled"
        );
        let metadata = provenance(
            source,
            &self.source.name(),
            self.model.head_model.as_deref(),
            config,
            producer,
        );
        Ok(codes
            .into_iter()
            .map(|codes| ExpressionSequence {
                codes,
                fps: self.model.fps,
                metadata: metadata.clone(),
            })
            .collect())
    }
}

/// A wav2vec 2.0 encoder, with the SHA-256 of its weights (what a diffusion model trained on
/// its features records of it).
pub struct Encoder {
    pub model: Wav2Vec2,
    pub source: Source,
    pub sha256: String,
}

impl Encoder {
    /// A Hugging Face wav2vec 2.0 folder (`config.json` + `model.safetensors`).
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        Ok(Self {
            model: Wav2Vec2::load(dir, device)
                .context(|| format!("loading wav2vec 2.0 from {}", dir.display()))?,
            source: Source::File(dir.into()),
            sha256: sha256(&dir.join("model.safetensors"))?,
        })
    }

    /// The same encoder with its products in `precision`.
    pub fn with_precision(mut self, precision: Precision) -> Result<Self> {
        self.model = self.model.with_precision(precision)?;
        Ok(self)
    }

    pub fn name(&self) -> String {
        self.source.name()
    }

    /// What a diffusion model trained on this encoder's features records of it.
    pub fn id(&self) -> AudioEncoderId {
        AudioEncoderId {
            name: self.name(),
            sha256: Some(self.sha256.clone()),
        }
    }

    /// Features [N, hidden] of a WAV file at `rate`, and its duration in seconds.
    pub fn encode(
        &self,
        wav_path: &Path,
        rate: FrameRate,
        window: &WindowConfig,
        progress: &dyn Progress,
    ) -> Result<(HostTensor, f64)> {
        let wav = load_wav_16k(wav_path)?;
        tracing::info!(
            input = %wav_path.display(),
            seconds = format!("{:.2}", wav.duration_s()),
            "encoding"
        );
        let features = self
            .model
            .encode_reporting(&wav, rate, window, &mut |done, total| {
                progress.update(Stage::Encode, done, total)
            })
            .context(|| format!("encoding {}", wav_path.display()))?;
        progress.finish(Stage::Encode);
        Ok((features, wav.duration_s()))
    }

    /// Features of a WAV file at `model`'s frame rate, for sampling.
    pub fn features_for(
        &self,
        model: &DiffusionModel,
        wav: &Path,
        progress: &dyn Progress,
    ) -> Result<HostTensor> {
        let rate = FrameRate::Fps(model.fps);
        Ok(self
            .encode(wav, rate, &WindowConfig::default(), progress)?
            .0)
    }

    /// Refuses to serve `model` if it was trained on another encoder's features, by the hash
    /// of the weights (a model written before the hash only warns on a different name).
    pub fn check_serves(&self, model: &DiffusionModel) -> Result<()> {
        let Some(trained) = &model.audio_encoder else {
            return Ok(());
        };
        match &trained.sha256 {
            Some(sha) if *sha != self.sha256 => Err(PipelineError::Incompatible(format!(
                "the diffusion model was trained on the features of {} (weights sha256 {}), not \
                 of {} (sha256 {}): another encoder's features give motion unrelated to the \
                 speech; pass the encoder it was trained on with --wav2vec2",
                trained.name,
                &sha[..12.min(sha.len())],
                self.name(),
                &self.sha256[..12]
            ))),
            None if trained.name != self.name() => {
                tracing::warn!(
                    trained_with = %trained.name, using = %self.name(),
                    "the audio encoder differs from the model's"
                );
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// Where each model of [`Models`] is; `None`: the bundled demo's
/// ([`crate::demo::load_or_bundled`]).
#[derive(Debug, Clone, Default)]
pub struct ModelPaths {
    pub head: Option<PathBuf>,
    pub diffusion: Option<PathBuf>,
    pub wav2vec2: Option<PathBuf>,
}

/// Head model, diffusion model and audio encoder of one animation.
pub struct Models {
    pub head: Head,
    pub diffusion: Diffusion,
    pub encoder: Encoder,
}

impl Models {
    /// Refuses models that were not trained together: the diffusion model's code size against
    /// the head model's, its encoder against the one given.
    pub fn check(&self) -> Result<()> {
        let code_dim = self.diffusion.model.config.model.expression_dim;
        let head_dim = self.head.model.info().expression_dim;
        if code_dim != head_dim {
            return Err(PipelineError::Incompatible(format!(
                "the diffusion model makes {code_dim}-d expression codes, the head model \
                 expects {head_dim}: they were not trained together"
            )));
        }
        self.encoder.check_serves(&self.diffusion.model)
    }
}
