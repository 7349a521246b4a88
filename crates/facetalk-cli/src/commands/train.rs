//! `facetalk train`: the diffusion model from a manifest of (expression codes, audio) sequences;
//! the run is [`facetalk_pipeline::TrainJob`], with a progress bar over the steps.

use std::path::PathBuf;

use anyhow::Result;
use facetalk_diffusion::{DiffusionConfig, TrainEvent};
use facetalk_pipeline::TrainJob;
use facetalk_tensor::load_toml;
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::{DeviceArgs, OverwriteArgs, PrecisionArgs};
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
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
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
    #[command(flatten)]
    pub device: DeviceArgs,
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
    let job = TrainJob {
        data: args.data,
        config,
        output: args.output,
        overwrite: args.overwrite.overwrite,
        wav2vec2: args.wav2vec2,
        precision: args.precision.precision,
        device: args.device.device()?,
    };
    let trainer = job.run(&Bars::default(), &mut report)?;
    bar.finish_and_clear();
    tracing::info!(
        step = trainer.step,
        checkpoint = %job.output.join("checkpoint.safetensors").display(),
        "training finished"
    );
    Ok(())
}
