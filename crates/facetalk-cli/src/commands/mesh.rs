//! `facetalk mesh`: an expression-code sequence to one mesh per frame.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use facetalk_core::{CodeKind, DeviceChoice, HostTensor, load_toml};
use facetalk_mesh::{HeadMeshConfig, HeadMesher, SequenceFormat, SequenceWriter};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel};
use indicatif::{ProgressBar, ProgressStyle};

use super::fingerprint::Fingerprint;
use super::{code_tensor, load_head_model, read_expression};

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

/// The meshing flags, shared with `animate`.
#[derive(clap::Args, Debug)]
pub struct MeshArgs {
    /// Mesh settings (TOML, see configs/mesh.toml); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Grid points per axis [config default: 256].
    #[arg(long)]
    pub resolution: Option<usize>,
    /// Backward models: a coarse-to-fine keyframe every N frames, the frames between follow
    /// the previous frame's surface (1: every frame coarse to fine) [config default: 24].
    #[arg(long, value_name = "N")]
    pub keyframe_every: Option<usize>,
    /// Output format: obj or ply (binary) per frame; pc2: one topology.obj and a point cache of
    /// the vertex positions (constant-topology models; Blender's Mesh Cache modifier).
    #[arg(long, default_value = "obj")]
    pub format: String,
    /// Same as --format ply.
    #[arg(long)]
    pub ply: bool,
}

impl MeshArgs {
    /// The config file (or the defaults, with `default_resolution` if given) and the flags.
    pub fn settings(&self, default_resolution: Option<usize>) -> Result<HeadMeshConfig> {
        let mut config: HeadMeshConfig = match &self.config {
            Some(path) => load_toml(path)?,
            None => HeadMeshConfig::default(),
        };
        if let (None, Some(r)) = (&self.config, default_resolution) {
            config.grid.resolution = r;
        }
        if let Some(r) = self.resolution {
            config.grid.resolution = r;
        }
        if let Some(n) = self.keyframe_every {
            config.keyframe_every = n;
        }
        Ok(config)
    }

    pub fn format(&self) -> Result<SequenceFormat> {
        if self.ply {
            return Ok(SequenceFormat::Ply);
        }
        SequenceFormat::parse(&self.format)
            .with_context(|| format!("--format {:?}: expected obj, ply or pc2", self.format))
    }
}

pub fn run(args: Args) -> Result<()> {
    let config = args.mesh.settings(None)?;
    let device = args.device.device();
    let model = load_head_model(&args.nphm, &device)?;
    let info = model.info().clone();
    let codes = read_expression(&args.codes)?;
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
    )?;
    Ok(())
}

/// Meshes every frame of `codes` [N, d_exp] into `out/frame_00000.EXT`, ...; frames already
/// written are skipped, so an interrupted run resumes.
/// What one meshing run did.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct MeshRun {
    pub frames: usize,
    /// Frames meshed now (the others were already written).
    pub meshed: usize,
    pub tracked: usize,
    pub queries_per_frame: usize,
    pub seconds_meshing: f64,
    pub seconds_writing: f64,
}

pub fn mesh_frames(
    model: &NphmModel,
    identity: IdentityState,
    codes: &HostTensor,
    config: HeadMeshConfig,
    out: &Path,
    format: SequenceFormat,
    device: &Device,
) -> Result<MeshRun> {
    let [frames, d] = codes.shape[..] else {
        bail!(
            "expression codes must be [N, d_exp], found {:?}",
            codes.shape
        );
    };
    let format = if format == SequenceFormat::Pc2 && !model.info().variant.constant_topology() {
        tracing::warn!(
            "the {} head model's topology changes per frame: writing per-frame PLY instead of a \
             point cache",
            model.info().variant.name()
        );
        SequenceFormat::Ply
    } else {
        format
    };
    let mut writer = SequenceWriter::open(out, format, frames)
        .with_context(|| format!("opening {}", out.display()))?;
    let mut mesher = HeadMesher::new(model, identity, config, device)?;
    if let Some(s) = mesher.smoothing() {
        tracing::info!(center = ?s.center, sigma = ?s.sigma, "facial smoothing");
    }
    let bar = ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames, {elapsed} (eta {eta})")
            .expect("valid template"),
    );
    bar.set_message("meshing");
    let (mut queries, mut tracked, mut meshed) = (0usize, 0usize, 0usize);
    let (mut seconds_meshing, mut seconds_writing) = (0.0f64, 0.0f64);
    for f in 0..frames {
        if writer.done(f) {
            tracing::debug!(frame = f, "already written, skipped");
            bar.inc(1);
            continue;
        }
        let code = Tensor::<1>::from_data(
            TensorData::new(codes.data[f * d..(f + 1) * d].to_vec(), [d]),
            device,
        );
        let started = std::time::Instant::now();
        let (mesh, stats) = mesher.frame(code).with_context(|| format!("frame {f}"))?;
        let meshed_at = std::time::Instant::now();
        seconds_meshing += (meshed_at - started).as_secs_f64();
        writer
            .write(f, &mesh)
            .with_context(|| format!("writing frame {f} to {}", out.display()))?;
        seconds_writing += meshed_at.elapsed().as_secs_f64();
        queries += stats.deformed_queries + stats.identity_queries;
        tracked += usize::from(stats.tracked);
        meshed += 1;
        tracing::debug!(
            frame = f,
            ?stats,
            triangles = mesh.faces.len(),
            "frame written"
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    writer.finish()?;
    tracing::info!(
        frames,
        meshed,
        tracked,
        queries_per_frame = queries / meshed.max(1),
        output = %out.display(),
        "meshes written"
    );
    Ok(MeshRun {
        frames,
        meshed,
        tracked,
        queries_per_frame: queries / meshed.max(1),
        seconds_meshing,
        seconds_writing,
    })
}
