//! Evaluating an SDF on a grid: every point (the reference), or coarse-to-fine near the surface.

use serde::{Deserialize, Serialize};

use crate::Grid;

/// Points per SDF call.
pub(crate) const BATCH: usize = 65_536;

/// Evaluates `sdf` at every grid point, in batches; C order, x slowest.
pub fn evaluate_dense<E>(
    grid: &Grid,
    sdf: &mut impl FnMut(&[[f32; 3]]) -> Result<Vec<f32>, E>,
) -> Result<Vec<f32>, E> {
    let r = grid.resolution;
    let mut values = Vec::with_capacity(grid.len());
    let mut batch = Vec::with_capacity(BATCH);
    for i in 0..r {
        for j in 0..r {
            for k in 0..r {
                batch.push(grid.point(i, j, k));
                if batch.len() == BATCH {
                    values.extend(sdf(&batch)?);
                    batch.clear();
                }
            }
        }
    }
    if !batch.is_empty() {
        values.extend(sdf(&batch)?);
    }
    Ok(values)
}

/// Coarse-to-fine settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NarrowBand {
    /// Spacing of the first, coarse grid in fine cells (a power of two).
    pub coarse_stride: usize,
    /// A cell whose corners all have one sign is skipped when min |SDF| over its corners exceeds
    /// `safety` x half its diagonal. For a field with Lipschitz constant L <= safety no surface
    /// can pass through such a cell (every point of it is within half a diagonal of a corner).
    /// True SDFs have L = 1; learned ones only approximately, hence the default 2.
    pub safety: f32,
}

impl Default for NarrowBand {
    fn default() -> Self {
        Self {
            coarse_stride: 8,
            safety: 2.0,
        }
    }
}

/// What a coarse-to-fine evaluation cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BandStats {
    /// SDF queries made.
    pub evaluated: usize,
    /// Grid points (the dense evaluation's queries).
    pub grid_points: usize,
}

#[derive(Clone, Copy)]
struct Cell {
    lo: [usize; 3],
    hi: [usize; 3],
}

const UNSET: u8 = 0;
const INTERPOLATED: u8 = 1;
const EVALUATED: u8 = 2;

/// Evaluates `sdf` only where the surface can be: a coarse grid first, then each cell that may
/// contain the zero level set (sign change, or |SDF| small against its size) is split in eight
/// and its new corners evaluated, down to single grid cells. Every grid cell the surface passes
/// through therefore gets exact corner values, so marching cubes gives the dense result; the
/// remaining points are filled by trilinear interpolation of their cell's corners, which keeps
/// their (uniform) sign.
pub fn evaluate_narrow_band<E>(
    grid: &Grid,
    band: &NarrowBand,
    sdf: &mut impl FnMut(&[[f32; 3]]) -> Result<Vec<f32>, E>,
) -> Result<(Vec<f32>, BandStats), E> {
    let r = grid.resolution;
    let stride = band.coarse_stride.max(1).next_power_of_two();
    let mut values = vec![0.0f32; grid.len()];
    let mut state = vec![UNSET; grid.len()];
    let mut evaluated = 0;
    let mut run = |points: &[[usize; 3]], values: &mut [f32], state: &mut [u8]| -> Result<(), E> {
        for chunk in points.chunks(BATCH) {
            let world: Vec<[f32; 3]> = chunk.iter().map(|&[i, j, k]| grid.point(i, j, k)).collect();
            for (&[i, j, k], v) in chunk.iter().zip(sdf(&world)?) {
                let idx = grid.index(i, j, k);
                values[idx] = v;
                state[idx] = EVALUATED;
            }
        }
        evaluated += points.len();
        Ok(())
    };

    let mut coarse: Vec<usize> = (0..r).step_by(stride).collect();
    if coarse.last() != Some(&(r - 1)) {
        coarse.push(r - 1);
    }
    run(&cube(&coarse), &mut values, &mut state)?;
    let spans: Vec<(usize, usize)> = coarse.windows(2).map(|w| (w[0], w[1])).collect();
    let mut cells: Vec<Cell> = cube(&spans)
        .into_iter()
        .map(|[x, y, z]| Cell {
            lo: [x.0, y.0, z.0],
            hi: [x.1, y.1, z.1],
        })
        .collect();

    let h = grid.spacing();
    while !cells.is_empty() {
        let mut children = Vec::new();
        for cell in &cells {
            let corners = corner_values(grid, &values, cell);
            let inside = corners.iter().filter(|&&v| v < 0.0).count();
            let half_diagonal = 0.5
                * (0..3)
                    .map(|a| ((cell.hi[a] - cell.lo[a]) as f32 * h[a]).powi(2))
                    .sum::<f32>()
                    .sqrt();
            let nearest = corners.iter().fold(f32::INFINITY, |m, v| m.min(v.abs()));
            let may_contain_surface =
                (inside > 0 && inside < 8) || nearest <= band.safety * half_diagonal;
            if !may_contain_surface {
                fill_trilinear(grid, &mut values, &mut state, cell, &corners);
            } else if (0..3).any(|a| cell.hi[a] - cell.lo[a] > 1) {
                split(cell, &mut children);
            }
        }
        let mut pending: Vec<[usize; 3]> = Vec::new();
        for c in &children {
            for [i, j, k] in corners_of(c) {
                let idx = grid.index(i, j, k);
                if state[idx] != EVALUATED {
                    state[idx] = EVALUATED; // claimed; the value follows below
                    pending.push([i, j, k]);
                }
            }
        }
        run(&pending, &mut values, &mut state)?;
        cells = children;
    }
    // Every point is a corner of some final cell (evaluated) or inside a skipped one (filled).
    debug_assert!(state.iter().all(|&s| s != UNSET));
    Ok((
        values,
        BandStats {
            evaluated,
            grid_points: grid.len(),
        },
    ))
}

