//! `facetalk animate`: speech and a head identity to a mesh sequence, in one process
//! (features -> diffusion sampling -> NPHM meshing), resumable.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::demo;
use crate::fingerprint::{self, Claim, Fingerprint};
use crate::stages::encode::{Encoder, PrecisionArgs};
use crate::stages::mesh::{MeshArgs, MeshRun, mesh_frames};
use crate::stages::preview::{PreviewArgs, write_preview};
use crate::stages::sample::{
    SamplerArgs, audio_features, check_encoder, load_model, sample_codes, write_codes,
};
use crate::stages::{code_tensor, load_head_model, numbered, read_frames};
use anyhow::{Context, Result, bail};
use facetalk_core::{CodeKind, DeviceChoice, Precision};
use facetalk_nphm::HeadModel;

/// Grid resolution for the demo head model when none is given: the parametric head is smooth,
/// and its lips, lids and ears are resolved at 128 (0.5 mm features stay in the moved vertices).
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
    pub precision: PrecisionArgs,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Output folder: codes.safetensors and frame_00000.obj, ... (per sample with --samples K:
    /// sample_0/, ...). Rerunning the same command resumes: sampled codes and written frames
    /// are kept; a folder holding another run's output is refused (fingerprint.json).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Replace the output of another run in the output folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Meshing flags; without a config, the demo head model is meshed at 128 points per axis.
    #[command(flatten)]
    pub mesh: MeshArgs,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
    /// Also write a preview of the animation: .mp4 (with the speech; needs ffmpeg), .gif or a
    /// .png contact sheet (with several samples: one per sample, `NAME.k.EXT`).
    #[arg(long)]
    pub preview: Option<PathBuf>,
    #[command(flatten)]
    pub preview_look: PreviewArgs,
}

pub fn run(args: Args) -> Result<()> {
    let started = Instant::now();
    let mut seconds: BTreeMap<String, f64> = BTreeMap::new();
    args.sampler.validate()?;
    if let Some(p) = &args.preview {
        // Checked before any work: a run of minutes must not fail at its last step.
        facetalk_render::check_preview_path(p)?;
        args.preview_look.options()?;
    }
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
    mesh_config.grid.validate()?;
    args.mesh.format()?;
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
    // Before the output folder is claimed: another encoder than the model's is refused.
    let encoder = Encoder::load(args.wav2vec2.as_deref(), &device, args.precision.precision)?;
    check_encoder(&encoder, &diffusion)?;
    let format = args.mesh.format()?;
    let print = run_fingerprint(&args, &diffusion, &mesh_config, format)?;
    let claim = print.claim_dir(&args.output, args.overwrite, has_animation, clear_animation)?;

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
    let codes_resumed = claim == Claim::Resume && code_paths.iter().all(|p| p.exists());
    if codes_resumed {
        for p in &code_paths {
            codes.push(read_frames(p, "expression")?);
        }
        tracing::info!(output = %args.output.display(), "resuming: codes already sampled");
    } else {
        let t = Instant::now();
        let features = audio_features(&encoder, &diffusion, &args.audio)?;
        seconds.insert("features".into(), t.elapsed().as_secs_f64());
        let t = Instant::now();
        codes = sample_codes(
            &diffusion,
            &model_path,
            &features,
            &args.sampler,
            args.precision.precision,
            &device,
        )?;
        seconds.insert("sample".into(), t.elapsed().as_secs_f64());
        for (folder, (path, c)) in folders.iter().zip(code_paths.iter().zip(&codes)) {
            std::fs::create_dir_all(folder)
                .with_context(|| format!("creating {}", folder.display()))?;
            write_codes(
                path,
                c,
                &diffusion,
                &model_path,
                &args.audio,
                &args.sampler,
                args.precision.precision,
            )?;
        }
    }
    let preview_options = match &args.preview {
        Some(_) => Some(facetalk_render::PreviewOptions {
            frames: 12,
            audio: Some(args.audio.clone()),
            fps: diffusion.fps,
            ..args.preview_look.options()?
        }),
        None => None,
    };
    let preview_path = |k: usize| {
        args.preview.as_ref().map(|p| {
            if samples == 1 {
                p.clone()
            } else {
                numbered(p, k)
            }
        })
    };
    let mut runs = Vec::new();
    let mut kept = Vec::new();
    for (k, (folder, c)) in folders.iter().zip(&codes).enumerate() {
        // A contact sheet's frames stay in memory for the preview; a video reads them back.
        let keep = match (preview_path(k), &preview_options) {
            (Some(path), Some(o)) => {
                facetalk_render::png_frames(&path, c.shape[0], o).unwrap_or_default()
            }
            _ => Vec::new(),
        };
        let (run, meshes) = mesh_frames(
            &head,
            identity.clone(),
            c,
            mesh_config,
            folder,
            format,
            &device,
            diffusion.fps,
            &keep,
        )?;
        runs.push(run);
        kept.push(meshes);
    }
    seconds.insert("mesh".into(), runs.iter().map(|r| r.seconds_meshing).sum());
    seconds.insert("write".into(), runs.iter().map(|r| r.seconds_writing).sum());
    let t = Instant::now();
    if let Some(options) = &preview_options {
        for (k, (folder, meshes)) in folders.iter().zip(kept).enumerate() {
            let path = preview_path(k).expect("a preview was asked for");
            let files = facetalk_mesh::sequence_files(folder)?.open()?;
            let source = facetalk_render::KeptMeshes {
                kept: meshes,
                files: &files,
            };
            write_preview(&source, &path, options)?;
        }
        seconds.insert("preview".into(), t.elapsed().as_secs_f64());
    }
    let total = started.elapsed().as_secs_f64();
    seconds.insert("total".into(), total);
    let frames = codes.first().map_or(0, |c| c.shape[0]);
    let audio_seconds = frames as f64 / diffusion.fps;
    let report = Report {
        producer: format!("facetalk {} animate", env!("CARGO_PKG_VERSION")),
        inputs: Inputs {
            audio: Input::new(Some(&args.audio), "", &print, "audio"),
            identity: Input::new(Some(&args.id), "", &print, "identity"),
            head_model: Input::new(
                args.nphm.as_deref(),
                demo::HEAD_MODEL_NAME,
                &print,
                "head model",
            ),
            diffusion_model: Input::new(
                args.model.as_deref(),
                demo::DIFFUSION_NAME,
                &print,
                "diffusion model",
            ),
            wav2vec2: Input::new(
                args.wav2vec2.as_deref(),
                demo::WAV2VEC2_NAME,
                &print,
                "wav2vec2",
            ),
        },
        frames,
        fps: diffusion.fps,
        audio_seconds,
        samples,
        sampler: args
            .sampler
            .apply(&diffusion.config.sampling, args.precision.precision),
        mesh_resolution: mesh_config.grid.resolution,
        mesh_format: format.name().to_string(),
        precision: args.precision.precision,
        seconds,
        real_time_factor: total / audio_seconds.max(1e-9),
        resumed: codes_resumed || runs.iter().any(|r| r.meshed < r.frames),
        meshing: runs,
        peak_memory_mb: peak_memory_mb(),
    };
    let path = args.output.join("report.json");
    let json = serde_json::to_vec_pretty(&report)?;
    facetalk_core::atomic_write(&path, |w| std::io::Write::write_all(w, &json))?;
    tracing::info!(
        real_time_factor = format!("{:.2}", report.real_time_factor),
        "report written to {}",
        path.display()
    );
    Ok(())
}

