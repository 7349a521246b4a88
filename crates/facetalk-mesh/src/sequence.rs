//! Writing and reading mesh sequences: one file per frame (OBJ, binary PLY), or, where every frame
//! shares one topology (forward and parametric head models), one `topology.obj` plus a point
//! cache of the vertex positions (`animation.pc2`, the PointCache2 format of Blender's Mesh Cache
//! modifier and 3ds Max: header `POINTCACHE2\0`, version 1, vertex count, start frame, sample
//! rate, frame count; then frame-major f32 xyz, little-endian).
//!
//! The point cache grows frame by frame in `animation.pc2.partial` (so a rerun resumes after
//! the last whole frame) and is renamed when the sequence is complete. A glTF sequence
//! (`animation.glb`, [`crate::gltf`]) is staged the same way (`animation.glb.partial` and the
//! topology in `animation.glb.topology.partial`) and assembled when the last frame is in.

use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::gltf::FramePositions;
use crate::{Mesh, MeshError};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceFormat {
    Obj,
    Ply,
    Pc2,
    Gltf,
}

impl SequenceFormat {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "obj" => Some(Self::Obj),
            "ply" => Some(Self::Ply),
            "pc2" => Some(Self::Pc2),
            "gltf" | "glb" => Some(Self::Gltf),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Obj => "obj",
            Self::Ply => "ply",
            Self::Pc2 => "pc2",
            Self::Gltf => "gltf",
        }
    }

    /// One file for the whole sequence, staged frame by frame in order (point cache, glTF).
    pub fn single_file(self) -> bool {
        matches!(self, Self::Pc2 | Self::Gltf)
    }
}

pub const TOPOLOGY: &str = "topology.obj";
pub const POINT_CACHE: &str = "animation.pc2";
pub const ANIMATION_GLB: &str = "animation.glb";
/// The folder of correspondence tracking's saved states (one per keyframe, while a run is
/// under way), inside a sequence folder.
pub const TRACKING_STATES: &str = ".tracking";
const GLB_TOPOLOGY: &str = "animation.glb.topology.partial";
const MAGIC: &[u8; 12] = b"POINTCACHE2\0";
const HEADER: u64 = 32;

fn io(path: &Path, e: std::io::Error) -> MeshError {
    MeshError::Read {
        path: path.into(),
        message: e.to_string(),
    }
}

/// Where frame `f` of a per-frame sequence goes.
pub fn frame_path(dir: &Path, f: usize, format: SequenceFormat) -> PathBuf {
    dir.join(format!("frame_{f:05}.{}", format.name()))
}

/// Writes frame `f` of a per-frame format (OBJ or PLY) into `dir`, atomically.
pub fn write_frame_file(
    dir: &Path,
    f: usize,
    format: SequenceFormat,
    mesh: &Mesh,
) -> Result<(), MeshError> {
    let path = frame_path(dir, f, format);
    match format {
        SequenceFormat::Obj => mesh.write_obj(path),
        SequenceFormat::Ply => mesh.write_ply(path),
        SequenceFormat::Pc2 | SequenceFormat::Gltf => Err(MeshError::Read {
            path,
            message: "a single-file sequence is not written frame by frame".into(),
        }),
    }
}

/// Writes the frames of one sequence into a folder.
pub struct SequenceWriter {
    dir: PathBuf,
    format: SequenceFormat,
    frames: usize,
    /// Frames per second (glTF keyframe times).
    fps: f64,
    /// Point cache or glTF: the partial file, its vertex count and the frames already in it.
    cache: Option<(std::fs::File, usize, usize)>,
}

impl SequenceWriter {
    /// `frames` in all; a point cache resumes from its partial file.
    pub fn open(dir: &Path, format: SequenceFormat, frames: usize) -> Result<Self, MeshError> {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let mut w = Self {
            dir: dir.into(),
            format,
            frames,
            fps: 24.0,
            cache: None,
        };
        if format.single_file() && !w.final_file().exists() {
            let partial = w.partial();
            if let Ok(mut file) = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(&partial)
            {
                let mut head = [0u8; HEADER as usize];
                if file.read_exact(&mut head).is_ok() && &head[..12] == MAGIC {
                    let points = u32::from_le_bytes(head[16..20].try_into().expect("4")) as usize;
                    let len = file.metadata().map_err(|e| io(&partial, e))?.len();
                    let done = ((len - HEADER) / (12 * points.max(1) as u64)) as usize;
                    // Drop a torn last frame.
                    file.set_len(HEADER + (done * 12 * points) as u64)
                        .map_err(|e| io(&partial, e))?;
                    file.seek(SeekFrom::End(0)).map_err(|e| io(&partial, e))?;
                    w.cache = Some((file, points, done.min(frames)));
                }
            }
        }
        Ok(w)
    }

