//! Meshing an expression-code sequence frame by frame, writing the frames while the next is
//! meshed; resumable: frames already written are kept, and meshing restarts at the keyframe
//! before the first missing one, so a resumed run writes the bytes an uninterrupted run does.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;

use burn::prelude::*;
use facetalk_mesh::{HeadMeshConfig, HeadMesher, Mesh, SequenceFormat, SequenceWriter};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel};

use crate::codes::ExpressionSequence;
use crate::error::{Context, PipelineError, Result};
use crate::progress::{Progress, Stage};

/// What one meshing run did.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct MeshRun {
    pub frames: usize,
    /// Frames meshed and written now (the others were already written).
    pub meshed: usize,
    /// Frames already written that a resumed run meshed again: those from the keyframe before
    /// a missing frame, to follow the surface as the first run did.
    pub replayed: usize,
    pub tracked: usize,
    pub queries_per_frame: usize,
    pub seconds_meshing: f64,
    pub seconds_writing: f64,
}

/// The format `model` can be written in: per-frame PLY where one file needs one topology and
/// the model's changes per frame.
pub fn effective_format(model: &NphmModel, format: SequenceFormat) -> SequenceFormat {
    if format.single_file() && !model.info().variant.constant_topology() {
        tracing::warn!(
            "the {} head model's topology changes per frame: writing per-frame PLY instead of \
             one {} file",
            model.info().variant.name(),
            format.name()
        );
        SequenceFormat::Ply
    } else {
        format
    }
}

/// The frames that must be meshed to write the missing ones as an uninterrupted run would:
/// each missing frame and the frames from the keyframe before it.
fn frames_to_mesh(written: &[bool], config: &HeadMeshConfig) -> Vec<bool> {
    let mut needed = vec![false; written.len()];
    for (g, _) in written.iter().enumerate().filter(|(_, w)| !**w) {
        for n in &mut needed[config.keyframe_before(g)..=g] {
            *n = true;
        }
    }
    needed
}

