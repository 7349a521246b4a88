//! `facetalk train-nphm`: a backward NPHM learned from `synth` datasets (identity stage, then
//! expression stage, auto-decoded), written where every `--nphm` flag reads it; the run is
//! [`facetalk_pipeline::NphmTrainJob`].

use std::path::PathBuf;

use anyhow::{Context, Result};
use facetalk_nphm::train::NphmRunConfig;
use facetalk_pipeline::NphmTrainJob;
use facetalk_tensor::load_toml;

use crate::args::{DeviceArgs, OverwriteArgs};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// `facetalk synth` datasets: every subject's identity and every finished sequence's
    /// expressions are the truth the model learns.
    #[arg(required = true)]
    pub datasets: Vec<PathBuf>,
    /// Sizes (`[model]`) and run (`[training]`); configs/nphm-train.toml. Without it, the
    /// defaults written there.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder: nphm.safetensors, identities/subject_NNN.bin (each subject's code, for
    /// --id) and sequences/subject_NNN_seq_MMM.safetensors (each frame's code) at the end;
    /// checkpoint.safetensors and loss.csv while training. Rerunning the same run resumes.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    /// Steps of the identity stage [config: training.identity_steps].
    #[arg(long)]
    pub identity_steps: Option<usize>,
    /// Steps of the expression stage [config: training.expression_steps].
    #[arg(long)]
    pub expression_steps: Option<usize>,
    /// Dimension of the learned expression space [config: model.expression_dim].
    #[arg(long)]
    pub expression_dim: Option<usize>,
    /// Seed of the weights, codes and samples [config: training.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let mut run: NphmRunConfig = match &args.config {
        Some(path) => load_toml(path)?,
        None => NphmRunConfig::default(),
    };
    if let Some(steps) = args.identity_steps {
        run.training.identity_steps = steps;
    }
    if let Some(steps) = args.expression_steps {
        run.training.expression_steps = steps;
    }
    if let Some(dim) = args.expression_dim {
        run.model.expression_dim = dim;
    }
    if let Some(seed) = args.seed {
        run.training.seed = seed;
    }
    let job = NphmTrainJob {
        datasets: args.datasets,
        run,
        output: args.output.clone(),
        overwrite: args.overwrite.overwrite,
        device: args.device.device()?,
    };
    job.run(&Bars::default())
        .with_context(|| format!("training an NPHM into {}", args.output.display()))
}
