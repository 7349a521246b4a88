//! Flag groups several commands share, each turned into the library's settings here.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use facetalk_diffusion::SamplerKind;
use facetalk_kernels::Precision;
use facetalk_mesh::{HeadMeshConfig, SequenceFormat, Tracking};
use facetalk_pipeline::SamplerOverrides;
use facetalk_render::{PreviewOptions, View};
use facetalk_tensor::{DeviceChoice, load_toml};

/// `--device`: where the networks run.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct DeviceArgs {
    /// Compute device: flex (the CPU, pure Rust SIMD; the default), or wgpu where the binary
    /// was built with the `wgpu` feature.
    #[arg(long = "device", default_value = "flex")]
    pub choice: DeviceChoice,
}

impl DeviceArgs {
    pub fn device(&self) -> Result<burn::prelude::Device> {
        Ok(self.choice.device()?)
    }
}

/// `--overwrite`, for the commands that resume: a rerun of the same run continues it, and a
/// folder holding another run's output is refused unless this is given.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct OverwriteArgs {
    /// Replace the output of another run in the output folder (a rerun of the same run
    /// resumes instead; fingerprint.json says which run a folder holds).
    #[arg(long)]
    pub overwrite: bool,
}

/// `--nphm` and `--id` of the commands that evaluate a given head.
#[derive(clap::Args, Debug, Clone)]
pub struct HeadArgs {
    /// Head model: a converted NPHM, or the parametric head (safetensors; `facetalk
    /// convert-nphm` makes one from an original checkpoint).
    #[arg(long)]
    pub nphm: PathBuf,
    /// Identity code: `.bin` (raw f32), `.npy` or `.safetensors` (tensor `identity`).
    #[arg(long)]
    pub id: PathBuf,
}

/// `--nphm`, `--model`, `--wav2vec2` of the commands that run the whole pipeline, each the
/// bundled demo's where absent.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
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
}

impl ModelArgs {
    /// The three models on `device`, checked to belong together, with products in `precision`.
    pub fn animator(
        &self,
        precision: Precision,
        device: burn::prelude::Device,
    ) -> Result<facetalk_pipeline::Animator> {
        let paths = facetalk_pipeline::ModelPaths {
            head: self.nphm.clone(),
            diffusion: self.model.clone(),
            wav2vec2: self.wav2vec2.clone(),
        };
        let models = facetalk_pipeline::demo::load_or_bundled(&paths, precision, &device)?;
        Ok(facetalk_pipeline::Animator::new(models, device)?)
    }
}

/// `--precision`: the number format of the frozen networks' products on the CPU.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct PrecisionArgs {
    /// The matrix products of wav2vec 2.0 and, where the command samples, of the denoiser: f32,
    /// or bf16 (operands rounded to bfloat16, sums in f32: about 1 % off f32 and faster on
    /// CPUs with AVX512-BF16; docs/benchmarks.md).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
}

/// The sampler flags of `sample` and `animate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SamplerArgs {
    /// ddpm (the paper's 1000 steps), ddim or dpm (DPM-Solver++(2M)) [config: sampling.sampler].
    #[arg(long)]
    pub sampler: Option<SamplerKind>,
    /// Network evaluations for ddim / dpm [config: sampling.steps].
    #[arg(long)]
    pub steps: Option<usize>,
    /// DDIM noise, 0 (deterministic) to 1 [config: sampling.eta].
    #[arg(long)]
    pub eta: Option<f64>,
    /// Classifier-free guidance weight w (paper Eq. 10): 1 conditional, > 1 stronger audio
    /// [config: sampling.guidance].
    #[arg(long)]
    pub guidance: Option<f64>,
    /// Seeds the noise: the same seed gives the same codes [config: sampling.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Sequences to draw for the same audio (diversity).
    #[arg(long, default_value_t = 1)]
    pub samples: usize,
}

impl SamplerArgs {
    /// Rejects flags no sampler can use, before any work.
    pub fn validate(&self) -> Result<()> {
        if self.samples == 0 {
            bail!("--samples must be at least 1");
        }
        Ok(self.overrides().validate()?)
    }

