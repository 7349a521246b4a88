//! Previews for `render` and `animate --preview`: their look (view, size, framing) and the
//! writing, with a progress bar over the frames of a video.

use std::path::Path;

use anyhow::{Context, Result, bail};
use facetalk_render::{MeshSource, PreviewOptions, View};
use indicatif::{ProgressBar, ProgressStyle};

/// Writes the preview of `source` to `path`; returns the frames drawn.
pub fn write_preview(
    source: &impl MeshSource,
    path: &Path,
    options: &PreviewOptions,
) -> Result<usize> {
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template(
            "preview [{bar:40}] {pos}/{len} frames, {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    let drawn = facetalk_render::preview_with_progress(source, path, options, &mut |done, all| {
        bar.set_length(all as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("writing the preview {}", path.display()))?;
    bar.finish_and_clear();
    tracing::info!(frames = drawn, "preview written to {}", path.display());
    Ok(drawn)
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