/// Everything that determines an animation: inputs by content, sampler and mesh settings.
fn run_fingerprint(
    args: &Args,
    diffusion: &facetalk_diffusion::DiffusionModel,
    mesh: &facetalk_mesh::HeadMeshConfig,
    format: facetalk_mesh::SequenceFormat,
) -> Result<Fingerprint> {
    Fingerprint::default()
        .input("audio", &args.audio)?
        .input("identity", &args.id)?
        .model("head model", args.nphm.as_deref(), demo::HEAD_MODEL)?
        .model("diffusion model", args.model.as_deref(), demo::DIFFUSION)?
        .model("wav2vec2", args.wav2vec2.as_deref(), demo::WAV2VEC2_WEIGHTS)?
        .setting(
            "sampler",
            &args
                .sampler
                .apply(&diffusion.config.sampling, args.precision.precision),
        )?
        .setting("samples", &args.sampler.samples.max(1))?
        .setting("mesh settings", mesh)?
        .setting("mesh format", &format.name())?
        .setting_unless_default("precision", &args.precision.precision)
}

/// Whether `dir` holds any output of an animation.
fn has_animation(dir: &Path) -> bool {
    dir.join("codes.safetensors").exists()
        || dir.join("sample_0").exists()
        || facetalk_mesh::sequence_files(dir).is_ok()
}

/// Removes an animation's outputs from `dir` (and nothing else).
fn clear_animation(dir: &Path) -> Result<()> {
    for name in ["codes.safetensors", "report.json"] {
        fingerprint::remove(&dir.join(name))?;
    }
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?;
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name
            .strip_prefix("sample_")
            .is_some_and(|k| k.parse::<usize>().is_ok())
        {
            fingerprint::remove(&entry.path())?;
        }
    }
    facetalk_mesh::clear_sequence(dir)?;
    Ok(())
}

/// `report.json`: what went in, what came out, where the time went.
#[derive(serde::Serialize)]
pub struct Report {
    pub producer: String,
    pub inputs: Inputs,
    pub frames: usize,
    pub fps: f64,
    pub audio_seconds: f64,
    pub samples: usize,
    pub sampler: facetalk_diffusion::config::SampleConfig,
    pub mesh_resolution: usize,
    pub mesh_format: String,
    /// Of wav2vec 2.0's and the denoiser's products.
    pub precision: Precision,
    /// Per stage (features, sample, mesh, write, preview; a resumed run lacks the skipped ones)
    /// and in total.
    pub seconds: BTreeMap<String, f64>,
    /// Wall time over audio time (< 1: faster than real time).
    pub real_time_factor: f64,
    /// Whether codes or frames of an earlier run were kept (the times then cover less).
    pub resumed: bool,
    /// Per sample: frames meshed and tracked, queries per frame, meshing and writing seconds.
    pub meshing: Vec<MeshRun>,
    /// Peak resident memory of the process (Linux; 0 elsewhere).
    pub peak_memory_mb: f64,
}

#[derive(serde::Serialize)]
pub struct Inputs {
    pub audio: Input,
    pub identity: Input,
    pub head_model: Input,
    pub diffusion_model: Input,
    pub wav2vec2: Input,
}

/// A file (or a model folder's `config.json` and `model.safetensors`) with its SHA-256, or a
/// bundled model by name.
#[derive(serde::Serialize)]
pub struct Input {
    pub path: String,
    pub sha256: Option<String>,
}

impl Input {
    /// The file given (its hash taken from the run's fingerprint part `part`, hashed once), or
    /// the bundled model `bundled` by name.
    fn new(path: Option<&Path>, bundled: &str, print: &Fingerprint, part: &str) -> Self {
        match path {
            Some(p) => Self {
                path: p.display().to_string(),
                sha256: print.sha256_of(part).map(String::from),
            },
            None => Self {
                path: bundled.to_string(),
                sha256: None,
            },
        }
    }
}

fn peak_memory_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}
