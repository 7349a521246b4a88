//! `facetalk fit`: expression codes for point-cloud sequences (the training data); the fitting
//! job is [`facetalk_pipeline::FitJob`].

use std::path::PathBuf;

use anyhow::Result;
use facetalk_fitting::{FitConfig, Similarity};
use facetalk_pipeline::FitJob;
use facetalk_tensor::load_toml;

use crate::bars::Bars;

use crate::args::{HeadArgs, OverwriteArgs};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A sequence folder (per-frame .ply / .npy, and landmarks.safetensors where landmarks were
    /// detected), or a dataset folder of such folders.
    pub sequences: PathBuf,
    #[command(flatten)]
    pub head: HeadArgs,
    /// Output: `CODES.safetensors` for one sequence, a folder for a dataset.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Fitting settings (TOML, see configs/fitting.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Similarity into NPHM units (TOML / JSON: scale, rotation, translation).
    #[arg(long)]
    pub transform: Option<PathBuf>,
    /// Fit only sequences i, i + n, i + 2n, ... of a dataset (0-based), e.g. `--shard 3/8`.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Frame rate recorded in the output.
    #[arg(long, default_value_t = 24.0)]
    pub fps: f64,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("expected i/n")?;
    let (i, n): (usize, usize) = (
        i.parse().map_err(|_| "bad i")?,
        n.parse().map_err(|_| "bad n")?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: need 0 <= i < n"));
    }
    Ok((i, n))
}

pub fn run(args: Args) -> Result<()> {
    let config: FitConfig = match &args.config {
        Some(p) => load_toml(p)?,
        None => FitConfig::default(),
    };
    let transform = args
        .transform
        .as_deref()
        .map(Similarity::load)
        .transpose()?;
    let job = FitJob {
        sequences: args.sequences,
        nphm: args.head.nphm,
        identity: args.head.id,
        output: args.output,
        config,
        transform,
        shard: args.shard,
        fps: args.fps,
        overwrite: args.overwrite.overwrite,
        producer: format!("facetalk {} fit", env!("CARGO_PKG_VERSION")),
    };
    job.run(&Bars::default())?;
    Ok(())
}
