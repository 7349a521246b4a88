//! Animated previews: GIF (palette per frame, through the `gif` crate) and MP4 (H.264 + AAC
//! through `ffmpeg` on PATH, the audio aligned to frame 0). Both are written to a temporary file
//! beside the target and renamed only when complete, so a failed run leaves no partial file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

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
    let (w, h) = (first.width as u16, first.height as u16);
    let delay = (100.0 / fps).round().clamp(2.0, 65535.0) as u16;
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w, h, &[]).map_err(|e| io_err(path, e))?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| io_err(path, e))?;
        for img in frames {
            let mut frame = gif::Frame::from_rgb_speed(w, h, &img.rgb, 10);
            frame.delay = delay;
            enc.write_frame(&frame).map_err(|e| io_err(path, e))?;
        }
    }
    facetalk_core::atomic_write(path, |f| f.write_all(&bytes))?;
    Ok(())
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
    if !ffmpeg_available() {
        return Err(RenderError::FfmpegMissing);
    }
    // H.264 in yuv420p needs even sides.
    let (w, h) = (first.width & !1, first.height & !1);
    let tmp = temporary(path).with_extension("mp4");
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{}x{}", first.width, first.height)])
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
        cmd.args(["-t", &format!("{:.6}", frames.len() as f64 / fps)]);
    }
    cmd.arg(&tmp).stdin(Stdio::piped()).stderr(Stdio::piped());
    let mut child = cmd.spawn().map_err(|e| io_err(path, e))?;
    let written = {
        let mut stdin = child.stdin.take().expect("piped stdin");
        frames.iter().try_for_each(|f| stdin.write_all(&f.rgb))
    };
    let out = child.wait_with_output().map_err(|e| io_err(path, e))?;
    if written.is_err() || !out.status.success() {
        let _ = std::fs::remove_file(&tmp);
        let msg = String::from_utf8_lossy(&out.stderr);
        return Err(io_err(
            path,
            format!(
                "ffmpeg failed: {}",
                msg.lines().last().unwrap_or("no output")
            ),
        ));
    }
    std::fs::rename(&tmp, path).map_err(|e| io_err(path, e))?;
    Ok(())
}
