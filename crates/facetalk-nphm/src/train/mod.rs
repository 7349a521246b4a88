//! Training a backward NPHM on the synthetic world (`facetalk train-nphm`), as NPHM and DPHM
//! are trained on their scans: two auto-decoded stages, each with its latent codes optimised
//! beside the network.
//!
//! 1. **Identity** (NPHM Sec. 3.1): a code per subject, the anchor MLP and the kNN ensemble on
//!    the canonical (neutral) head. Terms: |F| on the surface, F against the true SDF near the
//!    surface and in the box (clamped at `sdf_clamp`, which also fixes the sign off the
//!    surface), the normal's cosine and the eikonal term at surface points (gradient by forward
//!    differences: Burn's tape has no second derivative), the anchors against the head's, and
//!    ||z_id||^2.
//! 2. **Expression** (NPHM Sec. 3.2, DPHM's backward direction): a code per frame and the
//!    deformation network, identity frozen. A posed point x of frame t maps to x + E(x) whose
//!    true correspondence is known exactly (the parametric head's backward warp), plus the posed
//!    SDF F([x + E(x), hyper]) against the true one, ||hyper||^2 and ||z_exp||^2.
//!
//! The training state (weights, code tables, Adam moments) is host tensors by path, so a
//! checkpoint resumes exactly; every step's samples are drawn from the seed and the step.

pub mod truth;

use std::collections::BTreeMap;
use std::path::Path;

use burn::prelude::*;
use facetalk_optim::adam::zeros_like;
use facetalk_optim::{Adam, assign_params, named_grads, named_params};
use facetalk_tensor::{HostTensor, SeededRng, TensorError, TensorFile, write_safetensors};
use serde::{Deserialize, Serialize};

use crate::config::Architecture;
use crate::error::{NphmError, Result};
use crate::head::Variant;
use crate::model::{BackwardNphm, NphmModel};
use truth::{ANCHOR_PAIRS, ANCHOR_ROWS, SubjectTruth, uniform_point};

/// The learned model's sizes (`[model]` of configs/nphm-train.toml): DPHM's backward NPHM
/// scaled for a CPU. Anchors are the parametric head's 24 ([`truth::ANCHOR_ROWS`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NphmSizes {
    pub lat_glob: usize,
    pub lat_loc: usize,
    pub pos_mlp_dim: usize,
    pub id_hidden: usize,
    /// Linear layers per ensemble member.
    pub id_layers: usize,
    /// The learned expression space's dimension.
    pub expression_dim: usize,
    pub compressed_dim: usize,
    pub ex_hidden: usize,
    /// Linear layers of the deformation MLP (odd: the skip sits at the middle one).
    pub ex_layers: usize,
    pub n_hyper: usize,
    pub neighbours: usize,
    pub blend_std: f64,
}

impl Default for NphmSizes {
    fn default() -> Self {
        Self {
            lat_glob: 32,
            lat_loc: 16,
            pos_mlp_dim: 64,
            id_hidden: 64,
            id_layers: 4,
            expression_dim: 32,
            compressed_dim: 16,
            ex_hidden: 128,
            ex_layers: 5,
            n_hyper: 2,
            neighbours: 8,
            blend_std: 4.0,
        }
    }
}

impl NphmSizes {
    pub fn architecture(&self) -> Architecture {
        Architecture {
            variant: Variant::Backward,
            n_anchors: ANCHOR_ROWS.len(),
            n_symm: ANCHOR_PAIRS,
            lat_glob: self.lat_glob,
            lat_loc: self.lat_loc,
            pos_mlp_dim: self.pos_mlp_dim,
            id_hidden: self.id_hidden,
            id_layers: self.id_layers,
            expression_dim: self.expression_dim,
            compressed_dim: self.compressed_dim,
            ex_hidden: self.ex_hidden,
            ex_layers: self.ex_layers,
            ex_legacy_skip: false,
            n_hyper: self.n_hyper,
            neighbours: self.neighbours,
            blend_std: self.blend_std,
        }
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        at_least_one(&[
            ("lat_glob", self.lat_glob),
            ("lat_loc", self.lat_loc),
            ("pos_mlp_dim", self.pos_mlp_dim),
            ("id_hidden", self.id_hidden),
            ("expression_dim", self.expression_dim),
            ("compressed_dim", self.compressed_dim),
            ("ex_hidden", self.ex_hidden),
        ])?;
        if self.id_layers < 2 || self.ex_layers < 3 || self.ex_layers.is_multiple_of(2) {
            return Err(format!(
                "id_layers must be at least 2 and ex_layers odd and at least 3, found {} and {}",
                self.id_layers, self.ex_layers
            ));
        }
        if !(1..=ANCHOR_ROWS.len()).contains(&self.neighbours) {
            return Err(format!(
                "neighbours must be 1..={}, found {}",
                ANCHOR_ROWS.len(),
                self.neighbours
            ));
        }
        if !(self.blend_std.is_finite() && self.blend_std > 0.0) {
            return Err(format!(
                "blend_std must be positive, found {}",
                self.blend_std
            ));
        }
        Ok(())
    }
}

