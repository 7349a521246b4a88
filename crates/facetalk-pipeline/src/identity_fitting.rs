//! An identity code for a new person (`facetalk fit-identity`): scans in, the `.bin` that every
//! `--id` reads out, with a report of how well the fitted head explains each scan (mean |SDF|
//! at the scan's points, and the Chamfer distance between the scan and the fitted head's mesh).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_eval::surface::{MM_PER_UNIT, chamfer, distances_to_mesh};
use facetalk_fitting::{IdentityFitConfig, Similarity, fit_identity, read_frame};
use facetalk_mesh::{Grid, NarrowBand, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::HeadModel;
use facetalk_tensor::{HostTensor, atomic_write};
use serde::Serialize;

use crate::codes::{ExpressionSequence, write_code};
use crate::error::{Context, PipelineError, Result};
use crate::models::Head;
use crate::progress::{Progress, Stage};

/// A fit of one person's scans.
#[derive(Debug, Clone)]
pub struct IdentityFitJob {
    pub scans: Vec<PathBuf>,
    /// Moves the scans into the model's units first (docs/formats.md).
    pub transform: Option<PathBuf>,
    pub head: PathBuf,
    /// One expression code per scan, fitted jointly (scans that are not neutral).
    pub expression: bool,
    pub config: IdentityFitConfig,
    /// The grid the fitted head is meshed on for the Chamfer distance.
    pub grid: Grid,
    /// The identity code (`.bin`); the report goes beside it as `.json`, and with `expression`
    /// the per-scan codes as `.expressions.safetensors`.
    pub output: PathBuf,
    pub device: Device,
}

/// How well the fitted head explains one scan.
#[derive(Debug, Clone, Serialize)]
pub struct ScanReport {
    pub scan: String,
    pub points: usize,
    /// Mean |SDF| of the fitted head at all the scan's points.
    pub mean_abs_sdf_mm: f64,
    /// Scan -> mesh (to its triangles) and mesh -> scan (vertices to the nearest scan point)
    /// mean distances, and their mean.
    /// The first says how well the head explains the scan; the second also counts what the
    /// scan does not cover (a capture's unseen back of the head, holes).
    pub chamfer_mm: ChamferMm,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChamferMm {
    pub scan_to_head: f64,
    pub head_to_scan: f64,
    pub mean: f64,
}

/// What `fit-identity` writes beside the code.
#[derive(Debug, Clone, Serialize)]
pub struct IdentityReport {
    pub head: String,
    pub identity_dim: usize,
    pub expression: bool,
    pub iterations: usize,
    pub first_loss: f64,
    pub last_loss: f64,
    pub scans: Vec<ScanReport>,
}

/// `path` with its extension replaced by `suffix` (`id.bin` -> `id.json`).
pub fn beside(path: &Path, suffix: &str) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    path.with_file_name(format!("{stem}{suffix}"))
}

impl IdentityFitJob {
    pub fn run(&self, progress: &dyn Progress) -> Result<IdentityReport> {
        self.config.validate().map_err(PipelineError::Invalid)?;
        let transform = self
            .transform
            .as_deref()
            .map(Similarity::load)
            .transpose()?;
        let mut scans = Vec::with_capacity(self.scans.len());
        for path in &self.scans {
            let points = read_frame(path)?;
            scans.push(match &transform {
                Some(t) => points.iter().map(|&p| t.apply(p)).collect(),
                None => points,
            });
        }
        if scans.is_empty() {
            return Err(PipelineError::Invalid("no scans to fit".into()));
        }
        let head = Head::load(&self.head, &self.device)?;
        let model = head.model.valid();
        let device = self.device.clone().autodiff();
        let fit = fit_identity(
            &model,
            &scans,
            self.expression,
            &self.config,
            &device,
            |it, total, loss| {
                progress.update(Stage::Fit, it, total);
                progress.message(Stage::Fit, &format!("loss {loss:.5}"));
            },
        )
        .context(|| format!("fitting an identity to {} scan(s)", scans.len()))?;
        progress.finish(Stage::Fit);

        write_code(&self.output, &fit.identity)?;
        if self.expression {
            let d = model.info().expression_dim;
            let sequence = ExpressionSequence {
                codes: HostTensor::new(vec![fit.expressions.len(), d], fit.expressions.concat()),
                fps: crate::codes::DEFAULT_FPS,
                metadata: BTreeMap::from([
                    ("producer".to_string(), "facetalk fit-identity".to_string()),
                    (
                        "scans".to_string(),
                        serde_json::to_string(&self.scans).expect("paths serialize"),
                    ),
                ]),
            };
            sequence.write(beside(&self.output, ".expressions.safetensors"))?;
        }

        let plain = self.device.clone();
        let identity = head.model.identity(Tensor::from_data(
            TensorData::new(fit.identity.clone(), [fit.identity.len()]),
            &plain,
        ))?;
        let mut reports = Vec::with_capacity(scans.len());
        for (s, (scan, path)) in scans.iter().zip(&self.scans).enumerate() {
            let mesh = self.mesh(&head, &identity, fit.expressions.get(s), &plain)?;
            let there = distances_to_mesh(scan, &mesh.positions, &mesh.faces);
            let back = chamfer(scan, &mesh.positions, None).backward;
            let scan_to_head = there.iter().map(|&d| d as f64).sum::<f64>() / there.len() as f64;
            reports.push(ScanReport {
                scan: path.display().to_string(),
                points: scan.len(),
                mean_abs_sdf_mm: fit.mean_abs_sdf[s] * MM_PER_UNIT,
                chamfer_mm: ChamferMm {
                    scan_to_head: scan_to_head * MM_PER_UNIT,
                    head_to_scan: back * MM_PER_UNIT,
                    mean: 0.5 * (scan_to_head + back) * MM_PER_UNIT,
                },
            });
        }
        let report = IdentityReport {
            head: self.head.display().to_string(),
            identity_dim: fit.identity.len(),
            expression: self.expression,
            iterations: self.config.iterations,
            first_loss: fit.losses.first().copied().unwrap_or(f64::NAN),
            last_loss: fit.losses.last().copied().unwrap_or(f64::NAN),
            scans: reports,
        };
        let json = serde_json::to_vec_pretty(&report).expect("plain report serializes");
        let path = beside(&self.output, ".json");
        atomic_write(&path, |w| std::io::Write::write_all(w, &json))?;
        Ok(report)
    }

    /// The fitted head's mesh: canonical (neutral) or posed by `expression`.
    fn mesh(
        &self,
        head: &Head,
        identity: &facetalk_nphm::IdentityState,
        expression: Option<&Vec<f32>>,
        device: &Device,
    ) -> Result<facetalk_mesh::Mesh> {
        let model = &head.model;
        let state = expression
            .map(|e| {
                model.expression(
                    identity,
                    Tensor::from_data(TensorData::new(e.clone(), [e.len()]), device),
                )
            })
            .transpose()?;
        let width = 3 + model.info().n_hyper;
        let mut sdf = |points: &[[f32; 3]]| -> Result<Vec<f32>> {
            let n = points.len();
            let values = match &state {
                Some(state) => {
                    let xyz: Vec<f32> = points.iter().flatten().copied().collect();
                    let x = Tensor::from_data(TensorData::new(xyz, [n, 3]), device);
                    model.posed_sdf(x, identity, state)?
                }
                None => {
                    let mut q = vec![0.0f32; n * width];
                    for (row, p) in q.chunks_exact_mut(width).zip(points) {
                        row[..3].copy_from_slice(p);
                    }
                    let q = Tensor::from_data(TensorData::new(q, [n, width]), device);
                    model.canonical_sdf(q, identity)?
                }
            };
            Ok(HostTensor::from_tensor(values).data)
        };
        let (values, _) = evaluate_narrow_band(&self.grid, &NarrowBand::default(), &mut sdf)?;
        Ok(marching_cubes(&self.grid, &values)?)
    }
}
