//! A preview of a mesh sequence, by the output's extension: `.png` (one frame or a contact
//! sheet), `.gif`, `.mp4` (with the speech). The meshes come from files on disk or, in a run
//! that has just made them, from memory ([`KeptMeshes`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use facetalk_mesh::{Mesh, SequenceReader};
use rayon::prelude::*;

use crate::encode::{GifWriter, Mp4Writer};
use crate::{Camera, RenderError, View, contact_sheet, evenly_spaced, render};

/// Frames a video preview is framed on (evenly spaced, the first and the last among them).
const FRAMING_FRAMES: usize = 16;
/// Frames a video preview holds at a time.
const STREAMED_FRAMES: usize = 32;

enum VideoSink {
    Gif(GifWriter),
    Mp4(Mp4Writer),
}

impl VideoSink {
    fn push(&mut self, images: &[crate::Image]) -> Result<(), RenderError> {
        match self {
            Self::Gif(gif) => gif.push(images),
            Self::Mp4(mp4) => mp4.push(images),
        }
    }

    fn finish(self) -> Result<(), RenderError> {
        match self {
            Self::Gif(gif) => gif.finish(),
            Self::Mp4(mp4) => mp4.finish(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct PreviewOptions {
    pub view: View,
    pub width: usize,
    pub height: usize,
    /// Frame the face only (the front quarter of the head along +z).
    pub face: bool,
    /// PNG: frames on the contact sheet (1: a single frame), or these frames.
    pub frames: usize,
    pub at: Vec<usize>,
    pub columns: Option<usize>,
    /// GIF / MP4.
    pub fps: f64,
    pub audio: Option<PathBuf>,
}

impl Default for PreviewOptions {
    fn default() -> Self {
        Self {
            view: View::Front,
            width: 512,
            height: 512,
            face: false,
            frames: 1,
            at: Vec::new(),
            columns: None,
            fps: 24.0,
            audio: None,
        }
    }
}

/// Where a preview's meshes come from.
pub trait MeshSource: Sync {
    fn frames(&self) -> Result<usize, RenderError>;
    fn read(&self, picked: &[usize]) -> Result<Vec<Mesh>, RenderError>;
}

impl MeshSource for SequenceReader {
    fn frames(&self) -> Result<usize, RenderError> {
        Ok(self.len())
    }

    fn read(&self, picked: &[usize]) -> Result<Vec<Mesh>, RenderError> {
        Ok(SequenceReader::read(self, picked)?)
    }
}

/// Meshes a run kept in memory for its preview, the others read from the run's files (a resumed
/// run meshes only some frames).
pub struct KeptMeshes<'a> {
    pub kept: BTreeMap<usize, Mesh>,
    pub files: &'a SequenceReader,
}

impl MeshSource for KeptMeshes<'_> {
    fn frames(&self) -> Result<usize, RenderError> {
        Ok(self.files.len())
    }

    fn read(&self, picked: &[usize]) -> Result<Vec<Mesh>, RenderError> {
        let missing: Vec<usize> = picked
            .iter()
            .copied()
            .filter(|k| !self.kept.contains_key(k))
            .collect();
        let read: BTreeMap<usize, Mesh> = missing
            .iter()
            .copied()
            .zip(self.files.read(&missing)?)
            .collect();
        picked
            .iter()
            .map(|k| {
                self.kept
                    .get(k)
                    .or_else(|| read.get(k))
                    .cloned()
                    .ok_or_else(|| RenderError::Empty(format!("frame {k} was not read")))
            })
            .collect()
    }
}

/// The frames a `.png` preview draws out of `frames` (`None` for `.gif` / `.mp4`, which draw
/// them all): a run meshing the frames keeps these in memory.
pub fn png_frames(output: &Path, frames: usize, o: &PreviewOptions) -> Option<Vec<usize>> {
    (extension(output) == "png").then(|| picked_frames(frames, o))
}

/// The preview kind a path names: its extension, lower case.
fn extension(output: &Path) -> String {
    output
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn picked_frames(frames: usize, o: &PreviewOptions) -> Vec<usize> {
    if !o.at.is_empty() {
        o.at.clone()
    } else if o.frames <= 1 {
        vec![frames / 2]
    } else {
        evenly_spaced(frames, o.frames)
    }
}

/// The part of each mesh that framing uses: all of it, or its front (the face looks along +z).
fn framed_part(meshes: &[Mesh], face: bool) -> Vec<Mesh> {
    meshes
        .iter()
        .map(|m| {
            let (lo, hi) = m
                .positions
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), p| {
                    (l.min(p[2]), h.max(p[2]))
                });
            let cut = hi - 0.25 * (hi - lo);
            Mesh {
                positions: m
                    .positions
                    .iter()
                    .copied()
                    .filter(|p| !face || p[2] >= cut)
                    .collect(),
                ..Mesh::default()
            }
        })
        .collect()
}

/// Checks that `output` names a preview this build can write: `.png`, `.gif`, or `.mp4` with
/// ffmpeg on PATH.
pub fn check_preview_path(output: &Path) -> Result<(), RenderError> {
    let ext = extension(output);
    match ext.as_str() {
        "png" | "gif" => Ok(()),
        "mp4" if crate::ffmpeg_available() => Ok(()),
        "mp4" => Err(RenderError::FfmpegMissing),
        _ => Err(RenderError::Encode {
            path: output.into(),
            message: "the preview's extension must be .png, .gif or .mp4".into(),
        }),
    }
}

/// Writes the preview of the meshes of `files` to `output` (`.png`, `.gif` or `.mp4`); returns
/// the number of frames drawn.
pub fn preview(
    files: &impl MeshSource,
    output: &Path,
    o: &PreviewOptions,
) -> Result<usize, RenderError> {
    preview_with_progress(files, output, o, &mut |_, _| {})
}

/// [`preview`], calling `progress(frames drawn, frames in all)` as video frames are encoded.
pub fn preview_with_progress(
    files: &impl MeshSource,
    output: &Path,
    o: &PreviewOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize, RenderError> {
    check_preview_path(output)?;
    let ext = extension(output);
    let frames = files.frames()?;
    if frames == 0 {
        return Err(RenderError::Empty("no meshes".into()));
    }
    if !(o.fps.is_finite() && o.fps > 0.0) {
        return Err(RenderError::Empty(format!(
            "frame rate {} is not positive",
            o.fps
        )));
    }
    if ext != "png" {
        // Framed on evenly spaced frames (reading every frame twice would double the cost of
        // reading), then streamed: a chunk of frames read, drawn in parallel, and encoded.
        let framing = files.read(&evenly_spaced(frames, FRAMING_FRAMES.min(frames)))?;
        let camera = Camera::framing(o.view, o.width, o.height, &framed_part(&framing, o.face))?;
        drop(framing);
        let mut sink = match ext.as_str() {
            "gif" => VideoSink::Gif(GifWriter::create(output, o.width, o.height, o.fps)?),
            _ => VideoSink::Mp4(Mp4Writer::create(
                output,
                o.width,
                o.height,
                o.fps,
                o.audio.as_deref(),
                frames,
            )?),
        };
        let all: Vec<usize> = (0..frames).collect();
        for chunk in all.chunks(STREAMED_FRAMES) {
            let images: Vec<_> = files
                .read(chunk)?
                .par_iter()
                .map(|m| render(m, &camera))
                .collect();
            sink.push(&images)?;
            progress(chunk[chunk.len() - 1] + 1, frames);
        }
        sink.finish()?;
        return Ok(frames);
    }
    if let Some(k) = o.at.iter().find(|&&k| k >= frames) {
        return Err(RenderError::Empty(format!(
            "frame {k}: the sequence has {frames} frames"
        )));
    }
    let picked = picked_frames(frames, o);
    let meshes = files.read(&picked)?;
    let camera = Camera::framing(o.view, o.width, o.height, &framed_part(&meshes, o.face))?;
    let image = if meshes.len() == 1 {
        render(&meshes[0], &camera)
    } else {
        let tiles: Vec<(usize, _)> = picked
            .iter()
            .zip(&meshes)
            .map(|(&k, m)| (k, render(m, &camera)))
            .collect();
        let columns = o
            .columns
            .unwrap_or_else(|| (tiles.len() as f64).sqrt().ceil() as usize);
        contact_sheet(&tiles, columns)?
    };
    image.write_png(output)?;
    Ok(picked.len())
}
