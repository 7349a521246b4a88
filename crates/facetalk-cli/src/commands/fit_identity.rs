//! `facetalk fit-identity`: an identity code for a new person from scans of them, the `.bin`
//! that every `--id` reads, with a report beside it; the job is
//! [`facetalk_pipeline::IdentityFitJob`].

use std::path::PathBuf;

use anyhow::{Context, Result};
use facetalk_fitting::IdentityFitConfig;
use facetalk_mesh::Grid;
use facetalk_pipeline::IdentityFitJob;
use facetalk_tensor::load_toml;

use crate::args::DeviceArgs;
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scans of the person (.ply or .npy point clouds), neutral unless --expression.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Head model (NPHM or parametric) the code is for.
    #[arg(long)]
    pub nphm: PathBuf,
    /// The identity code (raw f32, what --id reads); the report is written beside it as
    /// .json, and with --expression the scans' codes as .expressions.safetensors.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Fit an expression code per scan jointly (scans that are not neutral).
    #[arg(long)]
    pub expression: bool,
    /// Fitting settings (TOML, see configs/fit-identity.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Similarity into NPHM units (TOML / JSON: scale, rotation, translation).
    #[arg(long)]
    pub transform: Option<PathBuf>,
    /// Iterations [config: iterations].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Grid points per axis of the mesh the report's Chamfer distance is measured on.
    #[arg(long, default_value_t = 128)]
    pub resolution: usize,
    /// Seed of the points drawn each iteration [config: seed].
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let mut config: IdentityFitConfig = match &args.config {
        Some(p) => load_toml(p)?,
        None => IdentityFitConfig::default(),
    };
    if let Some(n) = args.iterations {
        config.iterations = n;
        config.late_after = config.late_after.min(n);
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    let grid = Grid {
        resolution: args.resolution,
        ..facetalk_mesh::HeadMeshConfig::default().grid
    };
    let job = IdentityFitJob {
        scans: args.scans,
        transform: args.transform,
        head: args.nphm,
        expression: args.expression,
        config,
        grid,
        output: args.output.clone(),
        device: args.device.device()?,
    };
    let report = job
        .run(&Bars::default())
        .with_context(|| format!("fitting the identity {}", args.output.display()))?;
    for scan in &report.scans {
        tracing::info!(
            scan = scan.scan,
            mean_abs_sdf_mm = format!("{:.3}", scan.mean_abs_sdf_mm),
            chamfer_mm = format!("{:.3}", scan.chamfer_mm.mean),
            "fitted"
        );
    }
    println!("{}", args.output.display());
    Ok(())
}