/// All triples of `axis` values (the same values on every axis).
fn cube<T: Copy>(axis: &[T]) -> Vec<[T; 3]> {
    let mut out = Vec::with_capacity(axis.len().pow(3));
    for &x in axis {
        for &y in axis {
            for &z in axis {
                out.push([x, y, z]);
            }
        }
    }
    out
}

fn corners_of(c: &Cell) -> [[usize; 3]; 8] {
    let mut out = [[0; 3]; 8];
    for (n, o) in out.iter_mut().enumerate() {
        *o = [0, 1, 2].map(|a| if n >> a & 1 == 1 { c.hi[a] } else { c.lo[a] });
    }
    out
}

fn corner_values(grid: &Grid, values: &[f32], c: &Cell) -> [f32; 8] {
    corners_of(c).map(|[i, j, k]| values[grid.index(i, j, k)])
}

/// Splits a cell at the midpoint of every axis longer than one grid cell.
fn split(c: &Cell, out: &mut Vec<Cell>) {
    let ranges: [Vec<(usize, usize)>; 3] = [0, 1, 2].map(|a| {
        let (lo, hi) = (c.lo[a], c.hi[a]);
        if hi - lo > 1 {
            let mid = (lo + hi) / 2;
            vec![(lo, mid), (mid, hi)]
        } else {
            vec![(lo, hi)]
        }
    });
    for &x in &ranges[0] {
        for &y in &ranges[1] {
            for &z in &ranges[2] {
                out.push(Cell {
                    lo: [x.0, y.0, z.0],
                    hi: [x.1, y.1, z.1],
                });
            }
        }
    }
}

fn fill_trilinear(grid: &Grid, values: &mut [f32], state: &mut [u8], c: &Cell, corners: &[f32; 8]) {
    let t = |a: usize, v: usize| (v - c.lo[a]) as f32 / (c.hi[a] - c.lo[a]) as f32;
    for i in c.lo[0]..=c.hi[0] {
        let tx = t(0, i);
        for j in c.lo[1]..=c.hi[1] {
            let ty = t(1, j);
            for k in c.lo[2]..=c.hi[2] {
                let idx = grid.index(i, j, k);
                if state[idx] == EVALUATED {
                    continue;
                }
                let tz = t(2, k);
                let mut v = 0.0;
                for (n, &cv) in corners.iter().enumerate() {
                    let wx = if n & 1 == 1 { tx } else { 1.0 - tx };
                    let wy = if n >> 1 & 1 == 1 { ty } else { 1.0 - ty };
                    let wz = if n >> 2 & 1 == 1 { tz } else { 1.0 - tz };
                    v += wx * wy * wz * cv;
                }
                values[idx] = v;
                state[idx] = INTERPOLATED;
            }
        }
    }
}
