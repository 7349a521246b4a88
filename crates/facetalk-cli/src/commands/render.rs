//! `facetalk render`: previews of a mesh sequence (a `mesh` / `animate` output folder): one
//! frame or a contact sheet (PNG), or the whole sequence (GIF, MP4 with the speech).

use std::path::PathBuf;

use anyhow::{Result, bail};
use facetalk_mesh::{SequenceFiles, sequence_files};
use facetalk_render::PreviewOptions;

use facetalk_pipeline::write_preview;

use crate::args::PreviewArgs;
use crate::bars::Bars;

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
    write_preview(&files.open()?, &args.output, &options, &Bars::default())?;
    Ok(())
}