    /// The frame rate glTF keyframes are timed at (24 unless set).
    pub fn with_fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }

    /// The sequence's one file (single-file formats).
    fn final_file(&self) -> PathBuf {
        self.dir.join(match self.format {
            SequenceFormat::Gltf => ANIMATION_GLB,
            _ => POINT_CACHE,
        })
    }

    fn partial(&self) -> PathBuf {
        let mut name = self.final_file().into_os_string();
        name.push(".partial");
        name.into()
    }

    /// Where the topology of a single-file sequence is kept.
    fn topology(&self) -> PathBuf {
        self.dir.join(match self.format {
            SequenceFormat::Gltf => GLB_TOPOLOGY,
            _ => TOPOLOGY,
        })
    }

    /// Whether frame `f` is already written (a rerun skips it).
    pub fn done(&self, f: usize) -> bool {
        if self.format.single_file() {
            self.final_file().exists() || self.cache.as_ref().is_some_and(|c| f < c.2)
        } else {
            frame_path(&self.dir, f, self.format).exists()
        }
    }

    /// Writes frame `f` (frames of a point cache come in order).
    pub fn write(&mut self, f: usize, mesh: &Mesh) -> Result<(), MeshError> {
        match self.format {
            SequenceFormat::Pc2 | SequenceFormat::Gltf => self.append(f, mesh),
            per_frame => write_frame_file(&self.dir, f, per_frame, mesh),
        }
    }

    /// Whether frames go to files of their own, which several threads may write at once
    /// ([`write_frame_file`]); a point cache is one file written in order.
    pub fn per_frame_files(&self) -> bool {
        !self.format.single_file()
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn format(&self) -> SequenceFormat {
        self.format
    }

    fn append(&mut self, f: usize, mesh: &Mesh) -> Result<(), MeshError> {
        let partial = self.partial();
        if self.cache.is_none() {
            let topology = Mesh {
                normals: Vec::new(),
                ..mesh.clone()
            };
            topology.write_obj(self.topology())?;
            let mut file = std::fs::File::create(&partial).map_err(|e| io(&partial, e))?;
            let mut head = Vec::with_capacity(HEADER as usize);
            head.extend_from_slice(MAGIC);
            head.extend_from_slice(&1i32.to_le_bytes());
            head.extend_from_slice(&(mesh.positions.len() as i32).to_le_bytes());
            head.extend_from_slice(&0f32.to_le_bytes());
            head.extend_from_slice(&1f32.to_le_bytes());
            head.extend_from_slice(&(self.frames as i32).to_le_bytes());
            file.write_all(&head).map_err(|e| io(&partial, e))?;
            self.cache = Some((file, mesh.positions.len(), 0));
        }
        let (file, points, done) = self.cache.as_mut().expect("opened above");
        if mesh.positions.len() != *points {
            return Err(MeshError::Read {
                path: partial,
                message: format!(
                    "frame {f} has {} vertices, the sequence {points}: the topology changes \
                     between frames (use --format obj or ply)",
                    mesh.positions.len()
                ),
            });
        }
        if f != *done {
            return Err(MeshError::Read {
                path: partial,
                message: format!(
                    "frame {f} comes after {done} frames; a single-file sequence is written in \
                     order"
                ),
            });
        }
        let bytes: Vec<u8> = mesh
            .positions
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        file.write_all(&bytes).map_err(|e| io(&partial, e))?;
        *done += 1;
        Ok(())
    }

    /// Completes the sequence: renames a finished point cache into place, or assembles the
    /// glTF file from the staged frames.
    pub fn finish(mut self) -> Result<(), MeshError> {
        let Some((file, _, done)) = self.cache.take() else {
            return Ok(());
        };
        let partial = self.partial();
        file.sync_all().map_err(|e| io(&partial, e))?;
        drop(file);
        if done != self.frames {
            return Ok(());
        }
        match self.format {
            SequenceFormat::Gltf => {
                let base = Mesh::read_obj(self.topology())?;
                let frames = read_point_cache(&partial)?;
                crate::gltf::write_glb(&self.final_file(), &base, &frames, self.fps)?;
                for staged in [partial, self.topology()] {
                    std::fs::remove_file(&staged).map_err(|e| io(&staged, e))?;
                }
            }
            _ => std::fs::rename(&partial, self.final_file()).map_err(|e| io(&partial, e))?,
        }
        Ok(())
    }
}

