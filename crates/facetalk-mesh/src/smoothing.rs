//! Facial smoothing of the paper (Eq. 11-15): a Gaussian weight around a control centre C on
//! the face, min-max normalised over the grid, that scales the expression deformation so that
//! the neck and the back of the head do not wiggle.

use serde::{Deserialize, Serialize};

use crate::Grid;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FacialSmoothing {
    /// Control centre C (canonical NPHM units).
    pub center: [f32; 3],
    /// Per-axis standard deviations Sigma.
    pub sigma: [f32; 3],
}

impl FacialSmoothing {
    /// Unnormalised weight exp(-d^2 / 2), d^2 = sum_a ((p_a - c_a) / sigma_a)^2 (Eq. 11-12; the
    /// constant 1 / (2 pi sigma_x sigma_y sigma_z) cancels in the normalisation).
    fn raw(&self, p: [f32; 3]) -> f64 {
        let d2: f64 = (0..3)
            .map(|a| ((p[a] - self.center[a]) as f64 / self.sigma[a] as f64).powi(2))
            .sum();
        (-d2 / 2.0).exp()
    }

    /// The min and max of the raw weight over all grid points, found analytically (the grid
    /// point nearest C, the farthest box corner) so the weights do not depend on which points
    /// are evaluated (Eq. 13-14).
    fn range(&self, grid: &Grid) -> (f64, f64) {
        let h = grid.spacing();
        let r = grid.resolution;
        let idx = |a: usize| {
            (((self.center[a] - grid.min[a]) / h[a]).round().max(0.0) as usize).min(r - 1)
        };
        let nearest = grid.point(idx(0), idx(1), idx(2));
        let far: [f32; 3] = [0, 1, 2].map(|a| {
            let (lo, hi) = (grid.min[a], grid.max[a]);
            // Distances are scaled per axis, so the farthest corner is chosen per axis.
            if (self.center[a] - lo).abs() > (hi - self.center[a]).abs() {
                lo
            } else {
                hi
            }
        });
        (self.raw(far), self.raw(nearest))
    }

    /// Normalised weights in [0, 1] at `points` (Eq. 15): 1 at the grid point nearest C, 0 at the
    /// farthest grid corner.
    pub fn weights(&self, grid: &Grid, points: &[[f32; 3]]) -> Vec<f32> {
        let (lo, hi) = self.range(grid);
        let span = (hi - lo).max(f64::MIN_POSITIVE);
        points
            .iter()
            .map(|&p| ((self.raw(p) - lo) / span).clamp(0.0, 1.0) as f32)
            .collect()
    }

    /// The weights at `points` and their gradients w.r.t. the points (zero where the weight is
    /// clamped): correspondence tracking inverts x + w(x) d(x), whose Jacobian has a
    /// d (grad w)^T term.
    pub fn weights_with_gradient(&self, grid: &Grid, points: &[[f32; 3]]) -> Vec<(f32, [f32; 3])> {
        let (lo, hi) = self.range(grid);
        let span = (hi - lo).max(f64::MIN_POSITIVE);
        points
            .iter()
            .map(|&p| {
                let raw = self.raw(p);
                let w = (raw - lo) / span;
                if !(0.0..=1.0).contains(&w) {
                    return (w.clamp(0.0, 1.0) as f32, [0.0; 3]);
                }
                // d raw / dp_a = -raw (p_a - c_a) / sigma_a^2.
                let g = [0, 1, 2].map(|a| {
                    let s = self.sigma[a] as f64;
                    (-raw * (p[a] - self.center[a]) as f64 / (s * s) / span) as f32
                });
                (w as f32, g)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. 13-14 by brute force: the min and max of the raw weight over every grid point,
    /// against the analytic nearest point / farthest corner, for centres inside, on the edge
    /// of and outside the box.
    #[test]
    fn normalisation_equals_a_brute_force_min_max_over_the_grid() {
        let grid = Grid {
            min: [-0.5, -0.4, -0.9],
            max: [0.6, 0.8, 0.3],
            resolution: 11,
        };
        let mut points = Vec::new();
        for i in 0..11 {
            for j in 0..11 {
                for k in 0..11 {
                    points.push(grid.point(i, j, k));
                }
            }
        }
        for (center, sigma) in [
            ([0.0, -0.1, 0.2], [0.2, 0.15, 0.3]),
            ([0.6, 0.8, 0.3], [0.5, 0.1, 0.1]),
            ([0.03, -0.37, 0.11], [0.05, 0.4, 0.2]),
            ([1.5, 0.0, -2.0], [0.3, 0.3, 0.3]),
        ] {
            let s = FacialSmoothing { center, sigma };
            let raw: Vec<f64> = points.iter().map(|&p| s.raw(p)).collect();
            let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w = s.weights(&grid, &points);
            for (r, w) in raw.iter().zip(&w) {
                let want = ((r - lo) / (hi - lo)) as f32;
                assert!((w - want).abs() < 1e-6, "centre {center:?}: {w} vs {want}");
            }
            let max = w.iter().copied().fold(0.0f32, f32::max);
            let min = w.iter().copied().fold(1.0f32, f32::min);
            assert_eq!((min, max), (0.0, 1.0), "centre {center:?}");
        }
    }

    #[test]
    fn weight_gradients_match_central_differences() {
        let grid = Grid::default();
        let s = FacialSmoothing {
            center: [0.0, -0.06, 0.16],
            sigma: [0.31, 0.46, 0.18],
        };
        let points = [
            [0.1, -0.2, 0.3],
            [-0.2, 0.1, 0.05],
            [0.0, -0.06, 0.16],
            [0.3, 0.4, -0.5],
        ];
        let h = 1e-3f32;
        for (p, (w, g)) in points.iter().zip(s.weights_with_gradient(&grid, &points)) {
            assert_eq!(w, s.weights(&grid, &[*p])[0]);
            for a in 0..3 {
                let (mut plus, mut minus) = (*p, *p);
                plus[a] += h;
                minus[a] -= h;
                let numeric =
                    (s.weights(&grid, &[plus])[0] - s.weights(&grid, &[minus])[0]) / (2.0 * h);
                assert!(
                    (numeric - g[a]).abs() < 2e-3,
                    "{p:?} axis {a}: {numeric} vs {}",
                    g[a]
                );
            }
        }
    }
}