/// Meshes every frame of `codes` into `out` (`frame_00000.EXT`, ... or one file); frames
/// already written are kept, so an interrupted run resumes. The meshes of the frames in `keep`
/// that were meshed now are also returned (a preview draws them without reading them back).
#[allow(clippy::too_many_arguments)]
pub fn mesh_frames(
    model: &NphmModel,
    identity: IdentityState,
    codes: &ExpressionSequence,
    config: HeadMeshConfig,
    out: &Path,
    format: SequenceFormat,
    device: &Device,
    keep: &[usize],
    progress: &dyn Progress,
) -> Result<(MeshRun, BTreeMap<usize, Mesh>)> {
    let frames = codes.frames();
    let format = effective_format(model, format);
    let writer = SequenceWriter::open(out, format, frames)
        .context(|| format!("opening {}", out.display()))?
        .with_fps(codes.fps);
    let written: Vec<bool> = (0..frames).map(|f| writer.done(f)).collect();
    let needed = frames_to_mesh(&written, &config);
    let mut mesher = HeadMesher::new(model, identity, config, device)?;
    if let Some(s) = mesher.smoothing() {
        tracing::info!(center = ?s.center, sigma = ?s.sigma, "facial smoothing");
    }
    let done = std::sync::atomic::AtomicUsize::new(written.iter().filter(|w| **w).count());
    progress.update(
        Stage::Mesh,
        done.load(std::sync::atomic::Ordering::Relaxed),
        frames,
    );
    let (mut queries, mut tracked, mut meshed, mut replayed) = (0usize, 0, 0, 0);
    let mut seconds_meshing = 0.0f64;
    let mut kept = BTreeMap::new();
    // Frames are written on other threads while the next is meshed: writing is mostly waiting
    // for the disk (each file is synced before its rename), meshing is compute. Per-frame files
    // are written by several threads at once, so their syncs overlap.
    let (to_writer, frames_to_write) = std::sync::mpsc::sync_channel::<(usize, Mesh)>(4);
    // A writer that fails drops the receiver, so the meshing loop's next send fails and stops.
    let frames_to_write = Mutex::new(Some(frames_to_write));
    let writer_threads = if writer.per_frame_files() { 3 } else { 1 };
    let (dir, per_frame) = (writer.dir().to_path_buf(), writer.per_frame_files());
    let writer = Mutex::new(writer);
    let write = |f: usize, mesh: &Mesh| -> Result<()> {
        if per_frame {
            facetalk_mesh::write_frame_file(&dir, f, format, mesh)?;
        } else {
            writer
                .lock()
                .map_err(|_| PipelineError::WriterPanicked)?
                .write(f, mesh)?;
        }
        Ok(())
    };
    let seconds_writing = std::thread::scope(|scope| -> Result<f64> {
        let writing: Vec<_> = (0..writer_threads)
            .map(|_| {
                scope.spawn(|| -> Result<f64> {
                    let mut seconds = 0.0f64;
                    let result = (|| loop {
                        let next = match &*frames_to_write
                            .lock()
                            .map_err(|_| PipelineError::WriterPanicked)?
                        {
                            Some(frames) => frames.recv(),
                            None => return Ok(()),
                        };
                        let Ok((f, mesh)) = next else {
                            return Ok(());
                        };
                        let started = std::time::Instant::now();
                        write(f, &mesh)
                            .context(|| format!("writing frame {f} to {}", out.display()))?;
                        seconds += started.elapsed().as_secs_f64();
                        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                        progress.update(Stage::Mesh, n, frames);
                    })();
                    if result.is_err()
                        && let Ok(mut frames) = frames_to_write.lock()
                    {
                        frames.take();
                    }
                    result.map(|()| seconds)
                })
            })
            .collect();
        let meshing = (|| -> Result<()> {
            let mut following = false;
            for f in 0..frames {
                if !needed[f] {
                    following = false;
                    continue;
                }
                if !following {
                    mesher.seek(f);
                    following = true;
                }
                let code = codes.frame(f);
                let code =
                    Tensor::<1>::from_data(TensorData::new(code.to_vec(), [code.len()]), device);
                let started = std::time::Instant::now();
                let (mesh, stats) = mesher.frame(code).context(|| format!("frame {f}"))?;
                seconds_meshing += started.elapsed().as_secs_f64();
                queries += stats.deformed_queries + stats.identity_queries;
                tracked += usize::from(stats.tracked);
                tracing::debug!(
                    frame = f,
                    ?stats,
                    triangles = mesh.faces.len(),
                    "frame meshed"
                );
                if written[f] {
                    replayed += 1;
                    continue;
                }
                meshed += 1;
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
            seconds += thread.join().map_err(|_| PipelineError::WriterPanicked)??;
        }
        meshing?;
        Ok(seconds)
    })?;
    progress.finish(Stage::Mesh);
    writer
        .into_inner()
        .map_err(|_| PipelineError::WriterPanicked)?
        .finish()?;
    let queries_per_frame = queries / (meshed + replayed).max(1);
    tracing::info!(
        frames,
        meshed,
        replayed,
        tracked,
        queries_per_frame,
        output = %out.display(),
        "meshes written"
    );
    let run = MeshRun {
        frames,
        meshed,
        replayed,
        tracked,
        queries_per_frame,
        seconds_meshing,
        seconds_writing,
    };
    Ok((run, kept))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_run_meshes_from_the_keyframe_before_each_missing_frame() {
        let config = HeadMeshConfig {
            keyframe_every: 4,
            ..HeadMeshConfig::default()
        };
        // Frames 0-5 written, 6 missing, 7-9 written, 10 missing.
        let written: Vec<bool> = (0..12).map(|f| f != 6 && f < 10).collect();
        let needed: Vec<usize> = frames_to_mesh(&written, &config)
            .iter()
            .enumerate()
            .filter_map(|(f, n)| n.then_some(f))
            .collect();
        assert_eq!(needed, vec![4, 5, 6, 8, 9, 10, 11]);
        let every_frame = HeadMeshConfig {
            keyframe_every: 0,
            ..config
        };
        assert!(
            frames_to_mesh(&written, &every_frame)[..12]
                .iter()
                .all(|n| *n)
        );
        assert!(frames_to_mesh(&[true; 5], &config).iter().all(|n| !n));
    }
}