/// Opens a point cache and checks its header against the file: (the file, positioned after the
/// header, vertex count, frame count).
fn point_cache_header(path: &Path) -> Result<(std::fs::File, usize, usize), MeshError> {
    let bad = |m: &str| MeshError::Read {
        path: path.into(),
        message: m.into(),
    };
    let mut file = std::fs::File::open(path).map_err(|e| io(path, e))?;
    let mut head = [0u8; HEADER as usize];
    match file.read_exact(&mut head) {
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            return Err(bad("not a PointCache2 file"));
        }
        other => other.map_err(|e| io(path, e))?,
    }
    if &head[..12] != MAGIC {
        return Err(bad("not a PointCache2 file"));
    }
    let int = |at: usize| i32::from_le_bytes(head[at..at + 4].try_into().expect("4"));
    let (points, frames) = (int(16), int(28));
    if points < 0 || frames < 0 {
        return Err(bad("negative counts in the header"));
    }
    let (points, frames) = (points as usize, frames as usize);
    let need = (frames as u64)
        .checked_mul(12 * points as u64)
        .and_then(|body| body.checked_add(HEADER));
    let size = file.metadata().map_err(|e| io(path, e))?.len();
    if need != Some(size) {
        let need = need.map_or("more than 2^64".into(), |n| n.to_string());
        return Err(bad(&format!(
            "{size} bytes, the header says {points} vertices x {frames} frames = {need}"
        )));
    }
    Ok((file, points, frames))
}

/// Reads a point cache: every frame's positions.
pub fn read_point_cache(path: &Path) -> Result<Vec<Vec<[f32; 3]>>, MeshError> {
    let (mut file, points, frames) = point_cache_header(path)?;
    let mut bytes = Vec::with_capacity(frames * points * 12);
    file.read_to_end(&mut bytes).map_err(|e| io(path, e))?;
    Ok((0..frames)
        .map(|f| {
            (0..points)
                .map(|v| {
                    let at = 12 * (f * points + v);
                    std::array::from_fn(|a| {
                        f32::from_le_bytes(bytes[at + 4 * a..at + 4 * a + 4].try_into().expect("4"))
                    })
                })
                .collect()
        })
        .collect())
}

/// Removes a sequence's files from `dir` (per-frame meshes, topology, point cache and its
/// partial file), leaving anything else.
pub fn clear_sequence(dir: &Path) -> Result<(), MeshError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io(dir, e))?;
    for entry in entries.filter_map(|e| e.ok()) {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let frame =
            name.starts_with("frame_") && (name.ends_with(".obj") || name.ends_with(".ply"));
        let cache = [TOPOLOGY, POINT_CACHE, ANIMATION_GLB, GLB_TOPOLOGY].contains(&name.as_str())
            || name == format!("{POINT_CACHE}.partial")
            || name == format!("{ANIMATION_GLB}.partial");
        if (frame || cache) && path.is_file() {
            std::fs::remove_file(&path).map_err(|e| io(&path, e))?;
        }
        if name == TRACKING_STATES && path.is_dir() {
            std::fs::remove_dir_all(&path).map_err(|e| io(&path, e))?;
        }
    }
    Ok(())
}

/// The frames of a sequence folder: per-frame `frame_*.obj` / `frame_*.ply`,
/// `topology.obj` + `animation.pc2`, or `animation.glb`.
pub enum SequenceFiles {
    PerFrame(Vec<PathBuf>),
    PointCache { topology: PathBuf, cache: PathBuf },
    Gltf(PathBuf),
}

