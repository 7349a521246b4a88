//! `facetalk mesh`: an expression-code sequence to one mesh per frame.

use std::path::PathBuf;

use anyhow::{Result, bail};
use facetalk_core::DeviceChoice;
use facetalk_mesh::HeadMeshConfig;
use facetalk_nphm::HeadModel;
use facetalk_pipeline::{CodeKind, ExpressionSequence, Fingerprint, Head, mesh_frames};

use crate::args::MeshArgs;
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Expression sequence: `.safetensors` with tensor `expression` [N, d_exp].
    pub codes: PathBuf,
    /// Head model (converted safetensors).
    #[arg(long)]
    pub nphm: PathBuf,
    /// Identity code: `.bin`, `.npy` or `.safetensors` (tensor `identity`).
    #[arg(long)]
    pub id: PathBuf,
    /// Output folder for frame_00000.obj, ...; rerunning the same command skips the frames
    /// already there (resume); a folder holding another run's frames is refused.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Replace the frames of another run in the output folder.
    #[arg(long)]
    pub overwrite: bool,
    #[command(flatten)]
    pub mesh: MeshArgs,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.mesh.settings(HeadMeshConfig::default())?;
    let device = args.device.device();
    let head = Head::load(&args.nphm, &device)?;
    // `sample` and `animate` record the rate in the codes file; 24 fps otherwise.
    let codes = ExpressionSequence::read(&args.codes)?;
    let (d, expected) = (codes.codes.shape[1], head.model.info().expression_dim);
    if d != expected {
        bail!(
            "{}: expression codes have {d} values, the head model expects {expected}",
            args.codes.display(),
        );
    }
    let identity = head
        .model
        .identity(head.code(&args.id, CodeKind::Identity, &device)?)?;
    let format = args.mesh.format()?;
    Fingerprint::default()
        .input("codes", &args.codes)?
        .input("head model", &args.nphm)?
        .input("identity", &args.id)?
        .setting("mesh settings", &config)?
        .setting("mesh format", &format.name())?
        .claim_dir(
            &args.output,
            args.overwrite,
            |dir| facetalk_mesh::sequence_files(dir).is_ok(),
            facetalk_mesh::clear_sequence,
        )?;
    let output = &args.output;
    mesh_frames(
        &head.model,
        identity,
        &codes,
        config,
        output,
        format,
        &device,
        &[],
        &Bars::default(),
    )?;
    Ok(())
}
