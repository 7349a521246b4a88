//! `facetalk train-encoder`: a wav2vec 2.0 model trained as a frame-level phoneme classifier on
//! phoneme-timed speech (a `synth` dataset), written in the Hugging Face layout that every
//! `--wav2vec2` flag reads; the run is [`facetalk_pipeline::EncoderTrainJob`].

use std::path::PathBuf;

use anyhow::{Context, Result};
use facetalk_audio::wav2vec2::EncoderRunConfig;
use facetalk_pipeline::EncoderTrainJob;
use facetalk_tensor::load_toml;

use crate::bars::Bars;

use crate::args::{DeviceArgs, OverwriteArgs};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folders searched for utterances: every folder below them with `audio.wav` and
    /// `phonemes.tsv` (a `facetalk synth` dataset).
    #[arg(required = true)]
    pub data: Vec<PathBuf>,
    /// Architecture (`[model]`, Hugging Face config.json fields) and run (`[training]`);
    /// configs/encoder.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder: config.json, model.safetensors and vocab.json at the end;
    /// checkpoint.safetensors and loss.csv while training. Rerunning with the same data and
    /// settings resumes (a larger --steps trains on); another run's folder is refused.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Held-out speech (folders searched as for the training data): its frame accuracy is
    /// measured at every checkpoint and appended to validation.csv in the output folder.
    /// Phonemes the training speech lacks count as errors.
    #[arg(long, num_args = 1..)]
    pub validate: Vec<PathBuf>,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    /// Train until this many steps in all [config: training.steps]; warm restarts at or past
    /// it are dropped.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Training seed: initial weights, clips, crops and speed perturbation [config:
    /// training.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let mut run: EncoderRunConfig = load_toml(&args.config)?;
    if let Some(steps) = args.steps {
        run.training.steps = steps;
        // A shorter run never reaches the later restarts (the ablations' one-step encoder).
        run.training.warm_restarts.retain(|&r| r < steps);
    }
    if let Some(seed) = args.seed {
        run.training.seed = seed;
    }
    let job = EncoderTrainJob {
        data: args.data,
        validate: args.validate,
        run,
        output: args.output,
        overwrite: args.overwrite.overwrite,
        device: args.device.device()?,
    };
    job.run(&Bars::default())
        .with_context(|| format!("training the encoder of {}", args.config.display()))
}
