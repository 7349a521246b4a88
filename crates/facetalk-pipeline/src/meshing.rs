//! Meshing an expression-code sequence frame by frame, writing the frames while the next is
//! meshed; resumable: frames already written are kept, and meshing restarts at the keyframe
//! before the first missing one, so a resumed run writes the bytes an uninterrupted run does.
//! Correspondence tracking carries its vertices through keyframes: its state is saved at each
//! one, and a resumed run restarts at the latest keyframe with a saved state.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::*;
use facetalk_mesh::{
    CorrespondenceStats, HeadMeshConfig, HeadMesher, Mesh, SequenceFormat, SequenceWriter,
    TRACKING_STATES,
};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel};
use facetalk_tensor::{HostTensor, TensorFile, write_safetensors};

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
    /// Correspondence tracking over the frames meshed now, where it ran.
    pub correspondence: Option<CorrespondenceRun>,
}

/// Correspondence tracking over a run's frames.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct CorrespondenceRun {
    pub vertices: usize,
    /// Vertices that move (the rest are outside the facial smoothing's reach).
    pub active: usize,
    /// Mean per frame: queries with derivatives (the deformation's Jacobian, the SDF's
    /// gradient), part of the run's queries per frame.
    pub jacobian_queries_per_frame: f64,
    /// Summed over frames: vertices solved again from the template, vertices that failed that
    /// too or landed on another root of the inverse (`discontinuous`; all moved with their
    /// neighbours), faces turned over against the frame before's.
    pub restarted: usize,
    pub failed: usize,
    #[serde(default)]
    pub discontinuous: usize,
    /// Summed over frames: vertices kept where they were in the frame before (the corners of
    /// faces the fills left turned over; part of `failed`).
    #[serde(default)]
    pub held: usize,
    pub flipped_faces: usize,
    /// Over all frames: the largest |SDF| at a moving vertex, the mean of the frames' mean
    /// |SDF|, the smallest face angle.
    pub max_abs_sdf: f32,
    pub mean_abs_sdf: f32,
    pub min_angle_degrees: f32,
}

impl CorrespondenceRun {
    fn add(&mut self, s: &CorrespondenceStats, frames_before: usize) {
        self.vertices = s.vertices;
        self.active = s.active;
        let n = frames_before as f64;
        self.jacobian_queries_per_frame =
            (self.jacobian_queries_per_frame * n + s.jacobians as f64) / (n + 1.0);
        self.restarted += s.restarted;
        self.failed += s.failed;
        self.discontinuous += s.discontinuous;
        self.held += s.held;
        self.flipped_faces += s.flipped_faces;
        self.max_abs_sdf = self.max_abs_sdf.max(s.max_abs_sdf);
        self.mean_abs_sdf = (self.mean_abs_sdf * n as f32 + s.mean_abs_sdf) / (n as f32 + 1.0);
        self.min_angle_degrees = if frames_before == 0 {
            s.min_angle_degrees
        } else {
            self.min_angle_degrees.min(s.min_angle_degrees)
        };
    }
}

/// The format a mesher's frames can be written in: per-frame PLY where one file needs one
/// topology and the frames have their own (a backward model meshed by isosurfaces).
pub fn effective_format<M: HeadModel>(
    mesher: &HeadMesher<M>,
    format: SequenceFormat,
) -> SequenceFormat {
    if format.single_file() && !mesher.constant_topology() {
        tracing::warn!(
            "isosurface meshing gives each frame its own topology: writing per-frame PLY \
             instead of one {} file (correspondence tracking keeps one)",
            format.name()
        );
        SequenceFormat::Ply
    } else {
        format
    }
}

