//! `facetalk animate`: speech and a head identity to a mesh sequence, in one process
//! (features -> diffusion sampling -> NPHM meshing), resumable: the library's
//! [`facetalk_pipeline::Animator::run`] with flags and progress bars.

use std::path::PathBuf;

use anyhow::Result;
use facetalk_mesh::SequenceFormat;
use facetalk_pipeline::{AnimateOptions, ArkitMapping, Job};
use facetalk_tensor::load_toml;

use crate::args::{
    DeviceArgs, MeshArgs, ModelArgs, OverwriteArgs, PrecisionArgs, PreviewArgs, SamplerArgs,
};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV).
    pub audio: PathBuf,
    /// Identity code of the head (`.bin`, `.npy` or `.safetensors` with tensor `identity`).
    #[arg(long)]
    pub id: PathBuf,
    #[command(flatten)]
    pub models: ModelArgs,
    #[command(flatten)]
    pub precision: PrecisionArgs,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Output folder: codes.safetensors and frame_00000.obj, ... (per sample with --samples K:
    /// sample_0/, ...). Rerunning the same command resumes: sampled codes and written frames
    /// are kept; a folder holding another run's output is refused (fingerprint.json).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    /// Meshing flags; without a config, the demo head model is meshed at 128 points per axis.
    #[command(flatten)]
    pub mesh: MeshArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Also write a preview of the animation: .mp4 (with the speech; needs ffmpeg), .gif or a
    /// .png contact sheet (with several samples: one per sample, `NAME.k.EXT`).
    #[arg(long)]
    pub preview: Option<PathBuf>,
    #[command(flatten)]
    pub preview_look: PreviewArgs,
    /// With --format arkit-csv: the mapping of the head's parameters to ARKit weights (TOML,
    /// see configs/arkit.toml) [default: the parametric head's].
    #[arg(long)]
    pub arkit_config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    args.sampler.validate()?;
    // ARKit weights instead of meshes: the mesh format does not matter then.
    let rig = match args.mesh.format.as_str() {
        "arkit-csv" => Some(match &args.arkit_config {
            Some(path) => load_toml(path)?,
            None => ArkitMapping::default(),
        }),
        _ => None,
    };
    let format = match rig {
        Some(_) => SequenceFormat::Obj,
        None => args.mesh.format()?,
    };
    let preview = match &args.preview {
        Some(path) => Some((path.clone(), args.preview_look.options()?)),
        None => None,
    };
    let precision = args.precision.precision;
    let animator = args.models.animator(precision, args.device.device()?)?;
    let job = Job {
        audio: args.audio,
        identity: args.id,
        output: args.output,
        overwrite: args.overwrite.overwrite,
        options: AnimateOptions {
            sampler: args.sampler.overrides(),
            samples: args.sampler.samples,
            precision,
            mesh: Some(args.mesh.settings(animator.default_mesh_config())?),
            format,
            producer: format!("facetalk {} animate", env!("CARGO_PKG_VERSION")),
        },
        preview,
        rig,
    };
    animator.run(&job, &Bars::default())?;
    Ok(())
}
