//! NeRSemble-style captures of the parametric head: per frame, points sampled on the posed
//! surface as a multi-view-stereo scan gives them (area-uniform over the surface the frontal
//! cameras see, the back of the head missing), with normal noise and a few outliers.

use burn::prelude::*;
use facetalk_mesh::{Grid, Mesh, NarrowBand, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::{HeadModel, IdentityState, NphmError, ParametricHead};
use facetalk_tensor::{HostTensor, SeededRng};
use serde::{Deserialize, Serialize};

use crate::error::Result;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CaptureConfig {
    /// Points per frame, outliers included.
    pub points: usize,
    /// Standard deviation of the noise along the normal (mm).
    pub noise_mm: f32,
    /// Fraction of points replaced by outliers near the head.
    pub outliers: f32,
    /// Faces whose normal's z (towards the cameras) is below this are not seen.
    pub min_facing: f32,
    /// Grid resolution of the canonical mesh the points are sampled on.
    pub resolution: usize,
    /// Standard deviation of each coordinate of the detected landmarks (mm).
    pub landmark_noise_mm: f32,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            points: 6000,
            noise_mm: 0.5,
            outliers: 0.003,
            min_facing: -0.25,
            resolution: 128,
            landmark_noise_mm: 0.3,
        }
    }
}

fn tensor(points: &[[f32; 3]], device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [points.len(), 3]), device)
}

/// The canonical mesh of an identity in the NPHM box at `resolution`.
pub fn canonical_mesh(
    head: &ParametricHead,
    identity: &IdentityState,
    resolution: usize,
    device: &Device,
) -> Result<Mesh> {
    let grid = Grid {
        resolution,
        ..Grid::default()
    };
    let mut sdf = |p: &[[f32; 3]]| -> Result<Vec<f32>, NphmError> {
        Ok(HostTensor::from_tensor(head.canonical_sdf(tensor(p, device), identity)?).data)
    };
    let (values, _) = evaluate_narrow_band(&grid, &NarrowBand::default(), &mut sdf)?;
    Ok(marching_cubes(&grid, &values)?)
}

/// The posed mesh of `code` (the canonical mesh's vertices moved forward, unsmoothed).
pub fn posed_mesh(
    head: &ParametricHead,
    identity: &IdentityState,
    canonical: &Mesh,
    code: &[f32],
    device: &Device,
) -> Result<Mesh> {
    let ex = head.expression(
        identity,
        Tensor::from_data(TensorData::new(code.to_vec(), [code.len()]), device),
    )?;
    let x = tensor(&canonical.positions, device);
    let moved = HostTensor::from_tensor(x.clone() + head.deform(x, &ex)?.offsets).data;
    let mut mesh = Mesh {
        positions: moved.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        normals: Vec::new(),
        faces: canonical.faces.clone(),
    };
    mesh.compute_normals();
    Ok(mesh)
}

/// Points and normals sampled on `mesh` as a scan sees it.
pub fn scan(mesh: &Mesh, config: &CaptureConfig, seed: u64) -> Vec<[f32; 6]> {
    let mut rng = SeededRng::new(seed);
    // Visible faces and their cumulative area.
    let mut faces = Vec::new();
    let mut cumulative = Vec::new();
    let mut total = 0.0f64;
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| mesh.positions[i as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len <= 0.0 || n[2] / len < config.min_facing {
            continue;
        }
        total += 0.5 * len as f64;
        faces.push((a, u, v, [n[0] / len, n[1] / len, n[2] / len]));
        cumulative.push(total);
    }
    if faces.is_empty() {
        return Vec::new();
    }
    let noise = config.noise_mm * facetalk_nphm::parametric::MM;
    let outliers = (config.points as f32 * config.outliers).round() as usize;
    let mut out = Vec::with_capacity(config.points);
    for _ in 0..config.points.saturating_sub(outliers) {
        let r = rng.uniform() * total;
        let k = cumulative.partition_point(|&c| c < r).min(faces.len() - 1);
        let (a, u, v, n) = faces[k];
        let (mut s, mut t) = (rng.uniform() as f32, rng.uniform() as f32);
        if s + t > 1.0 {
            (s, t) = (1.0 - s, 1.0 - t);
        }
        let e = rng.normal() as f32 * noise;
        let p = [0, 1, 2].map(|i| a[i] + s * u[i] + t * v[i] + e * n[i]);
        out.push([p[0], p[1], p[2], n[0], n[1], n[2]]);
    }
    for _ in 0..outliers {
        // Stray points in front of the face, as stereo mismatches leave them.
        let p = [
            (rng.uniform() as f32 - 0.5) * 0.6,
            (rng.uniform() as f32 - 0.5) * 0.8,
            0.1 + rng.uniform() as f32 * 0.3,
        ];
        out.push([p[0], p[1], p[2], 0.0, 0.0, 1.0]);
    }
    out
}

/// The head's landmarks ([`facetalk_nphm::parametric::LANDMARKS`]) posed by `code`, as a
/// detector triangulates them: the true points with Gaussian noise on each coordinate.
pub fn detect_landmarks(
    head: &ParametricHead,
    identity: &IdentityState,
    code: &[f32],
    config: &CaptureConfig,
    seed: u64,
    device: &Device,
) -> Vec<[f32; 3]> {
    let mut rng = SeededRng::new(seed);
    let noise = config.landmark_noise_mm * facetalk_nphm::parametric::MM;
    let code = Tensor::from_data(TensorData::new(code.to_vec(), [code.len()]), device);
    head.landmarks(identity, code)
        .into_iter()
        .map(|p| p.map(|v| v + rng.normal() as f32 * noise))
        .collect()
}

/// Binary little-endian PLY with normals and no faces (what `facetalk fit` reads).
pub fn write_ply(path: &std::path::Path, points: &[[f32; 6]]) -> Result<()> {
    let cloud = Mesh {
        positions: points.iter().map(|p| [p[0], p[1], p[2]]).collect(),
        normals: points.iter().map(|p| [p[3], p[4], p[5]]).collect(),
        faces: Vec::new(),
    };
    cloud.write_ply(path)?;
    Ok(())
}
