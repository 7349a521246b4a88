//! What a learned NPHM is trained against: the parametric head of the synthetic world, evaluated
//! exactly at any point (NPHM samples its scans; here the scanned head itself is known).
//!
//! - canonical SDF and its normal at any point of a subject's canonical space;
//! - points on the canonical surface, found by projecting random points near it along the
//!   gradient (no mesh needed);
//! - each posed point's canonical correspondence under an expression ([`parametric::backward`]),
//!   the supervision of the backward deformation.

use rayon::prelude::*;

use crate::parametric::sdf::Points;
use crate::parametric::{self, Geometry};
use facetalk_tensor::SeededRng;

/// The box all samples are drawn in (canonical units, as configs/mesh.toml's grid).
pub const SAMPLE_BOX: [[f32; 3]; 2] = [[-0.55, -0.50, -0.95], [0.55, 0.75, 0.40]];

/// The learned model's anchors as rows of the parametric head's: the eight symmetric pairs
/// first (left, +x, then right; members `2k + 1` are mirrored), then the eight on the midline.
/// Mouth corners, upper and lower lids, eyes, brows, cheeks, ears and neck pair up; lips, nose
/// tip and bridge, chin, cranium, back of the head and nape are single.
pub const ANCHOR_ROWS: [usize; 24] = [
    2, 3, 4, 6, 5, 7, 8, 9, 12, 13, 15, 16, 17, 18, 22, 23, 0, 1, 10, 11, 14, 19, 20, 21,
];
/// Symmetric pairs among [`ANCHOR_ROWS`].
pub const ANCHOR_PAIRS: usize = 8;
/// The upper and lower lip midpoints among [`ANCHOR_ROWS`].
pub const LIP_ANCHORS: [usize; 2] = [16, 17];

/// Rows of the parametric head's anchors around which the thin, moving parts sit (lips and
/// mouth corners, eyelids, ears), and the radius around them that counts as their region: a
/// uniform draw over the head puts about 1 % of its points between the lips.
const FOCUS_ROWS: [usize; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 17, 18];
const FOCUS_RADIUS: f32 = 0.07;

/// Finite-difference step of the truth's normals (0.025 mm).
const NORMAL_STEP: f32 = 1e-4;
/// Gradient steps that project a point onto the surface, and the |SDF| a projected point must
/// reach to be kept (0.01 mm).
const PROJECTION_STEPS: usize = 8;
const ON_SURFACE: f32 = 2.5e-5;
/// Start points of the projection are drawn within this distance of the surface.
const SHELL: f32 = 0.05;

/// One subject of the synthetic world, as training sees it.
#[derive(Debug, Clone)]
pub struct SubjectTruth {
    pub geometry: Geometry,
    /// [`ANCHOR_ROWS`] of the head's anchors, [n, 3] row-major.
    pub anchors: Vec<f32>,
    /// Points on the canonical surface and their outward normals.
    pub surface: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// The surface points near the lips, eyelids and ears ([`FOCUS_ROWS`]).
    pub focus: Vec<u32>,
}

pub fn canonical_sdf(g: &Geometry, p: [f32; 3]) -> f32 {
    parametric::canonical_sdf(&Points::new(p), g)
}

/// The canonical SDF's gradient at `p` (central differences).
pub fn gradient(g: &Geometry, p: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|i| {
        let (mut a, mut b) = (p, p);
        a[i] += NORMAL_STEP;
        b[i] -= NORMAL_STEP;
        (canonical_sdf(g, a) - canonical_sdf(g, b)) / (2.0 * NORMAL_STEP)
    })
}

fn normalised(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    v.map(|c| c / n)
}

/// A point uniform in [`SAMPLE_BOX`].
pub fn uniform_point(rng: &mut SeededRng) -> [f32; 3] {
    let [lo, hi] = SAMPLE_BOX;
    std::array::from_fn(|i| lo[i] + (hi[i] - lo[i]) * rng.uniform() as f32)
}

/// `p` moved onto the surface along the gradient, if it gets there.
fn project(g: &Geometry, mut p: [f32; 3]) -> Option<[f32; 3]> {
    for _ in 0..PROJECTION_STEPS {
        let d = canonical_sdf(g, p);
        if d.abs() < ON_SURFACE {
            return Some(p);
        }
        let grad = gradient(g, p);
        let norm2 = grad.iter().map(|v| v * v).sum::<f32>();
        if norm2 < 0.25 {
            return None;
        }
        for i in 0..3 {
            p[i] -= d * grad[i] / norm2;
        }
    }
    (canonical_sdf(g, p).abs() < ON_SURFACE).then_some(p)
}

impl SubjectTruth {
    /// The subject with identity parameters `identity`, with `surface_points` points on its
    /// canonical surface, drawn from `seed`.
    pub fn new(identity: &[f32], anchors: &[[f32; 3]], surface_points: usize, seed: u64) -> Self {
        let geometry = Geometry::new(identity);
        // Independent streams per block of points, so the pool is the same on any thread count.
        const BLOCK: usize = 256;
        let blocks = surface_points.div_ceil(BLOCK);
        let mut surface: Vec<[f32; 3]> = (0..blocks)
            .into_par_iter()
            .flat_map_iter(|b| {
                let mut rng = SeededRng::new(seed ^ (b as u64 + 1).wrapping_mul(0x9e37_79b9));
                let mut out = Vec::with_capacity(BLOCK);
                while out.len() < BLOCK {
                    let p = uniform_point(&mut rng);
                    if canonical_sdf(&geometry, p).abs() > SHELL {
                        continue;
                    }
                    if let Some(s) = project(&geometry, p) {
                        out.push(s);
                    }
                }
                out
            })
            .collect();
        surface.truncate(surface_points);
        let normals = surface
            .par_iter()
            .map(|&p| normalised(gradient(&geometry, p)))
            .collect();
        let focus = (0..surface.len() as u32)
            .filter(|&i| {
                let p = surface[i as usize];
                FOCUS_ROWS.iter().any(|&r| {
                    let a = anchors[r];
                    (0..3).map(|k| (p[k] - a[k]).powi(2)).sum::<f32>() < FOCUS_RADIUS.powi(2)
                })
            })
            .collect();
        Self {
            geometry,
            anchors: ANCHOR_ROWS.iter().flat_map(|&r| anchors[r]).collect(),
            surface,
            normals,
            focus,
        }
    }

