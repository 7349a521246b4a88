//! Regular grids over a box, NPHM convention: `linspace(min, max, res)` per axis, the same
//! resolution on every axis, values in C order with x slowest and z fastest.
//!
//! Follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/utils/reconstruction.py`.

use serde::{Deserialize, Serialize};

use crate::MeshError;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Grid {
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Points per axis.
    pub resolution: usize,
}

impl Default for Grid {
    /// The NPHM inference box (NPHM units = FLAME x 4) at 256^3.
    fn default() -> Self {
        Self {
            min: [-0.55, -0.50, -0.95],
            max: [0.55, 0.75, 0.40],
            resolution: 256,
        }
    }
}

impl Grid {
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.resolution < 2 {
            return Err(MeshError::InvalidGrid(format!(
                "resolution {} < 2",
                self.resolution
            )));
        }
        if self.resolution > 1600 {
            // Flat point indices are kept in 32 bits.
            return Err(MeshError::InvalidGrid(format!(
                "resolution {} > 1600",
                self.resolution
            )));
        }
        // Also rejects NaN bounds.
        let ordered =
            |a: usize| self.max[a].partial_cmp(&self.min[a]) == Some(std::cmp::Ordering::Greater);
        if (0..3).any(|a| !ordered(a) || !self.min[a].is_finite() || !self.max[a].is_finite()) {
            return Err(MeshError::InvalidGrid(format!(
                "box {:?} .. {:?} is empty",
                self.min, self.max
            )));
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.resolution.pow(3)
    }

    pub fn is_empty(&self) -> bool {
        self.resolution == 0
    }

    /// Distance between neighbouring points along each axis: (max - min) / (res - 1).
    pub fn spacing(&self) -> [f32; 3] {
        let r = (self.resolution - 1) as f32;
        [0, 1, 2].map(|a| (self.max[a] - self.min[a]) / r)
    }

    /// Flat index of grid point (i, j, k) (x, y, z indices).
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.resolution + j) * self.resolution + k
    }

    /// Flat index of the grid point nearest `p` (clamped to the box).
    pub fn index_of(&self, p: &[f32; 3]) -> usize {
        let h = self.spacing();
        let r = self.resolution - 1;
        let [i, j, k] =
            [0, 1, 2].map(|a| (((p[a] - self.min[a]) / h[a]).round().max(0.0) as usize).min(r));
        self.index(i, j, k)
    }

    /// World position of grid point (i, j, k): v * (max - min) / (res - 1) + min.
    pub fn point(&self, i: usize, j: usize, k: usize) -> [f32; 3] {
        let h = self.spacing();
        [
            self.min[0] + i as f32 * h[0],
            self.min[1] + j as f32 * h[1],
            self.min[2] + k as f32 * h[2],
        ]
    }
}
