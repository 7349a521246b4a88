//! `facetalk render`: previews of a mesh sequence (a `mesh` / `animate` output folder): one
//! frame, or a contact sheet of evenly spaced frames with their numbers, as PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use facetalk_mesh::Mesh;
use facetalk_render::{Camera, View, contact_sheet, evenly_spaced, render};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A folder of frame_*.obj / frame_*.ply meshes, or one mesh file.
    pub input: PathBuf,
    /// Output image (.png).
    #[arg(short, long)]
    pub output: PathBuf,
    /// front, three-quarter or side.
    #[arg(long, default_value = "front")]
    pub view: String,
    /// Tile size, WIDTHxHEIGHT pixels.
    #[arg(long, default_value = "512x512")]
    pub size: String,
    /// Frames on the contact sheet, evenly spaced (1: a single frame).
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// With --frames 1: which frame (default: the middle one).
    #[arg(long)]
    pub frame: Option<usize>,
    /// Contact-sheet columns (default: about square).
    #[arg(long)]
    pub columns: Option<usize>,
}

/// The mesh files of a sequence folder, in frame order.
pub fn frame_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("frame_") && (name.ends_with(".obj") || name.ends_with(".ply"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no frame_*.obj or frame_*.ply meshes", dir.display());
    }
    Ok(files)
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("--size {s:?}: expected WIDTHxHEIGHT"))?;
    let (w, h): (usize, usize) = (w.parse()?, h.parse()?);
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        bail!("--size {s}: each side must be 16..=8192 pixels");
    }
    Ok((w, h))
}

pub fn run(args: Args) -> Result<()> {
    let view = View::parse(&args.view).with_context(|| {
        format!(
            "--view {:?}: expected front, three-quarter or side",
            args.view
        )
    })?;
    let (width, height) = parse_size(&args.size)?;
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if args.output.extension().and_then(|e| e.to_str()) != Some("png") {
        bail!("{}: only .png output is written", args.output.display());
    }
    let files = if args.input.is_dir() {
        frame_files(&args.input)?
    } else {
        vec![args.input.clone()]
    };
    let picked: Vec<usize> = if args.frames == 1 {
        let k = args.frame.unwrap_or(files.len() / 2);
        if k >= files.len() {
            bail!("--frame {k}: the sequence has {} frames", files.len());
        }
        vec![k]
    } else {
        evenly_spaced(files.len(), args.frames)
    };
    let meshes: Vec<Mesh> = picked
        .iter()
        .map(|&k| Mesh::read(&files[k]).map_err(anyhow::Error::from))
        .collect::<Result<_>>()?;
    let camera = Camera::framing(view, width, height, &meshes)?;
    let image = if meshes.len() == 1 {
        render(&meshes[0], &camera)
    } else {
        let tiles: Vec<(usize, _)> = picked
            .iter()
            .zip(&meshes)
            .map(|(&k, m)| (k, render(m, &camera)))
            .collect();
        let columns = args
            .columns
            .unwrap_or_else(|| (tiles.len() as f64).sqrt().ceil() as usize);
        contact_sheet(&tiles, columns)?
    };
    image.write_png(&args.output)?;
    tracing::info!(
        frames = picked.len(),
        "preview written to {}",
        args.output.display()
    );
    Ok(())
}