/// The first of `counts` that is 0, named.
fn at_least_one(counts: &[(&str, usize)]) -> std::result::Result<(), String> {
    match counts.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(format!("{name} must be at least 1")),
        None => Ok(()),
    }
}

/// Weights of the loss terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossWeights {
    /// Identity stage: |F| at surface points.
    pub surface: f64,
    /// |clamp F - clamp SDF| near the surface and in the box.
    pub sdf: f64,
    /// 1 - cos(grad F, n) at surface points.
    pub normal: f64,
    /// (|grad F| - 1)^2 at surface points.
    pub eikonal: f64,
    /// Mean squared anchor error.
    pub anchors: f64,
    /// ||z_id||^2.
    pub identity_code: f64,
    /// Expression stage: |x + E(x) - c| (L1 over the axes) against the true correspondence.
    pub correspondence: f64,
    /// |clamp F_posed - clamp SDF_posed|.
    pub posed_sdf: f64,
    /// Mean squared hyper coordinate.
    pub hyper: f64,
    /// ||z_exp||^2.
    pub expression_code: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            surface: 3.0,
            sdf: 1.0,
            normal: 0.1,
            eikonal: 0.3,
            anchors: 10.0,
            identity_code: 1e-4,
            correspondence: 2.0,
            posed_sdf: 1.0,
            hyper: 0.01,
            expression_code: 1e-4,
        }
    }
}

/// Every number of a run (`[training]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NphmTrainingConfig {
    /// Steps of the identity stage, then of the expression stage.
    pub identity_steps: usize,
    pub expression_steps: usize,
    /// Identity stage: subjects per step, and per subject surface, near and box points.
    pub subjects_per_step: usize,
    pub surface_points: usize,
    pub near_points: usize,
    pub space_points: usize,
    /// Expression stage: frames per step, and per frame points near the posed surface and in
    /// the box.
    pub frames_per_step: usize,
    pub posed_points: usize,
    pub posed_space_points: usize,
    /// Standard deviations of the offsets of near points from the surface (half each).
    pub near_sigma: [f64; 2],
    /// SDF values are compared clamped to +-this (DeepSDF's delta).
    pub sdf_clamp: f64,
    /// Forward-difference step of the network's gradient.
    pub gradient_step: f64,
    /// Surface points drawn per subject once, from which every step picks.
    pub surface_pool: usize,
    /// Of the surface and near points (and posed points), the share drawn around the lips,
    /// eyelids and ears ([`truth::SubjectTruth::pick`]), whose thin shapes a uniform draw
    /// barely reaches.
    pub focus_fraction: f64,
    /// Adam's step for the networks and for the codes, each stage after a linear warm-up of
    /// `warmup_steps`, decayed by a half cosine to 10 %.
    pub learning_rate: f64,
    pub code_learning_rate: f64,
    pub warmup_steps: usize,
    /// Initial codes: N(0, code_init_std^2).
    pub code_init_std: f64,
    pub checkpoint_every: usize,
    pub seed: u64,
    pub weights: LossWeights,
}