    /// A surface point's index: from the lips, lids and ears with probability
    /// `focus_fraction`, else from the whole surface.
    pub fn pick(&self, rng: &mut SeededRng, focus_fraction: f64) -> usize {
        if !self.focus.is_empty() && rng.uniform() < focus_fraction {
            self.focus[(rng.next_u64() % self.focus.len() as u64) as usize] as usize
        } else {
            (rng.next_u64() % self.surface.len() as u64) as usize
        }
    }

    /// Posed positions of canonical points under the parametric expression `e`.
    pub fn posed(&self, canonical: [f32; 3], e: &[f32]) -> [f32; 3] {
        parametric::forward(&Points::new(canonical), e, &self.geometry).to_array()
    }

    /// The canonical correspondence of posed point `x` under `e`, and the posed SDF there.
    pub fn correspondence(&self, x: [f32; 3], e: &[f32]) -> ([f32; 3], f32) {
        let c = parametric::backward(&Points::new(x), e, &self.geometry).to_array();
        (c, canonical_sdf(&self.geometry, c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_anchor_rows_pair_mirror_images_and_use_every_anchor_once() {
        let mut rows = ANCHOR_ROWS.to_vec();
        rows.sort_unstable();
        assert_eq!(rows, (0..24).collect::<Vec<_>>());
        let device = burn::prelude::Device::flex();
        let head = crate::ParametricHead::new(&device);
        let id = crate::HeadModel::identity(
            &head,
            burn::prelude::Tensor::zeros([crate::parametric::IDENTITY_PARAMETERS.len()], &device),
        )
        .unwrap();
        let a = facetalk_tensor::HostTensor::from_tensor(id.anchors).data;
        for k in 0..ANCHOR_PAIRS {
            let (l, r) = (ANCHOR_ROWS[2 * k], ANCHOR_ROWS[2 * k + 1]);
            assert!(a[3 * l] > 0.01, "pair {k}: the first is left (+x)");
            assert!((a[3 * l] + a[3 * r]).abs() < 2e-3, "pair {k}: x mirrored");
            assert!(
                (a[3 * l + 1] - a[3 * r + 1]).abs() < 2e-3,
                "pair {k}: same y"
            );
            assert!(
                (a[3 * l + 2] - a[3 * r + 2]).abs() < 2e-3,
                "pair {k}: same z"
            );
        }
        for &m in &ANCHOR_ROWS[2 * ANCHOR_PAIRS..] {
            assert!(a[3 * m].abs() < 1e-3, "anchor {m} on the midline");
        }
        assert_eq!(&ANCHOR_ROWS[LIP_ANCHORS[0]..=LIP_ANCHORS[1]], &[0, 1]);
    }

    #[test]
    fn surface_points_lie_on_the_surface_inside_the_box_with_unit_normals() {
        let anchors = vec![[0.0; 3]; 24];
        let t = SubjectTruth::new(&[0.3; 10], &anchors, 600, 5);
        assert_eq!(t.surface.len(), 600);
        let [lo, hi] = SAMPLE_BOX;
        let mut inward = 0;
        for (p, n) in t.surface.iter().zip(&t.normals) {
            assert!(canonical_sdf(&t.geometry, *p).abs() < ON_SURFACE);
            assert!(
                (0..3).all(|i| p[i] > lo[i] + 0.02 && p[i] < hi[i] - 0.02),
                "{p:?}"
            );
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-4);
            // Outward: stepping along the normal leaves the head.
            let out = [p[0] + 2e-4 * n[0], p[1] + 2e-4 * n[1], p[2] + 2e-4 * n[2]];
            inward += usize::from(canonical_sdf(&t.geometry, out) <= 0.0);
        }
        assert!(inward <= 3, "{inward} of 600 normals point in");
        // Spread over the head, not piled in one spot: both sides and front and back.
        let front = t.surface.iter().filter(|p| p[2] > 0.1).count();
        let back = t.surface.iter().filter(|p| p[2] < -0.3).count();
        let left = t.surface.iter().filter(|p| p[0] > 0.1).count();
        let right = t.surface.iter().filter(|p| p[0] < -0.1).count();
        assert!(front > 30 && back > 30 && left > 60 && right > 60);
        let again = SubjectTruth::new(&[0.3; 10], &anchors, 600, 5);
        assert_eq!(again.surface, t.surface);
    }

    #[test]
    fn a_posed_surface_point_corresponds_to_its_canonical_point() {
        let t = SubjectTruth::new(&[0.0; 10], &[[0.0; 3]; 24], 64, 1);
        let e = [0.8, 0.2, 0.1, 0.0, 0.0, 0.5, 0.0, 0.3];
        for &c in &t.surface {
            let x = t.posed(c, &e);
            let (back, sdf) = t.correspondence(x, &e);
            let err = (0..3).map(|i| (back[i] - c[i]).abs()).fold(0.0, f32::max);
            assert!(err < 1e-4 && sdf.abs() < 1e-4, "{c:?} -> {x:?} -> {back:?}");
        }
    }
}
