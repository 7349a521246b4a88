//! Sliding-window optimisation of expression codes against point clouds (paper Sec. 5, Eq. 16-18).
//!
//! The schedule follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `scripts/fitting/fitting_pointclouds.py`; FaceTalk's fitting code is not released.
//!
//! Windows of `window` frames overlap by `overlap`. Each iteration samples `points_per_frame`
//! points of every frame of the window, evaluates the posed SDF of all of them in one call, and
//! minimises with Adam, the identity fixed:
//!
//! ```text
//!   lambda_sdf * sum_i mean_k |SDF(S_i^k)|            (Eq. 17)
//! + lambda_temp * sum_i Huber(theta_{i+1} - theta_i)  (Eq. 18, summed over dimensions)
//! + lambda_reg * sum_i |theta_i|_2                    (Eq. 18)
//! + lambda_landmarks * sum_i mean_l |B(L_i^l; theta_i) - C^l|_1   (ours, after Eq. 21)
//! ```
//!
//! The last term needs detected landmarks (`crate::landmarks`): L_i^l is landmark l of frame i,
//! B the backward deformation, C^l the identity's canonical landmark.
//!
//! Window k starts from window k-1's codes on the shared frames and from its last code beyond
//! them; a shared frame's final code is the later window's (it was optimised again, with the
//! context that follows it). Pass the model through `NphmModel::valid()` on an autodiff device:
//! gradients then reach only the codes (3-4x faster than with parameter gradients).

use std::path::Path;

use burn::module::Param;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use facetalk_kernels::activation::host_values;
use facetalk_nphm::{HeadModel, IdentityState};
use facetalk_tensor::{SeededRng, atomic_write};
use serde::{Deserialize, Serialize};

use crate::{FitError, Frame, LandmarkTargets};

/// Every number of the optimisation (`configs/fitting.toml`), defaults from the paper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    pub window: usize,
    pub overlap: usize,
    pub points_per_frame: usize,
    pub iterations: usize,
    pub learning_rate: f64,
    /// Used after iteration `late_after` (1-based: iterations <= late_after use `learning_rate`).
    pub late_learning_rate: f64,
    pub late_after: usize,
    pub lambda_sdf: f64,
    pub lambda_temp: f64,
    pub lambda_reg: f64,
    /// Huber threshold of the temporal term (torch's default 1).
    pub huber_delta: f64,
    /// Weight of the landmark term, used where a sequence has landmarks (not in Eq. 16: the
    /// paper's landmarks enter at its FLAME stage, which we do not have).
    pub lambda_landmarks: f64,
    pub seed: u64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            window: 10,
            overlap: 2,
            points_per_frame: 2000,
            iterations: 100,
            learning_rate: 3e-2,
            late_learning_rate: 3e-3,
            late_after: 60,
            lambda_sdf: 10.0,
            lambda_temp: 0.1,
            lambda_reg: 0.0025,
            huber_delta: 1.0,
            lambda_landmarks: 30.0,
            seed: 0,
        }
    }
}

impl FitConfig {
    /// The paper's schedule (Sec. 5 implementation details): 5,000 points per frame, 500
    /// iterations, Adam step 1e-3, 1e-4 after iteration 300 (`configs/fitting-paper.toml`).
    pub fn paper() -> Self {
        Self {
            points_per_frame: 5000,
            iterations: 500,
            learning_rate: 1e-3,
            late_learning_rate: 1e-4,
            late_after: 300,
            ..Self::default()
        }
    }

    /// Checks every number before any work: positive counts, finite non-negative weights and
    /// steps.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("window", self.window),
            ("points_per_frame", self.points_per_frame),
            ("iterations", self.iterations),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.overlap >= self.window {
            return Err(format!(
                "overlap ({}) must be smaller than window ({})",
                self.overlap, self.window
            ));
        }
        let reals = [
            ("learning_rate", self.learning_rate),
            ("late_learning_rate", self.late_learning_rate),
            ("lambda_sdf", self.lambda_sdf),
            ("lambda_temp", self.lambda_temp),
            ("lambda_reg", self.lambda_reg),
            ("huber_delta", self.huber_delta),
            ("lambda_landmarks", self.lambda_landmarks),
        ];
        for (name, v) in reals {
            if !v.is_finite() || v < 0.0 {
                return Err(format!("{name} must be finite and >= 0, found {v}"));
            }
        }
        Ok(())
    }

    /// `[start, end)` of each window.
    pub fn windows(&self, frames: usize) -> Vec<(usize, usize)> {
        let step = self.window.saturating_sub(self.overlap).max(1);
        let mut out = Vec::new();
        let mut start = 0;
        while start < frames {
            let end = (start + self.window.max(1)).min(frames);
            out.push((start, end));
            if end == frames {
                break;
            }
            start += step;
        }
        out
    }
}

