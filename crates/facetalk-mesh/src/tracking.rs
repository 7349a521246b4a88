//! Surface tracking between frames: evaluate only the grid cells the surface crosses now,
//! found by following it from the cells it crossed in the previous frame.
//!
//! Marching cubes reads only the corners of cells with corners of both signs (crossing cells),
//! and one surface component passes from cell to cell only through faces whose corners have
//! both signs. So starting from the previous frame's crossing cells, evaluating their corners
//! and moving on across every such face reaches every crossing cell of each component that
//! still touches one of them, with exact corner values: those components mesh exactly as in a
//! dense evaluation. A component that appears away from the previous surface is not reached;
//! a keyframe (coarse to fine, [`crate::evaluate_narrow_band`]) finds it.
//!
//! Points not evaluated only need their sign. Each connected region of them (6-neighbours) has
//! one sign unless an untracked surface runs through it, so it takes the sign of the evaluated
//! points around it; if those disagree, the surface was lost and tracking gives up.

use crate::Grid;
use crate::sampling::{BATCH, BandStats};

/// Cells (by the flat index of their lowest corner) with corners of both signs.
pub fn crossing_cells(grid: &Grid, values: &[f32]) -> Vec<usize> {
    let r = grid.resolution;
    let inside: Vec<bool> = values.iter().map(|&v| v < 0.0).collect();
    let corners = corner_offsets(r);
    let mut cells = Vec::new();
    for i in 0..r - 1 {
        for j in 0..r - 1 {
            for k in 0..r - 1 {
                let c = grid.index(i, j, k);
                let first = inside[c];
                if corners.iter().any(|&o| inside[c + o] != first) {
                    cells.push(c);
                }
            }
        }
    }
    cells
}

/// Offsets of a cell's eight corners from its lowest one; bit 0 of the position is x, 1 y, 2 z.
fn corner_offsets(r: usize) -> [usize; 8] {
    std::array::from_fn(|n| (n & 1) * r * r + (n >> 1 & 1) * r + (n >> 2 & 1))
}

/// The corners (bit positions as in [`corner_offsets`]) on each of a cell's six faces, with
/// the axis and direction of the neighbour across it.
const FACES: [([usize; 4], usize, bool); 6] = [
    ([0, 2, 4, 6], 0, false),
    ([1, 3, 5, 7], 0, true),
    ([0, 1, 4, 5], 1, false),
    ([2, 3, 6, 7], 1, true),
    ([0, 1, 2, 3], 2, false),
    ([4, 5, 6, 7], 2, true),
];

/// A frame evaluated by tracking.
pub struct Tracked {
    /// Exact at evaluated points; elsewhere only the sign is meaningful (+- one grid spacing).
    pub values: Vec<f32>,
    /// The cells the surface crosses (seeds for the next frame).
    pub crossing: Vec<usize>,
    pub stats: BandStats,
}

const OPEN: u8 = 0;
const EVALUATED: u8 = 1;
const FILLED: u8 = 2;

/// Evaluates `sdf` on the cells the surface crosses, following it from `seeds` (the previous
/// frame's crossing cells). `Ok(None)`: the surface was lost (no seed reached it, or the signs
/// around an unevaluated region disagree); evaluate the frame coarse to fine instead.
pub fn evaluate_tracked<E>(
    grid: &Grid,
    seeds: &[usize],
    sdf: &mut impl FnMut(&[[f32; 3]]) -> Result<Vec<f32>, E>,
) -> Result<Option<Tracked>, E> {
    let r = grid.resolution;
    let n = grid.len();
    let corners = corner_offsets(r);
    let point_of = |idx: usize| grid.point(idx / (r * r), idx / r % r, idx % r);
    let mut values = vec![0.0f32; n];
    let mut state = vec![OPEN; n];
    let mut evaluated = 0;
    let mut run = |points: &[usize], values: &mut [f32]| -> Result<(), E> {
        for chunk in points.chunks(BATCH) {
            let world: Vec<[f32; 3]> = chunk.iter().map(|&idx| point_of(idx)).collect();
            for (&idx, v) in chunk.iter().zip(sdf(&world)?) {
                values[idx] = v;
            }
        }
        evaluated += points.len();
        Ok(())
    };

    let mut seen = vec![false; n];
    let mut layer: Vec<usize> = Vec::with_capacity(seeds.len());
    for &c in seeds {
        let [i, j, k] = [c / (r * r), c / r % r, c % r];
        if i + 1 < r && j + 1 < r && k + 1 < r && !seen[c] {
            seen[c] = true;
            layer.push(c);
        }
    }
    let mut crossing = Vec::new();
    while !layer.is_empty() {
        let mut pending = Vec::new();
        for &c in &layer {
            for o in corners {
                if state[c + o] == OPEN {
                    state[c + o] = EVALUATED;
                    pending.push(c + o);
                }
            }
        }
        run(&pending, &mut values)?;
        let mut next = Vec::new();
        for &c in &layer {
            let inside = corners.map(|o| values[c + o] < 0.0);
            if inside.iter().all(|&s| s == inside[0]) {
                continue;
            }
            crossing.push(c);
            let lo = [c / (r * r), c / r % r, c % r];
            for (face, axis, up) in FACES {
                if face.iter().all(|&f| inside[f] == inside[face[0]]) {
                    continue;
                }
                let step = [r * r, r, 1][axis];
                let neighbour = match up {
                    true if lo[axis] + 2 < r => c + step,
                    false if lo[axis] > 0 => c - step,
                    _ => continue,
                };
                if !seen[neighbour] {
                    seen[neighbour] = true;
                    next.push(neighbour);
                }
            }
        }
        layer = next;
    }
    if crossing.is_empty() {
        return Ok(None);
    }

    // Signs of the points not evaluated, region by region.
    let h = grid.spacing().into_iter().fold(f32::INFINITY, f32::min);
    let mut region: Vec<u32> = Vec::new();
    for start in 0..n {
        if state[start] != OPEN {
            continue;
        }
        state[start] = FILLED;
        region.clear();
        region.push(start as u32);
        let (mut negative, mut positive) = (false, false);
        let mut next = 0;
        while next < region.len() {
            let p = region[next] as usize;
            next += 1;
            let [i, j, k] = [p / (r * r), p / r % r, p % r];
            let neighbours = [
                (i > 0).then(|| p - r * r),
                (i + 1 < r).then(|| p + r * r),
                (j > 0).then(|| p - r),
                (j + 1 < r).then(|| p + r),
                (k > 0).then(|| p - 1),
                (k + 1 < r).then(|| p + 1),
            ];
            for q in neighbours.into_iter().flatten() {
                match state[q] {
                    OPEN => {
                        state[q] = FILLED;
                        region.push(q as u32);
                    }
                    EVALUATED if values[q] < 0.0 => negative = true,
                    EVALUATED => positive = true,
                    _ => {}
                }
            }
        }
        // Crossing cells exist, so every region borders evaluated points.
        if negative && positive {
            return Ok(None);
        }
        let fill = if negative { -h } else { h };
        for &p in &region {
            values[p as usize] = fill;
        }
    }
    Ok(Some(Tracked {
        values,
        crossing,
        stats: BandStats {
            evaluated,
            grid_points: n,
        },
    }))
}
