//! Fitting an identity code to scans of one person (`facetalk fit-identity`), NPHM's inference
//! for a new subject: the code that puts every scan point on the model's zero level set.
//!
//! ```text
//!   lambda_sdf * mean_s mean_k |SDF_s(P_s^k)|  +  lambda_reg * |z_id|^2
//!   (+ lambda_expression * mean_s |z_exp,s|^2 with per-scan expressions)
//! ```
//!
//! A neutral scan is compared with the canonical SDF (the neutral head, hyper coordinates 0, as
//! the identity was learned); with `expression` each scan gets its own expression code, fitted
//! jointly, and is compared with the posed SDF. Adam on host codes; the gradient comes from the
//! tape where the model records the code on it (the NPHMs), else from central differences of
//! the same loss (the parametric head, whose identity is a handful of named dimensions read on
//! the host).

use std::collections::BTreeMap;

use burn::prelude::*;
use facetalk_nphm::{HeadModel, IdentityState};
use facetalk_optim::Adam;
use facetalk_optim::adam::zeros_like;
use facetalk_tensor::{HostTensor, SeededRng};
use serde::{Deserialize, Serialize};

use crate::FitError;

/// Every number of an identity fit (`[identity]` of configs/fit-identity.toml).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdentityFitConfig {
    pub iterations: usize,
    /// Scan points drawn per scan and iteration.
    pub points: usize,
    pub learning_rate: f64,
    /// Used after iteration `late_after`.
    pub late_learning_rate: f64,
    pub late_after: usize,
    pub lambda_sdf: f64,
    pub lambda_reg: f64,
    pub lambda_expression: f64,
    /// Central-difference step where the code is not on the tape.
    pub difference_step: f64,
    pub seed: u64,
}

impl Default for IdentityFitConfig {
    fn default() -> Self {
        Self {
            iterations: 400,
            points: 2048,
            learning_rate: 0.01,
            late_learning_rate: 0.002,
            late_after: 250,
            lambda_sdf: 1.0,
            lambda_reg: 1e-4,
            lambda_expression: 1e-4,
            difference_step: 1e-3,
            seed: 0,
        }
    }
}

impl IdentityFitConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.iterations == 0 || self.points == 0 {
            return Err("iterations and points must be at least 1".into());
        }
        let positive = [
            ("learning_rate", self.learning_rate),
            ("late_learning_rate", self.late_learning_rate),
            ("lambda_sdf", self.lambda_sdf),
            ("difference_step", self.difference_step),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("{name} must be finite and positive, found {v}"));
        }
        if !(self.lambda_reg >= 0.0 && self.lambda_expression >= 0.0) {
            return Err("lambda_reg and lambda_expression must be non-negative".into());
        }
        Ok(())
    }
}

/// The fitted codes and how well they explain each scan.
#[derive(Debug, Clone, Serialize)]
pub struct IdentityFit {
    pub identity: Vec<f32>,
    /// One per scan with `expression`, else empty.
    pub expressions: Vec<Vec<f32>>,
    /// Mean |SDF| at all of each scan's points, at the fitted codes.
    pub mean_abs_sdf: Vec<f64>,
    /// The loss at every iteration.
    pub losses: Vec<f64>,
}

/// The SDF of each scan's `points` [P, 3] under the codes; the queries of scan s are rows
/// `rows[s]` of the output.
fn scan_sdf<M: HeadModel>(
    model: &M,
    identity: &IdentityState,
    expressions: Option<&Tensor<2>>,
    points: &[Vec<[f32; 3]>],
    device: &Device,
) -> Result<Tensor<1>, FitError> {
    let total: usize = points.iter().map(Vec::len).sum();
    match expressions {
        Some(codes) => {
            let xyz: Vec<f32> = points.iter().flatten().flatten().copied().collect();
            let frame: Vec<i64> = points
                .iter()
                .enumerate()
                .flat_map(|(s, p)| std::iter::repeat_n(s as i64, p.len()))
                .collect();
            Ok(model.posed_sdf_frames(
                Tensor::from_data(TensorData::new(xyz, [total, 3]), device),
                Tensor::from_data(TensorData::new(frame, [total]), device),
                identity,
                codes.clone(),
            )?)
        }
        None => {
            let width = 3 + model.info().n_hyper;
            let mut q = vec![0.0f32; total * width];
            for (row, p) in q.chunks_exact_mut(width).zip(points.iter().flatten()) {
                row[..3].copy_from_slice(p);
            }
            Ok(model.canonical_sdf(
                Tensor::from_data(TensorData::new(q, [total, width]), device),
                identity,
            )?)
        }
    }
}

fn upload<const D: usize>(t: &HostTensor, device: &Device) -> Tensor<D> {
    t.to_tensor(device).expect("rank matches the table")
}