/// Progress of a fit, saved after every window so an interrupted fit resumes exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitState {
    pub config: FitConfig,
    pub frames: usize,
    pub windows_done: usize,
    /// Per frame: its code once a window has fitted it.
    pub codes: Vec<Option<Vec<f32>>>,
}

impl FitState {
    fn load(path: &Path) -> Result<Option<Self>, FitError> {
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(path).map_err(|source| FitError::Io {
            path: path.into(),
            source,
        })?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| FitError::Malformed {
                path: path.into(),
                message: format!("checkpoint: {e}"),
            })
    }

    fn save(&self, path: &Path) -> Result<(), FitError> {
        let json = serde_json::to_vec(self).expect("state serialises");
        atomic_write(path, |w| std::io::Write::write_all(w, &json))?;
        Ok(())
    }
}

#[derive(Module, Debug)]
struct WindowCodes {
    codes: Param<Tensor<2>>,
}

fn huber(x: Tensor<2>, delta: f64) -> Tensor<2> {
    let a = x.abs();
    let quadratic = a.clone().powi_scalar(2) * 0.5;
    let linear = (a.clone() - 0.5 * delta) * delta;
    quadratic.mask_where(a.greater_elem(delta), linear)
}

/// One window's landmark term: the detected points, their frames (window rows) and the
/// canonical landmarks they must map to; `columns` normalises the sum to a per-frame mean.
struct WindowLandmarks {
    points: Tensor<2>,
    frame_ids: Tensor<1, Int>,
    canonical: Tensor<2>,
    columns: usize,
}

impl WindowLandmarks {
    /// `None` when the window has no detected landmark.
    fn new(
        targets: &LandmarkTargets,
        window: std::ops::Range<usize>,
        identity: &IdentityState,
        device: &Device,
    ) -> Option<Self> {
        let (mut points, mut frame_ids, mut index) = (Vec::new(), Vec::new(), Vec::new());
        for (row, f) in window.enumerate() {
            for (p, &l) in targets.points[f].iter().zip(&targets.model_index) {
                if p.iter().all(|v| v.is_finite()) {
                    points.extend_from_slice(p);
                    frame_ids.push(row as i64);
                    index.push(l as i64);
                }
            }
        }
        let m = index.len();
        (m > 0).then(|| Self {
            points: Tensor::from_data(TensorData::new(points, [m, 3]), device),
            frame_ids: Tensor::from_data(TensorData::new(frame_ids, [m]), device),
            canonical: identity
                .anchors
                .clone()
                .select(0, Tensor::from_data(TensorData::new(index, [m]), device)),
            columns: targets.model_index.len(),
        })
    }
}

