//! `facetalk mesh`: an expression-code sequence to one mesh per frame.

use std::path::PathBuf;

use anyhow::{Result, bail};
use facetalk_core::{CodeKind, DeviceChoice};
use facetalk_nphm::HeadModel;

use crate::fingerprint::Fingerprint;
use crate::stages::mesh::{MeshArgs, mesh_frames};
use crate::stages::{code_tensor, load_head_model, read_frames};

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
    let config = args.mesh.settings(None)?;
    let device = args.device.device();
    let model = load_head_model(&args.nphm, &device)?;
    let info = model.info().clone();
    let codes = read_frames(&args.codes, "expression")?;
    // `sample` and `animate` record the rate in the codes file; 24 fps otherwise.
    let fps = facetalk_core::TensorFile::open(&args.codes)?
        .metadata
        .get("fps")
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|f| f.is_finite() && *f > 0.0)
        .unwrap_or(24.0);
    let d = codes.shape[1];
    if d != info.expression_dim {
        bail!(
            "{}: expression codes have {d} values, the head model expects {}",
            args.codes.display(),
            info.expression_dim
        );
    }
    let identity = model.identity(code_tensor(&args.id, CodeKind::Identity, &model, &device)?)?;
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
            |dir| Ok(facetalk_mesh::clear_sequence(dir)?),
        )?;
    mesh_frames(
        &model,
        identity,
        &codes,
        config,
        &args.output,
        format,
        &device,
        fps,
        &[],
    )?;
    Ok(())
}
