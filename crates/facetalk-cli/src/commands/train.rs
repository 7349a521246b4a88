//! `facetalk train`: the diffusion model from a manifest of (expression codes, audio) sequences.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use facetalk_audio::{FrameRate, WindowConfig};
use facetalk_core::{
    DeviceChoice, HostTensor, Precision, TensorFile, atomic_write, load_toml, write_safetensors,
};
use facetalk_diffusion::{
    DiffusionConfig, DiffusionError, Manifest, TrainData, TrainEvent, train_run,
};
use indicatif::{ProgressBar, ProgressStyle};

use facetalk_pipeline::fingerprint::{self, Fingerprint};
use facetalk_pipeline::{Encoder, Source, demo};

use crate::args::PrecisionArgs;
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Manifest (TOML) listing the sequences: `[[sequence]] codes = ..., audio = ... | features
    /// = ..., validation = true|false`.
    #[arg(long)]
    pub data: PathBuf,
    /// Diffusion settings (TOML, see configs/diffusion.toml) [default: the paper's].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder: checkpoint.safetensors, loss.csv, config.toml, features/ (cache). Rerunning
    /// with the same data and settings resumes where it stopped (a larger --steps trains on);
    /// a folder holding another run is refused (fingerprint.json).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Replace another run in the run folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Train until this many steps in all [config: training.steps].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Training seed: initial weights, batches, noise and timesteps [config: training.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// wav2vec 2.0 folder for manifest entries given as audio [default: the bundled demo].
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    #[command(flatten)]
    pub precision: PrecisionArgs,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    let mut config: DiffusionConfig = match &args.config {
        Some(path) => load_toml(path)?,
        None => DiffusionConfig::default(),
    };
    if let Some(steps) = args.steps {
        config.training.steps = steps;
    }
    if let Some(seed) = args.seed {
        config.training.seed = seed;
    }
    let device = args.device.device();
    let manifest = Manifest::load(&args.data)?;
    let encoder_source = match &args.wav2vec2 {
        Some(dir) => Source::File(dir.clone()),
        None => Source::Bundled {
            name: demo::WAV2VEC2_NAME,
            bytes: demo::WAV2VEC2_WEIGHTS,
        },
    };
    let wav2vec2 = Fingerprint::default().source("wav2vec2", &encoder_source)?;
    let precision = args.precision.precision;
    train_fingerprint(&config, &manifest, wav2vec2.clone(), precision)?.claim_dir(
        &args.output,
        args.overwrite,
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
    let encoder_id = match precision {
        Precision::F32 => serde_json::to_string(&wav2vec2)?,
        other => format!("{}|{other}", serde_json::to_string(&wav2vec2)?),
    };
    let cache = args.output.join("features");
    std::fs::create_dir_all(&cache).with_context(|| format!("creating {}", cache.display()))?;
    let needs_audio = manifest.sequences.iter().any(|e| e.audio.is_some());
    let encoder = needs_audio
        .then(|| {
            demo::encoder_or_bundled(args.wav2vec2.as_deref(), &device)?.with_precision(precision)
        })
        .transpose()?;
    let mut features = |wav: &Path, frames: usize| -> facetalk_diffusion::Result<HostTensor> {
        let encoder = encoder
            .as_ref()
            .expect("loaded when the manifest has audio");
        cached_features(encoder, &encoder_id, wav, frames, &cache)
            .map_err(|e| DiffusionError::Features(format!("{e:#}")))
    };
    let mut data = TrainData::load(
        &manifest,
        config.training.validation_fraction,
        &mut features,
    )
    .with_context(|| format!("reading the sequences of {}", args.data.display()))?;
    data.audio_encoder = encoder.as_ref().map(Encoder::id);
    tracing::info!(
        train = data.train.len(),
        validation = data.validation.len(),
        frames = data.train.iter().map(|s| s.frames()).sum::<usize>(),
        "training data"
    );
    // A resumed run keeps its checkpoint's config; the file records what a fresh run started with.
    if !args.output.join("checkpoint.safetensors").exists() {
        let text = toml::to_string(&config).context("serialising the config")?;
        atomic_write(args.output.join("config.toml"), |w| {
            std::io::Write::write_all(w, text.as_bytes())
        })?;
    }

    let bar = ProgressBar::new(config.training.steps as u64).with_style(
        ProgressStyle::with_template(
            "training [{bar:40}] {pos}/{len} steps, {msg} {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    let mut report = |event: &TrainEvent| {
        match event {
        TrainEvent::Resumed { step } => {
            bar.set_position(*step as u64);
            tracing::info!(step, "resumed from the run's checkpoint");
        }
        TrainEvent::Step { step, loss } => {
            bar.set_position(*step as u64);
            bar.set_message(format!("loss {loss:.4}"));
        }
        TrainEvent::Validation {
            step,
            loss,
            ema_loss,
        } => bar.suspend(|| {
            tracing::info!(step, validation = ?loss, validation_ema = ?ema_loss, "validation loss")
        }),
        TrainEvent::Checkpoint { step } => tracing::debug!(step, "checkpoint written"),
    }
    };
    let trainer = train_run(&args.output, config, &data, &device.autodiff(), &mut report)
        .with_context(|| format!("training into {}", args.output.display()))?;
    bar.finish_and_clear();
    tracing::info!(
        step = trainer.step,
        checkpoint = %args.output.join("checkpoint.safetensors").display(),
        "training finished"
    );
    Ok(())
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
    Ok(wav2vec2
        .inputs("sequences", &files)?
        .setting("validation sequences", &validation)?
        .setting("settings", &settings)?
        .setting_unless_default("wav2vec2 precision", &precision)?)
}

/// Features of `wav` at exactly `frames` frames, from the run's cache when there (keyed by the
/// audio's content and the encoder's, `encoder_id`).
fn cached_features(
    encoder: &Encoder,
    encoder_id: &str,
    wav: &Path,
    frames: usize,
    cache: &Path,
) -> Result<HostTensor> {
    use sha2::{Digest, Sha256};
    let key = Sha256::digest(format!(
        "{}|{frames}|{encoder_id}",
        facetalk_pipeline::source::sha256(wav)?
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
        &Bars::default(),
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
