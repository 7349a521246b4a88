//! `facetalk isosurface`: a signed-distance grid to a mesh.

use std::path::PathBuf;

use anyhow::{Context, Result};
use facetalk_mesh::{Grid, MeshError, marching_cubes_box};
use facetalk_tensor::read_npy;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Signed distances `.npy` [X, Y, Z], C order (x slowest), negative inside.
    pub grid: PathBuf,
    /// Box corner of grid point (0, 0, 0) [default: the NPHM box, -0.55,-0.5,-0.95].
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub min: Option<[f32; 3]>,
    /// Box corner of grid point (X-1, Y-1, Z-1) [default: 0.55,0.75,0.4].
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub max: Option<[f32; 3]>,
    /// Output mesh: `.obj`, or `.ply` (binary).
    #[arg(short, long)]
    pub output: PathBuf,
}

fn parse_point(s: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|c| c.trim().parse::<f32>().map_err(|e| format!("`{c}`: {e}")))
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<f32>| format!("expected x,y,z, got {} values", v.len()))
}

pub fn run(args: Args) -> Result<()> {
    let values = read_npy(&args.grid)?;
    let dims = match values.shape[..] {
        [x, y, z] if [x, y, z].iter().all(|n| (2..=1600).contains(n)) => [x, y, z],
        _ => {
            return Err(MeshError::GridShape {
                path: args.grid.clone(),
                found: values.shape.clone(),
            }
            .into());
        }
    };
    let default = Grid::default();
    let (min, max) = (
        args.min.unwrap_or(default.min),
        args.max.unwrap_or(default.max),
    );
    let mesh = marching_cubes_box(min, max, dims, &values.data)
        .with_context(|| format!("meshing {}", args.grid.display()))?;
    mesh.write(&args.output)?;
    tracing::info!(
        vertices = mesh.positions.len(),
        triangles = mesh.faces.len(),
        output = %args.output.display(),
        "wrote mesh"
    );
    Ok(())
}