/// Fits one identity (and with `expression`, one expression code per scan) to `scans`, each a
/// set of surface points in the model's units. `device` must be an autodiff device; `progress`
/// sees (iteration, iterations, loss).
pub fn fit_identity<M: HeadModel>(
    model: &M,
    scans: &[Vec<[f32; 3]>],
    expression: bool,
    config: &IdentityFitConfig,
    device: &Device,
    mut progress: impl FnMut(usize, usize, f64),
) -> Result<IdentityFit, FitError> {
    let info = model.info();
    let (n_id, n_exp) = (info.identity_dim, info.expression_dim);
    let s = scans.len();
    let mut codes = BTreeMap::from([(
        "identity".to_string(),
        HostTensor::new(vec![n_id], vec![0.0; n_id]),
    )]);
    if expression {
        codes.insert(
            "expression".into(),
            HostTensor::new(vec![s, n_exp], vec![0.0; s * n_exp]),
        );
    }
    let (mut m, mut v) = (zeros_like(&codes), zeros_like(&codes));
    let mut rng = SeededRng::new(config.seed ^ 0x6964_656e_7469_7479);
    let mut losses = Vec::with_capacity(config.iterations);
    // The loss without a tape, for central differences.
    let value =
        |codes: &BTreeMap<String, HostTensor>, sample: &[Vec<[f32; 3]>]| -> Result<f64, FitError> {
            let plain = Device::flex();
            let id = model.identity(upload(&codes["identity"], &plain))?;
            let e = codes.get("expression").map(|t| upload::<2>(t, &plain));
            let sdf = scan_sdf(model, &id, e.as_ref(), sample, &plain)?;
            let n = sample.iter().map(Vec::len).sum::<usize>() as f64;
            let sdf = HostTensor::from_tensor(sdf).data;
            Ok(
                sdf.iter().map(|x| x.abs() as f64).sum::<f64>() / n * config.lambda_sdf
                    + config.lambda_reg
                        * codes["identity"]
                            .data
                            .iter()
                            .map(|x| (x * x) as f64)
                            .sum::<f64>(),
            )
        };
    for it in 1..=config.iterations {
        let sample: Vec<Vec<[f32; 3]>> = scans
            .iter()
            .map(|scan| {
                (0..config.points)
                    .map(|_| scan[(rng.next_u64() % scan.len() as u64) as usize])
                    .collect()
            })
            .collect();
        let n = (s * config.points) as f64;
        let z = upload::<1>(&codes["identity"], device).require_grad();
        let e = codes
            .get("expression")
            .map(|t| upload::<2>(t, device).require_grad());
        let id = model.identity(z.clone())?;
        let sdf = scan_sdf(model, &id, e.as_ref(), &sample, device)?;
        let mut loss = sdf.abs().sum() * (config.lambda_sdf / n)
            + z.clone().powi_scalar(2).sum() * config.lambda_reg;
        if let Some(e) = &e {
            loss = loss + e.clone().powi_scalar(2).sum() * (config.lambda_expression / s as f64);
        }
        let current = loss.clone().into_scalar::<f32>() as f64;
        if !current.is_finite() {
            return Err(FitError::Diverged {
                iteration: it,
                value: current,
            });
        }
        losses.push(current);
        let grads = loss.backward();
        let mut gradients = BTreeMap::new();
        // The NPHMs predict their anchors from the code on the tape; the parametric head reads
        // its code on the host.
        let taped = z
            .grad(&grads)
            .filter(|_| id.anchors.is_tracked())
            .map(HostTensor::from_tensor);
        let identity_gradient = match taped {
            Some(g) => g,
            None => {
                let h = config.difference_step as f32;
                let mut g = vec![0.0f32; n_id];
                for (i, gi) in g.iter_mut().enumerate() {
                    let mut plus = codes.clone();
                    plus.get_mut("identity").expect("present").data[i] += h;
                    let mut minus = codes.clone();
                    minus.get_mut("identity").expect("present").data[i] -= h;
                    *gi = ((value(&plus, &sample)? - value(&minus, &sample)?) / (2.0 * h as f64))
                        as f32;
                }
                HostTensor::new(vec![n_id], g)
            }
        };
        gradients.insert("identity".to_string(), identity_gradient);
        if let Some(e) = &e
            && let Some(g) = e.grad(&grads)
        {
            gradients.insert("expression".to_string(), HostTensor::from_tensor(g));
        }
        let rate = if it <= config.late_after {
            config.learning_rate
        } else {
            config.late_learning_rate
        };
        Adam {
            learning_rate: rate as f32,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
        .update(it, &mut codes, &mut m, &mut v, &gradients);
        progress(it, config.iterations, current);
    }
    // How well the final codes explain every point of each scan.
    let plain = Device::flex();
    let id = model.identity(upload(&codes["identity"], &plain))?;
    let e = codes.get("expression").map(|t| upload::<2>(t, &plain));
    let sdf = HostTensor::from_tensor(scan_sdf(model, &id, e.as_ref(), scans, &plain)?).data;
    let mut mean_abs_sdf = Vec::with_capacity(s);
    let mut start = 0;
    for scan in scans {
        let part = &sdf[start..start + scan.len()];
        mean_abs_sdf.push(part.iter().map(|x| x.abs() as f64).sum::<f64>() / scan.len() as f64);
        start += scan.len();
    }
    let expressions = codes
        .get("expression")
        .map(|t| t.data.chunks_exact(n_exp).map(<[f32]>::to_vec).collect())
        .unwrap_or_default();
    Ok(IdentityFit {
        identity: codes["identity"].data.clone(),
        expressions,
        mean_abs_sdf,
        losses,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_is_the_default() {
        let text = include_str!("../../../configs/fit-identity.toml");
        let parsed: IdentityFitConfig = toml::from_str(text).expect("configs/fit-identity.toml");
        assert_eq!(parsed, IdentityFitConfig::default());
    }
}
