//! `facetalk render`: previews of a mesh sequence (a `mesh` / `animate` output folder): one
//! frame or a contact sheet (PNG), or the whole sequence (GIF, MP4 with the speech).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use facetalk_mesh::{SequenceFiles, sequence_files};
use facetalk_render::{PreviewOptions, View, preview};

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

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A sequence folder (frame_*.obj / frame_*.ply, or topology.obj + animation.pc2), or one
    /// mesh file.
    pub input: PathBuf,
    /// Output: .png (a frame or a contact sheet), .gif or .mp4 (needs ffmpeg).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub preview: PreviewArgs,
    /// PNG: frames on the contact sheet, evenly spaced (1: the middle frame).
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// PNG: these frames on the contact sheet instead (comma-separated numbers).
    #[arg(long, value_delimiter = ',')]
    pub at: Vec<usize>,
    /// Contact-sheet columns (default: about square).
    #[arg(long)]
    pub columns: Option<usize>,
    /// GIF / MP4 frame rate.
    #[arg(long, default_value_t = 24.0)]
    pub fps: f64,
    /// MP4: the speech, aligned to frame 0.
    #[arg(long)]
    pub audio: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if let Some(a) = &args.audio
        && !a.is_file()
    {
        bail!("--audio {}: no such file", a.display());
    }
    let files = if args.input.is_dir() {
        sequence_files(&args.input)?
    } else {
        SequenceFiles::PerFrame(vec![args.input.clone()])
    };
    let options = PreviewOptions {
        frames: args.frames,
        at: args.at.clone(),
        columns: args.columns,
        fps: args.fps,
        audio: args.audio.clone(),
        ..args.preview.options()?
    };
    let n = preview(&files, &args.output, &options)
        .with_context(|| format!("writing {}", args.output.display()))?;
    tracing::info!(frames = n, "preview written to {}", args.output.display());
    Ok(())
}