impl Default for NphmTrainingConfig {
    fn default() -> Self {
        Self {
            identity_steps: 4000,
            expression_steps: 4000,
            subjects_per_step: 4,
            surface_points: 384,
            near_points: 384,
            space_points: 128,
            frames_per_step: 32,
            posed_points: 192,
            posed_space_points: 32,
            near_sigma: [0.002, 0.02],
            sdf_clamp: 0.1,
            gradient_step: 1e-3,
            surface_pool: 20_000,
            focus_fraction: 0.5,
            learning_rate: 2e-3,
            code_learning_rate: 5e-3,
            warmup_steps: 50,
            code_init_std: 0.01,
            checkpoint_every: 100,
            seed: 0,
            weights: LossWeights::default(),
        }
    }
}

impl NphmTrainingConfig {
    pub fn validate(&self) -> std::result::Result<(), String> {
        at_least_one(&[
            ("subjects_per_step", self.subjects_per_step),
            ("surface_points", self.surface_points),
            ("near_points", self.near_points),
            ("frames_per_step", self.frames_per_step),
            ("posed_points", self.posed_points),
            ("surface_pool", self.surface_pool),
            ("checkpoint_every", self.checkpoint_every),
        ])?;
        if self.identity_steps + self.expression_steps == 0 {
            return Err("identity_steps + expression_steps must be at least 1".into());
        }
        let positive = [
            ("sdf_clamp", self.sdf_clamp),
            ("gradient_step", self.gradient_step),
            ("learning_rate", self.learning_rate),
            ("code_learning_rate", self.code_learning_rate),
            ("near_sigma[0]", self.near_sigma[0]),
            ("near_sigma[1]", self.near_sigma[1]),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("{name} must be finite and positive, found {v}"));
        }
        if !(0.0..=1.0).contains(&self.focus_fraction) {
            return Err(format!(
                "focus_fraction must be in [0, 1], found {}",
                self.focus_fraction
            ));
        }
        if !(self.code_init_std.is_finite() && self.code_init_std >= 0.0) {
            return Err(format!(
                "code_init_std must be non-negative, found {}",
                self.code_init_std
            ));
        }
        Ok(())
    }

    pub fn steps(&self) -> usize {
        self.identity_steps + self.expression_steps
    }

    /// The stage of 0-based step `step`, and the step's 1-based index within it.
    pub fn stage_at(&self, step: usize) -> (Stage, usize) {
        if step < self.identity_steps {
            (Stage::Identity, step + 1)
        } else {
            (Stage::Expression, step - self.identity_steps + 1)
        }
    }

    /// The rates (networks, codes) at 1-based step `local` of `stage`.
    pub fn learning_rates(&self, stage: Stage, local: usize) -> (f64, f64) {
        let length = match stage {
            Stage::Identity => self.identity_steps,
            Stage::Expression => self.expression_steps,
        };
        let factor = if local <= self.warmup_steps {
            local as f64 / self.warmup_steps.max(1) as f64
        } else {
            let span = length.saturating_sub(self.warmup_steps).max(1) as f64;
            let progress = ((local - self.warmup_steps) as f64 / span).min(1.0);
            0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
        };
        (
            self.learning_rate * factor,
            self.code_learning_rate * factor,
        )
    }
}

/// The file configs/nphm-train.toml.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NphmRunConfig {
    pub model: NphmSizes,
    pub training: NphmTrainingConfig,
}

/// The two stages of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Identity,
    Expression,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Identity => "identity",
            Self::Expression => "expression",
        }
    }

    /// The parameter paths the stage trains.
    fn trains(self, path: &str) -> bool {
        match self {
            Self::Identity => path.starts_with("anchor_mlp.") || path.starts_with("identity_net."),
            Self::Expression => path.starts_with("expression_net."),
        }
    }

    /// The code table the stage trains.
    fn codes(self) -> &'static str {
        self.name()
    }
}

/// A subject of the training data: its parametric identity and every frame's parametric
/// expression (all its sequences, in order).
#[derive(Debug, Clone)]
pub struct TrainingSubject {
    pub identity: Vec<f32>,
    pub expressions: Vec<Vec<f32>>,
}

