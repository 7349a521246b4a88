//! `facetalk animate`: speech and a head identity to a mesh sequence, in one process
//! (features -> diffusion sampling -> NPHM meshing), resumable.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use facetalk_core::{CodeKind, DeviceChoice, TensorFile};
use facetalk_nphm::HeadModel;

use super::audio::Encoder;
use super::mesh::{MeshArgs, mesh_frames};
use super::sample::{SamplerArgs, audio_features, load_model, sample_codes, write_codes};
use super::{code_tensor, load_head_model};
use crate::demo;

/// Grid resolution for the demo head model when none is given: its random-weight surface has
/// no detail that 256 would show.
const DEMO_RESOLUTION: usize = 128;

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
    pub sampler: SamplerArgs,
    /// Output folder: codes.safetensors and frame_00000.obj, ... (per sample with --samples K:
    /// sample_0/, ...). Rerunning resumes: sampled codes and written frames are kept.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Meshing flags; without a config, the demo head model is meshed at 128 points per axis.
    #[command(flatten)]
    pub mesh: MeshArgs,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    let device = args.device.device();
    let head = match &args.nphm {
        Some(path) => load_head_model(path, &device)?,
        None => {
            tracing::warn!("no --nphm given: using the {}", demo::HEAD_MODEL_NAME);
            demo::head_model(&device)?
        }
    };
    let mesh_config = args
        .mesh
        .settings(args.nphm.is_none().then_some(DEMO_RESOLUTION))?;
    let (diffusion, model_path) = match &args.model {
        Some(path) => (load_model(path, &device)?, path.clone()),
        None => {
            tracing::warn!("no --model given: using the {}", demo::DIFFUSION_NAME);
            (
                demo::diffusion(&device)?,
                PathBuf::from(demo::DIFFUSION_NAME),
            )
        }
    };
    let (code_dim, head_dim) = (
        diffusion.config.model.expression_dim,
        head.info().expression_dim,
    );
    if code_dim != head_dim {
        bail!(
            "the diffusion model makes {code_dim}-d expression codes, the head model expects \
             {head_dim}: they were not trained together"
        );
    }
    let identity = head.identity(code_tensor(&args.id, CodeKind::Identity, &head, &device)?)?;

    let samples = args.sampler.samples.max(1);
    let folders: Vec<PathBuf> = if samples == 1 {
        vec![args.output.clone()]
    } else {
        (0..samples)
            .map(|k| args.output.join(format!("sample_{k}")))
            .collect()
    };
    let code_paths: Vec<PathBuf> = folders
        .iter()
        .map(|f| f.join("codes.safetensors"))
        .collect();
    let mut codes = Vec::new();
    if code_paths.iter().all(|p| p.exists()) {
        for p in &code_paths {
            let file = TensorFile::open(p)?;
            let c = file
                .tensors
                .get("expression")
                .with_context(|| format!("{}: no tensor `expression`", p.display()))?;
            codes.push(c.clone());
        }
        tracing::info!(output = %args.output.display(), "resuming: codes already sampled");
    } else {
        let encoder = Encoder::load(args.wav2vec2.as_deref(), &device)?;
        let features = audio_features(&encoder, &diffusion, &args.audio)?;
        codes = sample_codes(&diffusion, &model_path, &features, &args.sampler, &device)?;
        for (folder, (path, c)) in folders.iter().zip(code_paths.iter().zip(&codes)) {
            std::fs::create_dir_all(folder)
                .with_context(|| format!("creating {}", folder.display()))?;
            write_codes(path, c, &diffusion, &model_path, &args.audio, &args.sampler)?;
        }
    }
    let ext = args.mesh.extension();
    for (folder, c) in folders.iter().zip(&codes) {
        mesh_frames(
            &head,
            identity.clone(),
            c,
            mesh_config,
            folder,
            ext,
            &device,
        )?;
    }
    Ok(())
}
