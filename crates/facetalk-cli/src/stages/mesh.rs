//! Meshing an expression-code sequence frame by frame, writing the frames while the next is
//! meshed: `mesh` and `animate`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use facetalk_core::{HostTensor, load_toml};
use facetalk_mesh::{HeadMeshConfig, HeadMesher, Mesh, SequenceFormat, SequenceWriter};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel};
use indicatif::{ProgressBar, ProgressStyle};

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
    /// the previous frame's surface (1: every frame coarse to fine) [config default: 24].
    #[arg(long, value_name = "N")]
    pub keyframe_every: Option<usize>,
    /// Output format: obj or ply (binary) per frame; pc2: one topology.obj and a point cache of
    /// the vertex positions (constant-topology models; Blender's Mesh Cache modifier); gltf:
    /// one animation.glb, the mesh with a morph target per frame keyed by an animation
    /// (constant-topology models; Blender, three.js, Unreal).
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
            .with_context(|| format!("--format {:?}: expected obj, ply, pc2 or gltf", self.format))
    }
}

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

/// Meshes every frame of `codes` [N, d_exp] into `out/frame_00000.EXT`, ...; frames already
/// written are skipped, so an interrupted run resumes. The meshes of the frames in `keep` that
/// were meshed now are also returned (a preview draws them without reading them back).
#[allow(clippy::too_many_arguments)]
pub fn mesh_frames(
    model: &NphmModel,
    identity: IdentityState,
    codes: &HostTensor,
    config: HeadMeshConfig,
    out: &Path,
    format: SequenceFormat,
    device: &Device,
    fps: f64,
    keep: &[usize],
) -> Result<(MeshRun, BTreeMap<usize, Mesh>)> {
    let [frames, d] = codes.shape[..] else {
        bail!(
            "expression codes must be [N, d_exp], found {:?}",
            codes.shape
        );
    };
    let format = if format.single_file() && !model.info().variant.constant_topology() {
        tracing::warn!(
            "the {} head model's topology changes per frame: writing per-frame PLY instead of \
             one {} file",
            model.info().variant.name(),
            format.name()
        );
        SequenceFormat::Ply
    } else {
        format
    };
    let writer = SequenceWriter::open(out, format, frames)
        .with_context(|| format!("opening {}", out.display()))?
        .with_fps(fps);
    let already_written: Vec<bool> = (0..frames).map(|f| writer.done(f)).collect();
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
    let mut seconds_meshing = 0.0f64;
    let mut kept = BTreeMap::new();
    // Frames are written on other threads while the next is meshed: writing is mostly waiting
    // for the disk (each file is synced before its rename), meshing is compute. Per-frame files
    // are written by several threads at once, so their syncs overlap.
    let (to_writer, frames_to_write) = std::sync::mpsc::sync_channel::<(usize, Mesh)>(4);
    // A writer that fails drops the receiver, so the meshing loop's next send fails and stops.
    let frames_to_write = std::sync::Mutex::new(Some(frames_to_write));
    let writer_threads = if writer.per_frame_files() { 3 } else { 1 };
    let (dir, per_frame) = (writer.dir().to_path_buf(), writer.per_frame_files());
    let writer = std::sync::Mutex::new(writer);
    let poisoned = || anyhow::anyhow!("a frame writer panicked");
    let write = |f: usize, mesh: &Mesh| -> Result<()> {
        if per_frame {
            facetalk_mesh::write_frame_file(&dir, f, format, mesh)?;
        } else {
            writer.lock().map_err(|_| poisoned())?.write(f, mesh)?;
        }
        Ok(())
    };
    let seconds_writing = std::thread::scope(|scope| -> Result<f64> {
        let writing: Vec<_> = (0..writer_threads)
            .map(|_| {
                scope.spawn(|| -> Result<f64> {
                    let mut seconds = 0.0f64;
                    let written = (|| loop {
                        let next = match &*frames_to_write.lock().map_err(|_| poisoned())? {
                            Some(frames) => frames.recv(),
                            None => return Ok(()),
                        };
                        let Ok((f, mesh)) = next else {
                            return Ok(());
                        };
                        let started = std::time::Instant::now();
                        write(f, &mesh)
                            .with_context(|| format!("writing frame {f} to {}", out.display()))?;
                        seconds += started.elapsed().as_secs_f64();
                        bar.inc(1);
                    })();
                    if written.is_err()
                        && let Ok(mut frames) = frames_to_write.lock()
                    {
                        frames.take();
                    }
                    written.map(|()| seconds)
                })
            })
            .collect();
        let meshing = (|| -> Result<()> {
            for (f, &written) in already_written.iter().enumerate() {
                if written {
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
                seconds_meshing += started.elapsed().as_secs_f64();
                queries += stats.deformed_queries + stats.identity_queries;
                tracked += usize::from(stats.tracked);
                meshed += 1;
                tracing::debug!(
                    frame = f,
                    ?stats,
                    triangles = mesh.faces.len(),
                    "frame meshed"
                );
                if keep.contains(&f) {
                    kept.insert(f, mesh.clone());
                }
                if to_writer.send((f, mesh)).is_err() {
                    // The writer stopped on an error, which its join reports.
                    break;
                }
            }
            Ok(())
        })();
        drop(to_writer);
        let mut seconds = 0.0;
        for thread in writing {
            seconds += thread.join().map_err(|_| poisoned())??;
        }
        meshing?;
        Ok(seconds)
    })?;
    bar.finish_and_clear();
    writer.into_inner().map_err(|_| poisoned())?.finish()?;
    tracing::info!(
        frames,
        meshed,
        tracked,
        queries_per_frame = queries / meshed.max(1),
        output = %out.display(),
        "meshes written"
    );
    let run = MeshRun {
        frames,
        meshed,
        tracked,
        queries_per_frame: queries / meshed.max(1),
        seconds_meshing,
        seconds_writing,
    };
    Ok((run, kept))
}
