//! Training the diffusion model on a manifest of (expression codes, audio) sequences (paper
//! Sec. 4): the audio encoded once with the given encoder and cached in the run folder, the
//! run claimed by fingerprint, checkpointed and resumable exactly.

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use facetalk_audio::{FrameRate, WindowConfig};
use facetalk_diffusion::{
    DiffusionConfig, DiffusionError, Manifest, TrainData, TrainEvent, Trainer, train_run,
};
use facetalk_kernels::Precision;
use facetalk_tensor::{HostTensor, TensorFile, atomic_write, write_safetensors};

use crate::demo;
use crate::error::{Context, PipelineError, Result, describe};
use crate::fingerprint::{self, Fingerprint};
use crate::models::Encoder;
use crate::progress::Progress;
use crate::source::Source;

/// A training run into a folder.
#[derive(Debug, Clone)]
pub struct TrainJob {
    /// The manifest (TOML) of the sequences.
    pub data: PathBuf,
    pub config: DiffusionConfig,
    /// Run folder: checkpoint.safetensors, loss.csv, config.toml, features/ (cache).
    pub output: PathBuf,
    /// Replace another run in the run folder (otherwise refused).
    pub overwrite: bool,
    /// wav2vec 2.0 folder for entries given as audio; `None`: the bundled demo encoder.
    pub wav2vec2: Option<PathBuf>,
    /// Of the encoder's products.
    pub precision: Precision,
    pub device: Device,
}

impl TrainJob {
    /// Trains to `config.training.steps`, resuming the folder's checkpoint; `report` sees every
    /// step, validation and checkpoint; encoding the audio reports to `progress`.
    pub fn run(
        &self,
        progress: &dyn Progress,
        report: &mut dyn FnMut(&TrainEvent),
    ) -> Result<Trainer> {
        let manifest = Manifest::load(&self.data)?;
        let encoder_source = match &self.wav2vec2 {
            Some(dir) => Source::File(dir.clone()),
            None => demo::WAV2VEC2_SOURCE,
        };
        let wav2vec2 = Fingerprint::default().source("wav2vec2", &encoder_source)?;
        let (config, precision, device) = (&self.config, self.precision, &self.device);
        train_fingerprint(config, &manifest, wav2vec2.clone(), precision)?.claim_dir(
            &self.output,
            self.overwrite,
            |dir| dir.join("checkpoint.safetensors").exists(),
            |dir| {
                [
                    "checkpoint.safetensors",
                    "model.safetensors",
                    "loss.csv",
                    "config.toml",
                    "features",
                ]
                .iter()
                .try_for_each(|name| fingerprint::remove(&dir.join(name)))
            },
        )?;
        // Features of other precisions are cached apart; f32's keys are those of earlier runs.
        let encoder_id = serde_json::to_string(&wav2vec2).expect("string maps serialize");
        let encoder_id = match precision {
            Precision::F32 => encoder_id,
            other => format!("{encoder_id}|{other}"),
        };
        let cache = self.output.join("features");
        std::fs::create_dir_all(&cache).map_err(|e| PipelineError::io(&cache, e))?;
        let needs_audio = manifest.sequences.iter().any(|e| e.audio.is_some());
        let encoder = needs_audio
            .then(|| {
                demo::encoder_or_bundled(self.wav2vec2.as_deref(), device)?
                    .with_precision(precision)
            })
            .transpose()?;
        let mut features = |wav: &Path, frames: usize| -> facetalk_diffusion::Result<HostTensor> {
            let encoder = encoder
                .as_ref()
                .expect("loaded when the manifest has audio");
            cached_features(encoder, &encoder_id, wav, frames, &cache, progress)
                .map_err(|e| DiffusionError::Features(describe(&e)))
        };
        let mut data = TrainData::load(
            &manifest,
            config.training.validation_fraction,
            &mut features,
        )
        .context(|| format!("reading the sequences of {}", self.data.display()))?;
        data.audio_encoder = encoder.as_ref().map(Encoder::id);
        tracing::info!(
            train = data.train.len(),
            validation = data.validation.len(),
            frames = data.train.iter().map(|s| s.frames()).sum::<usize>(),
            "training data"
        );
        // A resumed run keeps its checkpoint's config; the file records what a fresh run started with.
        if !self.output.join("checkpoint.safetensors").exists() {
            let text = toml::to_string(config).expect("the config serializes");
            atomic_write(self.output.join("config.toml"), |w| {
                std::io::Write::write_all(w, text.as_bytes())
            })?;
        }
        let device = device.clone().autodiff();
        train_run(&self.output, config.clone(), &data, &device, report)
            .context(|| format!("training into {}", self.output.display()))
    }
}

/// Everything that determines a training run but its length: the sequences by content, the
/// encoder and its precision, the settings without `training.steps` (a rerun with more steps
/// trains on).
fn train_fingerprint(
    config: &DiffusionConfig,
    manifest: &Manifest,
    wav2vec2: Fingerprint,
    precision: Precision,
) -> Result<Fingerprint> {
    let files: Vec<&Path> = manifest
        .sequences
        .iter()
        .flat_map(|e| {
            [
                Some(e.codes.as_path()),
                e.audio.as_deref(),
                e.features.as_deref(),
            ]
        })
        .flatten()
        .collect();
    let validation: Vec<bool> = manifest.sequences.iter().map(|e| e.validation).collect();
    let mut settings = config.clone();
    settings.training.steps = 0;
    wav2vec2
        .inputs("sequences", &files)?
        .setting("validation sequences", &validation)?
        .setting("settings", &settings)?
        .setting_unless_default("wav2vec2 precision", &precision)
}

/// Features of `wav` at exactly `frames` frames, from the run's cache when there (keyed by the
/// audio's content and the encoder's, `encoder_id`).
fn cached_features(
    encoder: &Encoder,
    encoder_id: &str,
    wav: &Path,
    frames: usize,
    cache: &Path,
    progress: &dyn Progress,
) -> Result<HostTensor> {
    use sha2::{Digest, Sha256};
    let key = Sha256::digest(format!(
        "{}|{frames}|{encoder_id}",
        crate::source::sha256(wav)?
    ));
    let stem = wav
        .file_stem()
        .map_or("audio".into(), |s| s.to_string_lossy());
    let hex = format!("{key:x}");
    let path = cache.join(format!("{stem}-{}.safetensors", &hex[..16]));
    if path.exists()
        && let Ok(file) = TensorFile::open(&path)
        && let Some(t) = file.tensors.get("features")
        && t.shape.first() == Some(&frames)
    {
        return Ok(t.clone());
    }
    let (features, _) = encoder.encode(
        wav,
        FrameRate::Frames(frames),
        &WindowConfig::default(),
        progress,
    )?;
    let metadata = [
        ("source".to_string(), wav.display().to_string()),
        ("model".into(), encoder.name()),
        ("frames".into(), frames.to_string()),
    ]
    .into_iter()
    .collect();
    write_safetensors(&path, &[("features", &features)], metadata)?;
    Ok(features)
}