pub fn sequence_files(dir: &Path) -> Result<SequenceFiles, MeshError> {
    let (topology, cache) = (dir.join(TOPOLOGY), dir.join(POINT_CACHE));
    if topology.exists() && cache.exists() {
        return Ok(SequenceFiles::PointCache { topology, cache });
    }
    if dir.join(ANIMATION_GLB).exists() {
        return Ok(SequenceFiles::Gltf(dir.join(ANIMATION_GLB)));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("frame_") && (name.ends_with(".obj") || name.ends_with(".ply"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(MeshError::Read {
            path: dir.into(),
            message: "no frame_*.obj / frame_*.ply meshes, topology.obj + animation.pc2 or \
                      animation.glb"
                .into(),
        });
    }
    Ok(SequenceFiles::PerFrame(files))
}

impl SequenceFiles {
    pub fn len(&self) -> Result<usize, MeshError> {
        match self {
            Self::PerFrame(f) => Ok(f.len()),
            Self::PointCache { cache, .. } => {
                let mut head = [0u8; HEADER as usize];
                std::fs::File::open(cache)
                    .and_then(|mut f| f.read_exact(&mut head))
                    .map_err(|e| io(cache, e))?;
                Ok(i32::from_le_bytes(head[28..32].try_into().expect("4")).max(0) as usize)
            }
            Self::Gltf(path) => crate::gltf::glb_frames(path),
        }
    }

    pub fn is_empty(&self) -> Result<bool, MeshError> {
        Ok(self.len()? == 0)
    }

    /// The meshes of frames `picked` (normals recomputed for point-cache and glTF frames).
    pub fn read(&self, picked: &[usize]) -> Result<Vec<Mesh>, MeshError> {
        self.open()?.read(picked)
    }

    /// A reader for many reads: the topology parsed once, point-cache frames read on demand.
    pub fn open(&self) -> Result<SequenceReader, MeshError> {
        Ok(match self {
            Self::PerFrame(files) => SequenceReader::PerFrame(files.clone()),
            Self::Gltf(path) => {
                let (base, frames) = crate::gltf::read_glb(path)?;
                SequenceReader::Gltf {
                    path: path.clone(),
                    base,
                    frames,
                }
            }
            Self::PointCache { topology, cache } => {
                let base = Mesh::read_obj(topology)?;
                let (_, points, frames) = point_cache_header(cache)?;
                if points != base.positions.len() {
                    return Err(MeshError::Read {
                        path: cache.clone(),
                        message: format!(
                            "{points} vertices, {} has {}",
                            topology.display(),
                            base.positions.len()
                        ),
                    });
                }
                SequenceReader::PointCache {
                    path: cache.clone(),
                    base,
                    frames,
                }
            }
        })
    }
}

/// A sequence open for reading frames in any order and any number of times
/// ([`SequenceFiles::open`]): what a preview streaming a long clip in chunks needs.
pub enum SequenceReader {
    PerFrame(Vec<PathBuf>),
    /// The topology; frames are read from the cache file when asked for.
    PointCache {
        path: PathBuf,
        base: Mesh,
        frames: usize,
    },
    /// The whole file decoded (it is one buffer).
    Gltf {
        path: PathBuf,
        base: Mesh,
        frames: FramePositions,
    },
}

impl SequenceReader {
    pub fn len(&self) -> usize {
        match self {
            Self::PerFrame(files) => files.len(),
            Self::PointCache { frames, .. } => *frames,
            Self::Gltf { frames, .. } => frames.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The meshes of frames `picked` (normals recomputed for point-cache and glTF frames).
    pub fn read(&self, picked: &[usize]) -> Result<Vec<Mesh>, MeshError> {
        let frames = self.len();
        let missing = |path: &Path, k: usize| MeshError::Read {
            path: path.into(),
            message: format!("frame {k}: the sequence has {frames} frames"),
        };
        match self {
            Self::PerFrame(files) => {
                let folder = files
                    .first()
                    .and_then(|f| f.parent())
                    .unwrap_or(Path::new("."));
                picked
                    .par_iter()
                    .map(|&k| Mesh::read(files.get(k).ok_or_else(|| missing(folder, k))?))
                    .collect()
            }
            Self::Gltf { path, base, frames } => picked
                .iter()
                .map(|&k| {
                    let positions = frames.get(k).ok_or_else(|| missing(path, k))?;
                    Ok(base.with_positions(positions.clone()))
                })
                .collect(),
            Self::PointCache { path, base, .. } => {
                let mut file = std::fs::File::open(path).map_err(|e| io(path, e))?;
                let points = base.positions.len();
                let mut bytes = vec![0u8; points * 12];
                picked
                    .iter()
                    .map(|&k| {
                        if k >= frames {
                            return Err(missing(path, k));
                        }
                        file.seek(SeekFrom::Start(HEADER + (k * points * 12) as u64))
                            .and_then(|_| file.read_exact(&mut bytes))
                            .map_err(|e| io(path, e))?;
                        let positions = bytes
                            .chunks_exact(12)
                            .map(|p| {
                                std::array::from_fn(|a| {
                                    f32::from_le_bytes(p[4 * a..4 * a + 4].try_into().expect("4"))
                                })
                            })
                            .collect();
                        Ok(base.with_positions(positions))
                    })
                    .collect()
            }
        }
    }
}
