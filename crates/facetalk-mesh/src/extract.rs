//! Marching cubes (the mcubes crate) with welding by grid edge and outward normals.

use std::collections::HashMap;

use crate::{Grid, Mesh, MeshError};

/// The zero level set of `values` (C order over `grid`, x slowest, negative inside) as a welded
/// mesh with outward-facing triangles and vertex normals.
pub fn marching_cubes(grid: &Grid, values: &[f32]) -> Result<Mesh, MeshError> {
    grid.validate()?;
    let r = grid.resolution;
    if values.len() != grid.len() {
        return Err(MeshError::GridSize {
            expected: grid.len(),
            res: r,
            found: values.len(),
        });
    }
    marching_cubes_box(grid.min, grid.max, [r; 3], values)
}

/// [`marching_cubes`] on a box grid of `dims` = [X, Y, Z] points (any shape; `values` in C order,
/// x slowest), grid point (0, 0, 0) at `min` and (X-1, Y-1, Z-1) at `max`.
pub fn marching_cubes_box(
    min: [f32; 3],
    max: [f32; 3],
    dims: [usize; 3],
    values: &[f32],
) -> Result<Mesh, MeshError> {
    if dims.iter().any(|&n| !(2..=1600).contains(&n)) {
        return Err(MeshError::InvalidGrid(format!(
            "{dims:?} points: need 2 to 1600 per axis"
        )));
    }
    // The box as a grid checks it: finite, max > min on every axis.
    Grid {
        min,
        max,
        resolution: 2,
    }
    .validate()?;
    let [nx, ny, nz] = dims;
    if values.len() != nx * ny * nz {
        return Err(MeshError::InvalidGrid(format!(
            "{} values for a {dims:?} grid ({} expected)",
            values.len(),
            nx * ny * nz
        )));
    }
    // mcubes indexes values[x + nx * (y + ny * z)] (x fastest; its docs say otherwise).
    let mut x_fastest = vec![0.0f32; values.len()];
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                x_fastest[i + nx * (j + ny * k)] = values[(i * ny + j) * nz + k];
            }
        }
    }
    let size = [0, 1, 2].map(|a| max[a] - min[a]);
    let steps = dims.map(|n| (n - 1) as f32);
    let mc = mcubes::MarchingCubes::new(
        (nx, ny, nz),
        (size[0], size[1], size[2]),
        (steps[0], steps[1], steps[2]),
        lin_alg::f32::Vec3::new(min[0], min[1], min[2]),
        x_fastest,
        0.0,
    )
    .map_err(|e| MeshError::MarchingCubes(e.to_string()))?;
    // OutsideOnly: one triangle per face, counter-clockwise seen from the positive side.
    let soup = mc.generate(mcubes::MeshSide::OutsideOnly);
    let positions: Vec<[f32; 3]> = soup
        .vertices
        .iter()
        .map(|v| [v.posit.x, v.posit.y, v.posit.z])
        .collect();
    let spacing = [0, 1, 2].map(|a| size[a] / steps[a]);
    let mut mesh = weld(min, spacing, &positions, &soup.indices);
    mesh.compute_normals();
    Ok(mesh)
}

fn weld(min: [f32; 3], h: [f32; 3], soup: &[[f32; 3]], indices: &[usize]) -> Mesh {
    let key = |p: &[f32; 3]| -> [i64; 4] {
        let u: [f64; 3] = [0, 1, 2].map(|a| ((p[a] - min[a]) / h[a]) as f64);
        // The axis along the edge is the one farthest from a grid plane.
        let off = u.map(|v| (v - v.round()).abs());
        let axis = (0..3)
            .max_by(|&a, &b| off[a].total_cmp(&off[b]))
            .expect("three axes");
        let mut k = [0i64; 4];
        for a in 0..3 {
            k[a] = if a == axis && off[a] > 1e-4 {
                u[a].floor() as i64
            } else {
                u[a].round() as i64
            };
        }
        // Vertices exactly on grid points (value 0 at a corner) share key axis 3.
        k[3] = if off[axis] > 1e-4 { axis as i64 } else { 3 };
        k
    };
    let mut map: HashMap<[i64; 4], u32> = HashMap::with_capacity(soup.len() / 4);
    let mut mesh = Mesh::default();
    let ids: Vec<u32> = soup
        .iter()
        .map(|p| {
            *map.entry(key(p)).or_insert_with(|| {
                mesh.positions.push(*p);
                (mesh.positions.len() - 1) as u32
            })
        })
        .collect();
    mesh.faces = indices
        .chunks_exact(3)
        .map(|t| [ids[t[0]], ids[t[1]], ids[t[2]]])
        .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
        .collect();
    mesh
}
