//! `facetalk mesh`: an expression-code sequence to one mesh per frame.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use facetalk_mesh::HeadMeshConfig;
use facetalk_nphm::HeadModel;
use facetalk_pipeline::{CodeKind, ExpressionSequence, Fingerprint, Head, mesh_frames};

use crate::args::{DeviceArgs, HeadArgs, MeshArgs, OverwriteArgs};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Expression sequence: `.safetensors` with tensor `expression` [N, d_exp].
    pub codes: PathBuf,
    #[command(flatten)]
    pub head: HeadArgs,
    /// Output folder for frame_00000.obj, ... and `mesh.json` (what the run did: frames, time,
    /// queries, correspondence tracking's residuals); rerunning the same command skips the
    /// frames already there (resume); a folder holding another run's frames is refused.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    #[command(flatten)]
    pub mesh: MeshArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.mesh.settings(HeadMeshConfig::default())?;
    let device = args.device.device()?;
    let head = Head::load(&args.head.nphm, &device)?;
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
        .identity(head.code(&args.head.id, CodeKind::Identity, &device)?)?;
    let format = args.mesh.format()?;
    Fingerprint::default()
        .input("codes", &args.codes)?
        .input("head model", &args.head.nphm)?
        .input("identity", &args.head.id)?
        .setting("mesh settings", &config)?
        .setting("mesh format", &format.name())?
        .claim_dir(
            &args.output,
            args.overwrite.overwrite,
            |dir| facetalk_mesh::sequence_files(dir).is_ok(),
            facetalk_mesh::clear_sequence,
        )?;
    let output = &args.output;
    let (run, _) = mesh_frames(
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
    let report = output.join("mesh.json");
    let json = serde_json::to_vec_pretty(&run)?;
    facetalk_tensor::atomic_write(&report, |w| std::io::Write::write_all(w, &json))
        .with_context(|| format!("writing {}", report.display()))?;
    if let Some(c) = &run.correspondence {
        println!(
            "{} frames, one topology of {} vertices ({} move): |SDF| at the vertices max {:.2e}, \
             mean {:.2e}; {} vertex failures, {} flipped faces, smallest angle {:.1} degrees",
            run.frames,
            c.vertices,
            c.active,
            c.max_abs_sdf,
            c.mean_abs_sdf,
            c.failed,
            c.flipped_faces,
            c.min_angle_degrees
        );
    }
    Ok(())
}