/// Loss and its terms (unweighted) of one step.
#[derive(Debug, Clone)]
pub struct StepReport {
    pub stage: Stage,
    pub loss: f64,
    pub terms: Vec<(&'static str, f64)>,
}

/// A run in progress.
pub struct NphmTrainer {
    pub sizes: NphmSizes,
    pub config: NphmTrainingConfig,
    /// Steps done, both stages together.
    pub step: usize,
    device: Device,
    model: BackwardNphm,
    weights: BTreeMap<String, HostTensor>,
    adam_m: BTreeMap<String, HostTensor>,
    adam_v: BTreeMap<String, HostTensor>,
    /// `identity` [subjects, identity_dim] and `expression` [frames, expression_dim].
    codes: BTreeMap<String, HostTensor>,
    codes_m: BTreeMap<String, HostTensor>,
    codes_v: BTreeMap<String, HostTensor>,
    subjects: Vec<SubjectTruth>,
    /// (subject, parametric expression) of every frame, the rows of the expression codes.
    frames: Vec<(usize, Vec<f32>)>,
}

/// The rows `rows` of a host table as a tensor recording gradients.
fn tracked_rows(table: &HostTensor, rows: &[usize], device: &Device) -> Tensor<2> {
    let width = table.shape[1];
    let data: Vec<f32> = rows
        .iter()
        .flat_map(|&r| table.data[r * width..(r + 1) * width].iter().copied())
        .collect();
    Tensor::<2>::from_data(TensorData::new(data, [rows.len(), width]), device).require_grad()
}

/// The gradient of `rows` of a table of `shape`, from the gradient of those rows [R, width].
fn scatter_rows(shape: &[usize], rows: &[usize], grad: &HostTensor) -> HostTensor {
    let width = shape[1];
    let mut out = vec![0.0; shape[0] * width];
    for (i, &r) in rows.iter().enumerate() {
        for (o, g) in out[r * width..(r + 1) * width]
            .iter_mut()
            .zip(&grad.data[i * width..(i + 1) * width])
        {
            *o += g;
        }
    }
    HostTensor::new(shape.to_vec(), out)
}

fn points_tensor(points: &[[f32; 3]], hyper: usize, device: &Device) -> Tensor<2> {
    let width = 3 + hyper;
    let mut data = vec![0.0; points.len() * width];
    for (row, p) in data.chunks_exact_mut(width).zip(points) {
        row[..3].copy_from_slice(p);
    }
    Tensor::from_data(TensorData::new(data, [points.len(), width]), device)
}

fn column(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .map_or(f64::NAN, |v| v[0] as f64)
}

/// |clamp(a) - clamp(b)|, averaged.
fn clamped_l1(a: Tensor<1>, b: Tensor<1>, delta: f64) -> Tensor<1> {
    (a.clamp(-delta, delta) - b.clamp(-delta, delta))
        .abs()
        .mean()
}

/// A point `sigma`-Gaussian away from `p`.
fn jitter(p: [f32; 3], sigma: f64, rng: &mut SeededRng) -> [f32; 3] {
    p.map(|c| c + (rng.normal() * sigma) as f32)
}

impl NphmTrainer {
    /// A fresh run on `subjects` (whose anchors the parametric head gives) with seeded
    /// weights and codes. `device` must be an autodiff device.
    pub fn new(
        sizes: NphmSizes,
        config: NphmTrainingConfig,
        subjects: &[TrainingSubject],
        device: &Device,
    ) -> Result<Self> {
        sizes.validate().map_err(NphmError::Training)?;
        config.validate().map_err(NphmError::Training)?;
        if subjects.is_empty() {
            return Err(NphmError::Training("no training subjects".into()));
        }
        let head = crate::ParametricHead::new(&Device::flex());
        let parametric_anchors = |identity: &[f32]| -> Result<Vec<[f32; 3]>> {
            let code = column(identity.to_vec(), &Device::flex());
            let state = crate::HeadModel::identity(&head, code)?;
            Ok(HostTensor::from_tensor(state.anchors)
                .data
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect())
        };
        let arch = sizes.architecture();
        let NphmModel::Backward(mut model) = crate::loader::random(&arch, config.seed, device)
        else {
            unreachable!("a backward architecture builds a backward model")
        };
        // The anchors start at the average head's, reordered into pairs first.
        let average = parametric_anchors(&vec![0.0; head.info.identity_dim])?;
        model.anchor_mlp.mean_anchors = ANCHOR_ROWS.iter().flat_map(|&r| average[r]).collect();
        // The model lives in the parametric head's space, mouth included.
        model.mouth = Some(crate::parametric::MOUTH);
        let truths = subjects
            .iter()
            .enumerate()
            .map(|(s, subject)| {
                Ok(SubjectTruth::new(
                    &subject.identity,
                    &parametric_anchors(&subject.identity)?,
                    config.surface_pool,
                    config.seed ^ (s as u64 + 1).wrapping_mul(0x5851_f42d_4c95_7f2d),
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let frames: Vec<(usize, Vec<f32>)> = subjects
            .iter()
            .enumerate()
            .flat_map(|(s, subject)| subject.expressions.iter().map(move |e| (s, e.clone())))
            .collect();
        let mut rng = SeededRng::new(config.seed ^ 0x0063_6f64_6573);
        let mut table = |rows: usize, width: usize| {
            HostTensor::new(
                vec![rows, width],
                rng.normal_vec(rows * width, config.code_init_std),
            )
        };
        let codes = BTreeMap::from([
            (
                "identity".to_string(),
                table(subjects.len(), arch.identity_dim()),
            ),
            (
                "expression".to_string(),
                table(frames.len().max(1), arch.expression_dim),
            ),
        ]);
        let weights = named_params(&model);
        Ok(Self {
            adam_m: zeros_like(&weights),
            adam_v: zeros_like(&weights),
            codes_m: zeros_like(&codes),
            codes_v: zeros_like(&codes),
            codes,
            weights,
            model,
            subjects: truths,
            frames,
            step: 0,
            device: device.clone(),
            sizes,
            config,
        })
    }

    pub fn steps(&self) -> usize {
        self.config.steps()
    }

    /// One optimiser step of the stage the run is in.
    pub fn train_step(&mut self) -> Result<StepReport> {
        let (stage, local) = self.config.stage_at(self.step);
        if stage == Stage::Expression && self.frames.is_empty() {
            return Err(NphmError::Training(
                "the expression stage needs frames; the subjects have none".into(),
            ));
        }
        let mut rng = SeededRng::new(
            self.config.seed ^ (self.step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        let (loss, terms, rows, codes) = match stage {
            Stage::Identity => self.identity_loss(&mut rng),
            Stage::Expression => self.expression_loss(&mut rng),
        };
        let value = scalar(loss.clone());
        if !value.is_finite() {
            return Err(NphmError::Training(format!(
                "the loss became {value} at step {}; lower learning_rate",
                self.step
            )));
        }
        let grads = loss.backward();
        let mut net_grads = named_grads(&self.model, &grads);
        net_grads.retain(|path, _| stage.trains(path));
        let table = stage.codes();
        let code_grad = codes
            .grad(&grads)
            .map(HostTensor::from_tensor)
            .ok_or_else(|| NphmError::Training("the codes took no part in the loss".into()))?;
        let code_grads = BTreeMap::from([(
            table.to_string(),
            scatter_rows(&self.codes[table].shape, &rows, &code_grad),
        )]);
        self.step += 1;
        let (rate, code_rate) = self.config.learning_rates(stage, local);
        let adam = |learning_rate: f64| Adam {
            learning_rate: learning_rate as f32,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        };
        adam(rate).update(
            local,
            &mut self.weights,
            &mut self.adam_m,
            &mut self.adam_v,
            &net_grads,
        );
        adam(code_rate).update(
            local,
            &mut self.codes,
            &mut self.codes_m,
            &mut self.codes_v,
            &code_grads,
        );
        self.model =
            assign_params(self.model.clone(), &self.weights).expect("same structure as before");
        Ok(StepReport {
            stage,
            loss: value,
            terms,
        })
    }

    /// The identity stage's loss on a batch of subjects, its terms, the code rows and the
    /// tensor of those rows.
    #[allow(clippy::type_complexity)]
    fn identity_loss(
        &self,
        rng: &mut SeededRng,
    ) -> (Tensor<1>, Vec<(&'static str, f64)>, Vec<usize>, Tensor<2>) {
        let c = &self.config;
        let w = &c.weights;
        let device = &self.device;
        let n_subjects = self.subjects.len();
        let rows: Vec<usize> = (0..c.subjects_per_step)
            .map(|_| (rng.next_u64() % n_subjects as u64) as usize)
            .collect();
        let codes = tracked_rows(&self.codes["identity"], &rows, device);
        let id_dim = codes.dims()[1];
        let (lat_glob, hyper) = (self.sizes.lat_glob, self.sizes.n_hyper);
        let h = c.gradient_step as f32;
        let mut sums = [0.0f64; 6];
        let mut total = Tensor::<1>::zeros([1], device);
        for (b, &s) in rows.iter().enumerate() {
            let truth = &self.subjects[s];
            let code = codes.clone().slice([b..b + 1, 0..id_dim]).reshape([id_dim]);
            let anchors = self
                .model
                .anchor_mlp
                .forward(code.clone().slice(0..lat_glob));
            let picks: Vec<usize> = (0..c.surface_points)
                .map(|_| truth.pick(rng, c.focus_fraction))
                .collect();
            let surface: Vec<[f32; 3]> = picks.iter().map(|&i| truth.surface[i]).collect();
            let mut queries = surface.clone();
            for axis in 0..3 {
                queries.extend(surface.iter().map(|p| {
                    let mut q = *p;
                    q[axis] += h;
                    q
                }));
            }
            let mut near_truth = Vec::with_capacity(c.near_points + c.space_points);
            for i in 0..c.near_points {
                let p = truth.surface[truth.pick(rng, c.focus_fraction)];
                let q = jitter(p, c.near_sigma[i % 2], rng);
                queries.push(q);
                near_truth.push(truth::canonical_sdf(&truth.geometry, q));
            }
            for _ in 0..c.space_points {
                let q = uniform_point(rng);
                queries.push(q);
                near_truth.push(truth::canonical_sdf(&truth.geometry, q));
            }
            let f = self.model.identity_net.sdf(
                points_tensor(&queries, hyper, device),
                &code,
                &anchors,
            );
            let n = c.surface_points;
            let on = f.clone().slice(0..n);
            let grad: Vec<Tensor<1>> = (0..3)
                .map(|a| (f.clone().slice((a + 1) * n..(a + 2) * n) - on.clone()) / h as f64)
                .collect();
            let norm = (grad[0].clone().powi_scalar(2)
                + grad[1].clone().powi_scalar(2)
                + grad[2].clone().powi_scalar(2)
                + 1e-12)
                .sqrt();
            let normals =
                |a: usize| column(picks.iter().map(|&i| truth.normals[i][a]).collect(), device);
            let cosine = (grad[0].clone() * normals(0)
                + grad[1].clone() * normals(1)
                + grad[2].clone() * normals(2))
                / norm.clone();
            let terms = [
                on.abs().mean(),
                clamped_l1(
                    f.slice(4 * n..4 * n + near_truth.len()),
                    column(near_truth, device),
                    c.sdf_clamp,
                ),
                (-cosine + 1.0).mean(),
                (norm - 1.0).powi_scalar(2).mean(),
                (anchors
                    - Tensor::<2>::from_data(
                        TensorData::new(truth.anchors.clone(), [ANCHOR_ROWS.len(), 3]),
                        device,
                    ))
                .powi_scalar(2)
                .sum()
                    / ANCHOR_ROWS.len() as f64,
                code.powi_scalar(2).sum(),
            ];
            let weights = [
                w.surface,
                w.sdf,
                w.normal,
                w.eikonal,
                w.anchors,
                w.identity_code,
            ];
            for ((sum, term), weight) in sums.iter_mut().zip(terms).zip(weights) {
                *sum += scalar(term.clone());
                total = total + term * weight;
            }
        }
        let b = rows.len() as f64;
        let names = [
            "surface",
            "sdf",
            "normal",
            "eikonal",
            "anchors",
            "identity_code",
        ];
        let terms = names.into_iter().zip(sums.map(|s| s / b)).collect();
        (total / b, terms, rows, codes)
    }

    /// The expression stage's loss on a batch of frames, as [`Self::identity_loss`].
    #[allow(clippy::type_complexity)]
    fn expression_loss(
        &self,
        rng: &mut SeededRng,
    ) -> (Tensor<1>, Vec<(&'static str, f64)>, Vec<usize>, Tensor<2>) {
        let c = &self.config;
        let w = &c.weights;
        let device = &self.device;
        let rows: Vec<usize> = (0..c.frames_per_step)
            .map(|_| (rng.next_u64() % self.frames.len() as u64) as usize)
            .collect();
        let codes = tracked_rows(&self.codes["expression"], &rows, device);
        // Frames grouped by subject: one identity state and one network call per subject.
        let mut by_subject: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (b, &r) in rows.iter().enumerate() {
            by_subject.entry(self.frames[r].0).or_default().push(b);
        }
        let id_table = &self.codes["identity"];
        let id_dim = id_table.shape[1];
        let (lat_glob, hyper) = (self.sizes.lat_glob, self.sizes.n_hyper);
        let mut sums = [0.0f64; 4];
        let mut total = Tensor::<1>::zeros([1], device);
        let mut points_in_all = 0usize;
        for (&s, batch) in &by_subject {
            let truth = &self.subjects[s];
            let code = column(id_table.data[s * id_dim..(s + 1) * id_dim].to_vec(), device);
            let anchors = self
                .model
                .anchor_mlp
                .forward(code.clone().slice(0..lat_glob))
                .detach();
            let local = Tensor::<1, Int>::from_data(
                TensorData::new(
                    batch.iter().map(|&b| b as i64).collect::<Vec<_>>(),
                    [batch.len()],
                ),
                device,
            );
            let conditions = self.model.expression_net.conditions(
                code.clone(),
                anchors.clone(),
                codes.clone().select(0, local),
            );
            let (mut x, mut frame, mut target, mut sdf) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (j, &b) in batch.iter().enumerate() {
                let e = &self.frames[rows[b]].1;
                for i in 0..c.posed_points + c.posed_space_points {
                    let p = if i < c.posed_points {
                        let on = truth.surface[truth.pick(rng, c.focus_fraction)];
                        let posed = truth.posed(on, e);
                        // A third on the surface, the rest near it.
                        match i % 3 {
                            0 => posed,
                            k => jitter(posed, c.near_sigma[k - 1], rng),
                        }
                    } else {
                        uniform_point(rng)
                    };
                    let (corr, value) = truth.correspondence(p, e);
                    x.push(p);
                    frame.push(j as i64);
                    target.extend(corr);
                    sdf.push(value);
                }
            }
            let p = x.len();
            points_in_all += p;
            let x = points_tensor(&x, 0, device);
            let out = self.model.expression_net.forward_frames(
                x.clone(),
                Tensor::from_data(TensorData::new(frame, [p]), device),
                conditions,
            );
            let canonical = x + out.clone().slice([0..p, 0..3]);
            let hyper_coords = out.slice([0..p, 3..3 + hyper]);
            let f = self.model.identity_net.sdf(
                Tensor::cat(vec![canonical.clone(), hyper_coords.clone()], 1),
                &code,
                &anchors,
            );
            let target = Tensor::<2>::from_data(TensorData::new(target, [p, 3]), device);
            let terms = [
                (canonical - target).abs().sum_dim(1).mean().reshape([1]),
                clamped_l1(f, column(sdf, device), c.sdf_clamp),
                if hyper > 0 {
                    hyper_coords.powi_scalar(2).mean()
                } else {
                    Tensor::zeros([1], device)
                },
            ];
            // Terms are per point: each subject's share weighs as its points.
            for ((sum, term), weight) in
                sums.iter_mut()
                    .zip(terms)
                    .zip([w.correspondence, w.posed_sdf, w.hyper])
            {
                *sum += scalar(term.clone()) * p as f64;
                total = total + term * (weight * p as f64);
            }
        }
        let n = points_in_all as f64;
        let regulariser = codes.clone().powi_scalar(2).sum_dim(1).mean().reshape([1]);
        sums[3] = scalar(regulariser.clone()) * n;
        total = total / n + regulariser * w.expression_code;
        let names = ["correspondence", "posed_sdf", "hyper", "expression_code"];
        let terms = names.into_iter().zip(sums.map(|s| s / n)).collect();
        (total, terms, rows, codes)
    }

    /// The model as trained so far (on the training device).
    pub fn model(&self) -> &BackwardNphm {
        &self.model
    }

    /// The model without the autodiff tape, on the plain device, for evaluation and export.
    pub fn exported_model(&self) -> BackwardNphm {
        self.model.valid()
    }

    /// A subject's identity code.
    pub fn identity_code(&self, subject: usize) -> Vec<f32> {
        let t = &self.codes["identity"];
        let d = t.shape[1];
        t.data[subject * d..(subject + 1) * d].to_vec()
    }

    /// Every frame's expression code, [frames, expression_dim], subjects' frames in order.
    pub fn expression_codes(&self) -> &HostTensor {
        &self.codes["expression"]
    }

    /// Writes weights, codes, Adam moments and the step (safetensors; metadata `step`).
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let groups = [
            ("weights", &self.weights),
            ("adam.m", &self.adam_m),
            ("adam.v", &self.adam_v),
            ("codes", &self.codes),
            ("codes.m", &self.codes_m),
            ("codes.v", &self.codes_v),
        ];
        let named: Vec<(String, &HostTensor)> = groups
            .iter()
            .flat_map(|(g, map)| map.iter().map(move |(k, t)| (format!("{g}/{k}"), t)))
            .collect();
        let named: Vec<(&str, &HostTensor)> = named.iter().map(|(k, t)| (k.as_str(), *t)).collect();
        let meta = BTreeMap::from([("step".to_string(), self.step.to_string())]);
        write_safetensors(path, &named, meta)?;
        Ok(())
    }

    /// Continues a checkpoint of the same run (sizes and data).
    pub fn resume(&mut self, path: &Path) -> Result<()> {
        let file = TensorFile::open(path)?;
        let step: usize = file
            .metadata
            .get("step")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| {
                NphmError::from(TensorError::Weights {
                    path: path.into(),
                    problems: vec!["no `step` in the metadata".into()],
                })
            })?;
        let read = |prefix: &str,
                    like: &BTreeMap<String, HostTensor>|
         -> Result<BTreeMap<String, HostTensor>> {
            like.iter()
                .map(|(key, t)| {
                    Ok((
                        key.clone(),
                        file.get(&format!("{prefix}/{key}"), &t.shape)?.clone(),
                    ))
                })
                .collect()
        };
        let weights = read("weights", &self.weights)?;
        let (m, v) = (
            read("adam.m", &self.weights)?,
            read("adam.v", &self.weights)?,
        );
        let codes = read("codes", &self.codes)?;
        let (cm, cv) = (read("codes.m", &self.codes)?, read("codes.v", &self.codes)?);
        self.model = assign_params(self.model.clone(), &weights).map_err(|problems| {
            NphmError::from(TensorError::Weights {
                path: path.into(),
                problems,
            })
        })?;
        (self.weights, self.adam_m, self.adam_v) = (weights, m, v);
        (self.codes, self.codes_m, self.codes_v, self.step) = (codes, cm, cv, step);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_is_the_default() {
        let text = include_str!("../../../../configs/nphm-train.toml");
        let parsed: NphmRunConfig = toml::from_str(text).expect("configs/nphm-train.toml parses");
        assert_eq!(parsed, NphmRunConfig::default());
    }

    #[test]
    fn each_stage_warms_up_and_decays_on_its_own() {
        let c = NphmTrainingConfig {
            identity_steps: 100,
            expression_steps: 50,
            warmup_steps: 10,
            ..NphmTrainingConfig::default()
        };
        assert_eq!(c.stage_at(0), (Stage::Identity, 1));
        assert_eq!(c.stage_at(99), (Stage::Identity, 100));
        assert_eq!(c.stage_at(100), (Stage::Expression, 1));
        let (first, _) = c.learning_rates(Stage::Expression, 1);
        assert!((first - c.learning_rate / 10.0).abs() < 1e-12);
        let (peak, code) = c.learning_rates(Stage::Identity, 10);
        assert_eq!((peak, code), (c.learning_rate, c.code_learning_rate));
        let (end, _) = c.learning_rates(Stage::Expression, 50);
        assert!((end - 0.1 * c.learning_rate).abs() < 1e-12);
    }

    #[test]
    fn bad_sizes_and_settings_are_named() {
        let even = NphmSizes {
            ex_layers: 4,
            ..NphmSizes::default()
        };
        assert!(even.validate().unwrap_err().contains("ex_layers"));
        let c = NphmTrainingConfig {
            sdf_clamp: 0.0,
            ..NphmTrainingConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("sdf_clamp"));
    }
}
