//! `facetalk animate`: speech and a head identity to a mesh sequence, in one process
//! (features -> diffusion sampling -> NPHM meshing), resumable: the library's
//! [`facetalk_pipeline::Animator::run`] with flags and progress bars.

use std::path::PathBuf;

use anyhow::Result;
use facetalk_pipeline::{AnimateOptions, Animator, Job, ModelPaths};

use crate::args::{DeviceArgs, MeshArgs, OverwriteArgs, PrecisionArgs, PreviewArgs, SamplerArgs};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV).
    pub audio: PathBuf,
    /// Identity code of the head (`.bin`, `.npy` or `.safetensors` with tensor `identity`).
    #[arg(long)]
    pub id: PathBuf,
    /// Head model (converted safetensors) [default: the bundled demo].
    #[arg(long)]
    pub nphm: Option<PathBuf>,
    /// Diffusion model (`model.safetensors` or `checkpoint.safetensors` of `facetalk train`)
    /// [default: the bundled demo].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// wav2vec 2.0 folder the diffusion model was trained with [default: the bundled demo].
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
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
}

pub fn run(args: Args) -> Result<()> {
    args.sampler.validate()?;
    let format = args.mesh.format()?;
    let preview = match &args.preview {
        Some(path) => Some((path.clone(), args.preview_look.options()?)),
        None => None,
    };
    let device = args.device.device();
    let paths = ModelPaths {
        head: args.nphm.clone(),
        diffusion: args.model.clone(),
        wav2vec2: args.wav2vec2.clone(),
    };
    let precision = args.precision.precision;
    let models = facetalk_pipeline::demo::load_or_bundled(&paths, precision, &device)?;
    let animator = Animator::new(models, device)?;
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
    };
    animator.run(&job, &Bars::default())?;
    Ok(())
}