/// The frames that must be meshed to write the missing ones as an uninterrupted run would:
/// each missing frame and the frames from the latest keyframe before it that a run can
/// restart at (`restartable`; frame 0 always is).
fn frames_to_mesh(
    written: &[bool],
    config: &HeadMeshConfig,
    restartable: impl Fn(usize) -> bool,
) -> Vec<bool> {
    let mut needed = vec![false; written.len()];
    for (g, _) in written.iter().enumerate().filter(|(_, w)| !**w) {
        let mut start = config.keyframe_before(g);
        while start > 0 && !restartable(start) {
            start = config.keyframe_before(start - 1);
        }
        for n in &mut needed[start..=g] {
            *n = true;
        }
    }
    needed
}

/// Correspondence tracking's saved states, one per keyframe while a run is under way
/// (`OUT/.tracking/keyframe_NNNNNN.safetensors`): the tracker's state before that frame.
struct TrackingStates {
    dir: PathBuf,
    saved: BTreeSet<usize>,
}

impl TrackingStates {
    fn open(out: &Path) -> Result<Self> {
        let dir = out.join(TRACKING_STATES);
        let mut saved = BTreeSet::new();
        if dir.is_dir() {
            let entries = std::fs::read_dir(&dir).map_err(|e| PipelineError::io(&dir, e))?;
            for entry in entries.filter_map(|e| e.ok()) {
                let name = entry.file_name().to_string_lossy().into_owned();
                if let Some(frame) = name
                    .strip_prefix("keyframe_")
                    .and_then(|n| n.strip_suffix(".safetensors"))
                    .and_then(|n| n.parse().ok())
                {
                    saved.insert(frame);
                }
            }
        }
        Ok(Self { dir, saved })
    }

    fn path(&self, frame: usize) -> PathBuf {
        self.dir.join(format!("keyframe_{frame:06}.safetensors"))
    }

    fn load(&self, frame: usize) -> Result<TensorFile> {
        Ok(TensorFile::open(self.path(frame))?)
    }