    /// The flags as the library's overrides of a model's sampling config.
    pub fn overrides(&self) -> SamplerOverrides {
        SamplerOverrides {
            sampler: self.sampler,
            steps: self.steps,
            eta: self.eta,
            guidance: self.guidance,
            seed: self.seed,
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum TrackArg {
    Correspondence,
    Isosurface,
}

/// The meshing flags of `mesh` and `animate`.
#[derive(clap::Args, Debug)]
pub struct MeshArgs {
    /// Mesh settings (TOML, see configs/mesh.toml); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Grid points per axis [config default: 256].
    #[arg(long)]
    pub resolution: Option<usize>,
    /// Backward models: a coarse-to-fine keyframe every N frames, the frames between follow
    /// the previous frame's surface (1: every frame coarse to fine); under correspondence
    /// tracking, where the tracker's state is saved for a resume [config default: 24].
    #[arg(long, value_name = "N")]
    pub keyframe_every: Option<usize>,
    /// Backward models: correspondence (the identity's canonical surface meshed once and its
    /// vertices found again in every frame: one topology, every format) or isosurface (marching
    /// cubes of every frame, each its own topology) [config default: correspondence].
    #[arg(long, value_enum, value_name = "MODE")]
    pub track: Option<TrackArg>,
    /// Correspondence tracking: the template's vertex budget (quadric simplification of the
    /// canonical surface; 0 keeps every marching-cubes vertex) [config default: 40000].
    #[arg(long, value_name = "N")]
    pub vertices: Option<usize>,
    /// Output format: obj or ply (binary) per frame; pc2: one topology.obj and a point cache of
    /// the vertex positions (Blender's Mesh Cache modifier); gltf: one animation.glb, the mesh
    /// with a morph target per frame keyed by an animation (Blender, three.js, Unreal); both
    /// need one topology (every model but a backward one meshed by isosurfaces); arkit-csv (animate): no meshes,
    /// ARKit blendshape weights in Live Link Face's CSV layout (arkit.csv; MetaHuman, DCC tools).
    #[arg(long, default_value = "obj")]
    pub format: String,
    /// Same as --format ply.
    #[arg(long)]
    pub ply: bool,
    /// No facial smoothing (paper Eq. 11-15) even where the head model wants it: the
    /// deformation at full weight everywhere (the paper's ablation).
    #[arg(long)]
    pub no_smoothing: bool,
}

impl MeshArgs {
    /// The config file (or `default` without one) and the flags.
    pub fn settings(&self, default: HeadMeshConfig) -> Result<HeadMeshConfig> {
        let mut config: HeadMeshConfig = match &self.config {
            Some(path) => load_toml(path)?,
            None => default,
        };
        if let Some(r) = self.resolution {
            config.grid.resolution = r;
        }
        if let Some(n) = self.keyframe_every {
            config.keyframe_every = n;
        }
        if let Some(t) = self.track {
            config.track = match t {
                TrackArg::Correspondence => Tracking::Correspondence,
                TrackArg::Isosurface => Tracking::Isosurface,
            };
        }
        if let Some(n) = self.vertices {
            config.correspondence.vertices = n;
        }
        if self.no_smoothing {
            config.facial_smoothing = false;
        }
        Ok(config)
    }

    pub fn format(&self) -> Result<SequenceFormat> {
        if self.ply {
            return Ok(SequenceFormat::Ply);
        }
        SequenceFormat::parse(&self.format)
            .with_context(|| format!("--format {:?}: expected obj, ply, pc2 or gltf", self.format))
    }
}

#[derive(clap::Args, Debug, Clone)]
pub struct PreviewArgs {
    /// front, three-quarter or side.
    #[arg(long, default_value = "front")]
    pub view: String,
    /// Frame size, WIDTHxHEIGHT pixels (a contact sheet's tiles).
    #[arg(long, default_value = "512x512")]
    pub size: String,
    /// Frame the face only (the front quarter of the head along +z), to judge the lips.
    #[arg(long)]
    pub face: bool,
}

impl PreviewArgs {
    pub fn options(&self) -> Result<PreviewOptions> {
        let view = View::parse(&self.view).with_context(|| {
            format!(
                "--view {:?}: expected front, three-quarter or side",
                self.view
            )
        })?;
        let (w, h) = self
            .size
            .split_once('x')
            .with_context(|| format!("--size {:?}: expected WIDTHxHEIGHT", self.size))?;
        let (width, height): (usize, usize) = (
            w.parse()
                .with_context(|| format!("--size {:?}", self.size))?,
            h.parse()
                .with_context(|| format!("--size {:?}", self.size))?,
        );
        if !(16..=8192).contains(&width) || !(16..=8192).contains(&height) {
            bail!("--size {}: each side must be 16..=8192 pixels", self.size);
        }
        Ok(PreviewOptions {
            view,
            width,
            height,
            face: self.face,
            ..PreviewOptions::default()
        })
    }
}