/// Fits one code per frame. `device` must be an autodiff device; the model and identity live
/// on it. `landmarks`, aligned with `frames`, adds the landmark term. With `checkpoint`,
/// completed windows are saved there and a rerun continues after them.
#[allow(clippy::too_many_arguments)]
pub fn fit_sequence<M: HeadModel>(
    model: &M,
    identity: &IdentityState,
    frames: &[Frame],
    landmarks: Option<&LandmarkTargets>,
    config: &FitConfig,
    device: &Device,
    checkpoint: Option<&Path>,
    mut progress: impl FnMut(usize, usize, usize, f64),
) -> Result<Vec<Vec<f32>>, FitError> {
    let d = model.info().expression_dim;
    let n = frames.len();
    // The identity is fixed: cut it off the tape, or the first backward pass would consume the
    // anchors' graph that every later iteration reuses.
    let identity = &IdentityState {
        code: identity.code.clone().detach(),
        anchors: identity.anchors.clone().detach(),
    };
    let windows = config.windows(n);
    // Eq. 17 on host slices where the model has that path: each iteration then tapes only
    // the small terms below.
    let host = model.host_sdf_term(identity)?;
    let mut state = match checkpoint.map(FitState::load).transpose()?.flatten() {
        Some(s) if s.frames == n && s.config == *config => s,
        Some(_) => {
            tracing::warn!("checkpoint was made for other frames or settings; starting over");
            FitState {
                config: *config,
                frames: n,
                windows_done: 0,
                codes: vec![None; n],
            }
        }
        None => FitState {
            config: *config,
            frames: n,
            windows_done: 0,
            codes: vec![None; n],
        },
    };
    for (k, &(start, end)) in windows.iter().enumerate().skip(state.windows_done) {
        let w = end - start;
        let last_known = state.codes[..start].iter().rev().flatten().next().cloned();
        let init: Vec<f32> = (start..end)
            .flat_map(|f| {
                state.codes[f]
                    .clone()
                    .or_else(|| last_known.clone())
                    .unwrap_or_else(|| vec![0.0; d])
            })
            .collect();
        let mut codes = WindowCodes {
            codes: Param::from_tensor(Tensor::from_data(TensorData::new(init, [w, d]), device)),
        };
        let mut adam = AdamConfig::new().with_epsilon(1e-8).init();
        let mut rng = SeededRng::new(config.seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let s = config.points_per_frame;
        let frame_ids: Vec<i64> = (0..w)
            .flat_map(|f| std::iter::repeat_n(f as i64, s))
            .collect();
        let host_frames: Vec<u32> = frame_ids.iter().map(|&f| f as u32).collect();
        let frame_ids = Tensor::<1, Int>::from_data(TensorData::new(frame_ids, [w * s]), device);
        let window_landmarks = landmarks
            .filter(|_| config.lambda_landmarks > 0.0)
            .and_then(|t| WindowLandmarks::new(t, start..end, identity, device));
        for it in 1..=config.iterations {
            let mut sample = Vec::with_capacity(w * s * 3);
            for frame in &frames[start..end] {
                for _ in 0..s {
                    let i = (rng.next_u64() % frame.points.len() as u64) as usize;
                    sample.extend_from_slice(&frame.points[i]);
                }
            }
            let theta = codes.codes.val();
            let l_reg = (theta.clone().powi_scalar(2).sum_dim(1) + 1e-12)
                .sqrt()
                .sum();
            let mut loss = l_reg * config.lambda_reg;
            // The SDF term: its value, and (host path) a term whose gradient is its gradient.
            let mut host_sdf = None;
            if let Some(h) = &host {
                let scale = (config.lambda_sdf / s as f64) as f32;
                let slope = |v: f32| {
                    if v > 0.0 {
                        scale
                    } else if v < 0.0 {
                        -scale
                    } else {
                        0.0
                    }
                };
                let theta_host = host_values(theta.clone());
                let out = h.evaluate(&sample, &host_frames, &theta_host, Some(&slope));
                let value = out.sdf.iter().map(|v| v.abs() as f64).sum::<f64>() * scale as f64;
                let gradient = Tensor::<2>::from_data(TensorData::new(out.codes, [w, d]), device);
                host_sdf = Some((value, (theta.clone() * gradient).sum()));
            } else {
                let points = Tensor::<2>::from_data(TensorData::new(sample, [w * s, 3]), device);
                let sdf =
                    model.posed_sdf_frames(points, frame_ids.clone(), identity, theta.clone())?;
                loss = loss + sdf.abs().sum() * (config.lambda_sdf / s as f64);
            }
            if w > 1 && config.lambda_temp > 0.0 {
                let diff =
                    theta.clone().slice([1..w, 0..d]) - theta.clone().slice([0..w - 1, 0..d]);
                loss = loss + huber(diff, config.huber_delta).sum() * config.lambda_temp;
            }
            if let Some(lm) = &window_landmarks {
                let canonical = model
                    .canonical_points_frames(
                        lm.points.clone(),
                        lm.frame_ids.clone(),
                        identity,
                        theta.clone(),
                    )?
                    .ok_or(FitError::NoLandmarkMap)?;
                let l_lmk = (canonical - lm.canonical.clone()).abs().sum() / lm.columns as f64;
                loss = loss + l_lmk * config.lambda_landmarks;
            }
            let mut value = loss.clone().into_scalar::<f32>() as f64;
            if let Some((sdf_value, surrogate)) = host_sdf {
                value += sdf_value;
                loss = loss + surrogate;
            }
            let lr = if it <= config.late_after {
                config.learning_rate
            } else {
                config.late_learning_rate
            };
            let grads = GradientsParams::from_grads(loss.backward(), &codes);
            codes = adam.step(lr, codes, grads);
            progress(k, windows.len(), it, value);
        }
        let fitted: Vec<f32> = codes
            .codes
            .val()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32");
        for (f, code) in (start..end).zip(fitted.chunks_exact(d)) {
            state.codes[f] = Some(code.to_vec());
        }
        state.windows_done = k + 1;
        if let Some(path) = checkpoint {
            state.save(path)?;
        }
    }
    Ok(state
        .codes
        .into_iter()
        .map(|c| c.expect("every frame is in a window"))
        .collect())
}