    fn save(&mut self, frame: usize, state: &[(&'static str, HostTensor)]) -> Result<()> {
        std::fs::create_dir_all(&self.dir).map_err(|e| PipelineError::io(&self.dir, e))?;
        let named: Vec<(&str, &HostTensor)> = state.iter().map(|(k, t)| (*k, t)).collect();
        write_safetensors(self.path(frame), &named, BTreeMap::new())?;
        self.saved.insert(frame);
        Ok(())
    }

    /// Removes the states no resumed run needs: those followed by a later state with every
    /// frame between written.
    fn prune(&mut self, written: impl Fn(usize) -> bool) -> Result<()> {
        let saved: Vec<usize> = self.saved.iter().copied().collect();
        for pair in saved.windows(2) {
            if (pair[0]..pair[1]).all(&written) {
                let path = self.path(pair[0]);
                std::fs::remove_file(&path).map_err(|e| PipelineError::io(&path, e))?;
                self.saved.remove(&pair[0]);
            }
        }
        Ok(())
    }

    /// Every frame written: no state is needed any more.
    fn clear(self) -> Result<()> {
        if self.dir.is_dir() {
            std::fs::remove_dir_all(&self.dir).map_err(|e| PipelineError::io(&self.dir, e))?;
        }
        Ok(())
    }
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
    let mut mesher = HeadMesher::new(model, identity, config, device)?;
    let format = effective_format(&mesher, format);
    let writer = SequenceWriter::open(out, format, frames)
        .context(|| format!("opening {}", out.display()))?
        .with_fps(codes.fps);
    let written: Vec<bool> = (0..frames).map(|f| writer.done(f)).collect();
    let mut states = TrackingStates::open(out)?;
    let carries_state = mesher.carries_state();
    let needed = frames_to_mesh(&written, &config, |k| {
        !carries_state || states.saved.contains(&k)
    });
    // Frames written by this run (the writers set them), for pruning the saved states.
    let written_now: Vec<AtomicBool> = (0..frames).map(|_| AtomicBool::new(false)).collect();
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
    let (mut correspondence, mut corresponded) = (None, 0usize);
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
                        written_now[f].store(true, Ordering::Release);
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
                    if carries_state && f > 0 {
                        let state = states
                            .load(f)
                            .context(|| format!("resuming at frame {f}"))?;
                        mesher.seek_restored(f, &state)?;
                    } else {
                        mesher.seek(f);
                    }
                    following = true;
                } else if carries_state
                    && config.keyframe_before(f) == f
                    && !states.saved.contains(&f)
                    && let Some(state) = mesher.tracking_state()
                {
                    states.save(f, &state)?;
                    states.prune(|g| written[g] || written_now[g].load(Ordering::Acquire))?;
                }
                let code = codes.frame(f);
                let code =
                    Tensor::<1>::from_data(TensorData::new(code.to_vec(), [code.len()]), device);
                let started = std::time::Instant::now();
                let (mesh, stats) = mesher.frame(code).context(|| format!("frame {f}"))?;
                seconds_meshing += started.elapsed().as_secs_f64();
                queries += stats.deformed_queries + stats.identity_queries;
                tracked += usize::from(stats.tracked);
                if let Some(c) = &stats.correspondence {
                    let run = correspondence.get_or_insert_with(CorrespondenceRun::default);
                    run.add(c, corresponded);
                    corresponded += 1;
                }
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
    states.clear()?;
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
        correspondence,
    };
    if let Some(c) = &run.correspondence {
        tracing::info!(
            vertices = c.vertices,
            failed = c.failed,
            flipped = c.flipped_faces,
            max_abs_sdf = c.max_abs_sdf,
            "correspondence tracking"
        );
    }
    Ok((run, kept))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saved_states_are_kept_while_a_resumed_run_could_need_them() {
        let dir = tempfile::tempdir().unwrap();
        let mut states = TrackingStates::open(dir.path()).unwrap();
        let state = [("x", HostTensor::new(vec![1, 3], vec![0.5, 0.25, 1.0]))];
        for k in [2, 4, 6] {
            states.save(k, &state).unwrap();
        }
        // Frames 0-4 written, 5 not: state 2 is not needed (2 and 3 are written), 4 and 6 are.
        states.prune(|f| f < 5).unwrap();
        let reopened = TrackingStates::open(dir.path()).unwrap();
        assert_eq!(reopened.saved.iter().copied().collect::<Vec<_>>(), [4, 6]);
        assert_eq!(reopened.load(4).unwrap().tensors["x"], state[0].1);
        reopened.clear().unwrap();
        assert!(!dir.path().join(TRACKING_STATES).exists());
    }

    #[test]
    fn a_resumed_run_meshes_from_the_keyframe_before_each_missing_frame() {
        let config = HeadMeshConfig {
            keyframe_every: 4,
            ..HeadMeshConfig::default()
        };
        // Frames 0-5 written, 6 missing, 7-9 written, 10 missing.
        let written: Vec<bool> = (0..12).map(|f| f != 6 && f < 10).collect();
        let listed = |needed: Vec<bool>| -> Vec<usize> {
            needed
                .iter()
                .enumerate()
                .filter_map(|(f, n)| n.then_some(f))
                .collect()
        };
        let any = |_| true;
        assert_eq!(
            listed(frames_to_mesh(&written, &config, any)),
            vec![4, 5, 6, 8, 9, 10, 11]
        );
        let every_frame = HeadMeshConfig {
            keyframe_every: 0,
            ..config
        };
        assert!(
            frames_to_mesh(&written, &every_frame, any)[..12]
                .iter()
                .all(|n| *n)
        );
        assert!(frames_to_mesh(&[true; 5], &config, any).iter().all(|n| !n));
        // Only keyframe 4 has a saved state: frame 10 restarts there too.
        assert_eq!(
            listed(frames_to_mesh(&written, &config, |k| k == 4)),
            (4..12).collect::<Vec<_>>()
        );
        assert_eq!(
            listed(frames_to_mesh(&written, &config, |_| false)),
            (0..12).collect::<Vec<_>>()
        );
    }
}
