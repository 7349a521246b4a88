//! Animated previews: GIF (palette per frame, through the `gif` crate) and MP4 (H.264 + AAC
//! through `ffmpeg` on PATH, the audio aligned to frame 0). Both take frames as they come
//! ([`GifWriter`], [`Mp4Writer`]), so a long clip never holds all its frames, and are written
//! to a temporary file beside the target, renamed only when complete: a failed run leaves no
//! partial file.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use rayon::prelude::*;

use crate::{Image, RenderError};

fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial.{}", std::process::id()))
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> RenderError {
    RenderError::Encode {
        path: path.into(),
        message: e.to_string(),
    }
}

/// A looping GIF at `fps` (GIF delays are in 1/100 s, so 24 fps plays at 25).
pub fn write_gif(frames: &[Image], fps: f64, path: &Path) -> Result<(), RenderError> {
    let first = frames
        .first()
        .ok_or_else(|| RenderError::Empty("no frames for the GIF".into()))?;
    let mut gif = GifWriter::create(path, first.width, first.height, fps)?;
    gif.push(frames)?;
    gif.finish()
}

/// A GIF written frame by frame into a temporary file, renamed by [`Self::finish`]; dropped
/// unfinished, it removes the temporary file.
pub struct GifWriter {
    encoder: Option<gif::Encoder<BufWriter<File>>>,
    tmp: PathBuf,
    path: PathBuf,
    size: (u16, u16),
    delay: u16,
}

impl GifWriter {
    pub fn create(path: &Path, width: usize, height: usize, fps: f64) -> Result<Self, RenderError> {
        let size = (width as u16, height as u16);
        let tmp = temporary(path);
        let file = File::create(&tmp).map_err(|e| io_err(path, e))?;
        let mut writer = Self {
            encoder: None,
            tmp,
            path: path.into(),
            size,
            delay: (100.0 / fps).round().clamp(2.0, 65535.0) as u16,
        };
        let mut encoder = gif::Encoder::new(BufWriter::new(file), size.0, size.1, &[])
            .map_err(|e| io_err(path, e))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| io_err(path, e))?;
        writer.encoder = Some(encoder);
        Ok(writer)
    }

    /// Appends frames; their palettes are computed in parallel.
    pub fn push(&mut self, images: &[Image]) -> Result<(), RenderError> {
        let (w, h) = self.size;
        let frames: Vec<gif::Frame> = images
            .par_iter()
            .map(|img| {
                let mut frame = gif::Frame::from_rgb_speed(w, h, &img.rgb, 10);
                frame.delay = self.delay;
                frame
            })
            .collect();
        let encoder = self.encoder.as_mut().expect("open until finished");
        for frame in &frames {
            encoder
                .write_frame(frame)
                .map_err(|e| io_err(&self.path, e))?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), RenderError> {
        let encoder = self.encoder.take().expect("open until finished");
        let file = encoder
            .into_inner()
            .map_err(|e| io_err(&self.path, e))?
            .into_inner()
            .map_err(|e| io_err(&self.path, e.error()))?;
        file.sync_all().map_err(|e| io_err(&self.path, e))?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| io_err(&self.path, e))
    }
}

impl Drop for GifWriter {
    fn drop(&mut self) {
        if self.encoder.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Whether `ffmpeg` runs.
pub fn ffmpeg_available() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// An MP4 (H.264, yuv420p) at `fps` with `audio` as an AAC track starting at frame 0; the video
/// sets the length.
pub fn write_mp4(
    frames: &[Image],
    fps: f64,
    audio: Option<&Path>,
    path: &Path,
) -> Result<(), RenderError> {
    let first = frames
        .first()
        .ok_or_else(|| RenderError::Empty("no frames for the video".into()))?;
    let mut video = Mp4Writer::create(path, first.width, first.height, fps, audio, frames.len())?;
    video.push(frames)?;
    video.finish()
}

/// An MP4 piped to ffmpeg frame by frame ([`write_mp4`]'s settings), encoded into a temporary
/// file and renamed by [`Self::finish`]; dropped unfinished, it stops ffmpeg and removes the
/// temporary file.
pub struct Mp4Writer {
    child: Child,
    stdin: Option<ChildStdin>,
    tmp: PathBuf,
    path: PathBuf,
    frame_bytes: usize,
    finished: bool,
}

impl Mp4Writer {
    /// `frames`: how many frames will come (with audio, the output is cut to their length).
    pub fn create(
        path: &Path,
        width: usize,
        height: usize,
        fps: f64,
        audio: Option<&Path>,
        frames: usize,
    ) -> Result<Self, RenderError> {
        if !ffmpeg_available() {
            return Err(RenderError::FfmpegMissing);
        }
        // H.264 in yuv420p needs even sides.
        let (w, h) = (width & !1, height & !1);
        let tmp = temporary(path).with_extension("mp4");
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-hide_banner", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width}x{height}")])
            .args(["-framerate", &fps.to_string(), "-i", "-"]);
        if let Some(a) = audio {
            cmd.arg("-i").arg(a);
        }
        cmd.args(["-vf", &format!("crop={w}:{h}:0:0")]).args([
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            "-movflags",
            "+faststart",
        ]);
        if audio.is_some() {
            cmd.args([
                "-c:a", "aac", "-b:a", "128k", "-map", "0:v:0", "-map", "1:a:0",
            ]);
            cmd.args(["-t", &format!("{:.6}", frames as f64 / fps)]);
        }
        cmd.arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| io_err(path, e))?;
        let stdin = child.stdin.take();
        Ok(Self {
            child,
            stdin,
            tmp,
            path: path.into(),
            frame_bytes: width * height * 3,
            finished: false,
        })
    }

    pub fn push(&mut self, images: &[Image]) -> Result<(), RenderError> {
        let stdin = self.stdin.as_mut().expect("open until finished");
        for img in images {
            debug_assert_eq!(img.rgb.len(), self.frame_bytes);
            if stdin.write_all(&img.rgb).is_err() {
                // ffmpeg stopped: its message says why.
                return Err(self.failure());
            }
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), RenderError> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|e| io_err(&self.path, e))?;
        if !status.success() {
            return Err(self.failure());
        }
        self.finished = true;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| io_err(&self.path, e))
    }

    /// The error of a failed ffmpeg: the last line it wrote.
    fn failure(&mut self) -> RenderError {
        drop(self.stdin.take());
        let _ = self.child.wait();
        let mut message = String::new();
        if let Some(mut stderr) = self.child.stderr.take() {
            let _ = stderr.read_to_string(&mut message);
        }
        io_err(
            &self.path,
            format!(
                "ffmpeg failed: {}",
                message.lines().last().unwrap_or("no output")
            ),
        )
    }
}

impl Drop for Mp4Writer {
    fn drop(&mut self) {
        if !self.finished {
            drop(self.stdin.take());
            let _ = self.child.kill();
            let _ = self.child.wait();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
