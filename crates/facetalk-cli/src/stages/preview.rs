//! The look of a preview (view, size, framing): `render` and `animate --preview`.

use anyhow::{Context, Result, bail};
use facetalk_render::{PreviewOptions, View};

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
