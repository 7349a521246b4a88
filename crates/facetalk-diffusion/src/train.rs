//! Training (paper Sec. 4, Eq. 4): x0 prediction with an L2 loss on random clips, the audio
//! dropped to the null condition with probability 0.25, expression augmentation (Eq. 8), Adam
//! and an EMA of the weights.
//!
//! The master weights, Adam's moments and the EMA live on the host by parameter name; every
//! random draw of step s comes from a generator seeded by (seed, s). A checkpoint is therefore
//! the whole state, and a resumed run continues exactly as the uninterrupted one would have.
//! On the CPU a step's loss and gradients come from the host pass ([`HostDenoiser`],
//! host/training.rs; the same on any number of threads), elsewhere from Burn's autodiff.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use facetalk_kernels::activation::is_flex;
use facetalk_optim::adam::{ema_update, zeros_like};
use facetalk_optim::{Adam, assign_params, named_grads, named_params};
use facetalk_tensor::{HostTensor, SeededRng, atomic_write};

use crate::checkpoint::{Checkpoint, Normalization};
use crate::config::DiffusionConfig;
use crate::data::{AudioEncoderId, Sequence, TrainData};
use crate::host::{HostDenoiser, TrainingBatch};
use crate::model::{Denoiser, Dropout};
use crate::schedule::CosineSchedule;
use crate::{DiffusionError, Result};

/// A generator for one purpose (`stream`) at one step: seeded by a SplitMix64 output of
/// (seed, stream, step), so no two share a sequence and none depends on earlier steps.
fn step_rng(seed: u64, step: usize, stream: u64) -> SeededRng {
    let key = seed
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (step as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    SeededRng::new(SeededRng::new(key).next_u64())
}

/// Eq. 4, the mean squared error of x0_hat [B, N, d], plus `velocity_weight` times that of its
/// frame-to-frame differences (the differences of the error, Δx0_hat - Δx0 = Δ(x0_hat - x0)).
pub(crate) fn x0_loss(x0_hat: Tensor<3>, x0: Tensor<3>, velocity_weight: f64) -> Tensor<1> {
    let error = x0_hat - x0;
    let frames = error.dims()[1];
    let squared = error.clone().powf_scalar(2.0).mean();
    if velocity_weight == 0.0 || frames < 2 {
        return squared;
    }
    let velocity = error.clone().narrow(1, 1, frames - 1) - error.narrow(1, 0, frames - 1);
    squared + velocity.powf_scalar(2.0).mean().mul_scalar(velocity_weight)
}

/// One batch: noisy clips, their clean targets, timesteps and which keep their audio.
#[derive(Default)]
struct Batch {
    x_t: Vec<f32>,
    x0: Vec<f32>,
    audio: Vec<f32>,
    t: Vec<usize>,
    keep: Vec<bool>,
    /// Eq. 8's r per clip (kept for the sampling-rate test).
    scale: Vec<f32>,
    batch: usize,
}

pub struct Trainer {
    pub config: DiffusionConfig,
    pub step: usize,
    device: Device,
    /// The network on the tape, for the Burn path ([`Self::with_burn_ops`]).
    model: Denoiser,
    /// Loss and gradients through Burn's autodiff instead of [`HostDenoiser`] (off the CPU).
    burn_ops: bool,
    weights: BTreeMap<String, HostTensor>,
    ema: BTreeMap<String, HostTensor>,
    adam_m: BTreeMap<String, HostTensor>,
    adam_v: BTreeMap<String, HostTensor>,
    pub normalization: Normalization,
    /// Per audio feature: its standard deviation over the training sequences (the unit of
    /// `training.audio_noise`).
    audio_std: Vec<f32>,
    schedule: CosineSchedule,
    head_model: Option<String>,
    audio_encoder: Option<AudioEncoderId>,
    fps: f64,
}

impl Trainer {
    /// A fresh run: weights from `config.training.seed`, normalisation from the training codes.
    /// `device` must be an autodiff device.
    pub fn new(config: DiffusionConfig, data: &TrainData, device: &Device) -> Result<Self> {
        validate(&config, data)?;
        let model = config.model.init_seeded(config.training.seed, device);
        let weights = named_params(&model);
        Ok(Self {
            step: 0,
            device: device.clone(),
            burn_ops: needs_burn_ops(&config, device),
            model,
            ema: weights.clone(),
            adam_m: zeros_like(&weights),
            adam_v: zeros_like(&weights),
            weights,
            normalization: Normalization::fit(data.train.iter().map(|s| &s.codes)),
            audio_std: feature_std(data),
            schedule: CosineSchedule::new(&config.schedule),
            head_model: data.head_model.clone(),
            audio_encoder: data.audio_encoder.clone(),
            fps: data.fps.unwrap_or(24.0),
            config,
        })
    }

    /// Continues from a checkpoint: weights, EMA, Adam state, normalisation and step.
    pub fn resume(checkpoint: Checkpoint, data: &TrainData, device: &Device) -> Result<Self> {
        validate(&checkpoint.config, data)?;
        if checkpoint.weights.is_empty() {
            return Err(DiffusionError::Config(
                "a sampling-only file (model.safetensors) cannot resume training; use the run's \
                 checkpoint.safetensors"
                    .into(),
            ));
        }
        let model = assign_params(checkpoint.config.model.init(device), &checkpoint.weights)
            .map_err(|problems| checkpoint.weights_error(problems))?;
        for (name, group) in [
            ("ema", &checkpoint.ema),
            ("adam.m", &checkpoint.adam_m),
            ("adam.v", &checkpoint.adam_v),
        ] {
            if group.len() != checkpoint.weights.len()
                || group
                    .iter()
                    .any(|(k, v)| checkpoint.weights.get(k).map(|w| &w.shape) != Some(&v.shape))
            {
                return Err(checkpoint.weights_error(vec![format!(
                    "  {name}.*: does not match the weights' names and shapes"
                )]));
            }
        }
        Ok(Self {
            device: device.clone(),
            burn_ops: needs_burn_ops(&checkpoint.config, device),
            model,
            schedule: CosineSchedule::new(&checkpoint.config.schedule),
            step: checkpoint.step,
            weights: checkpoint.weights,
            ema: checkpoint.ema,
            adam_m: checkpoint.adam_m,
            adam_v: checkpoint.adam_v,
            normalization: checkpoint.normalization,
            audio_std: feature_std(data),
            head_model: checkpoint.head_model,
            audio_encoder: checkpoint.audio_encoder,
            fps: checkpoint.fps,
            config: checkpoint.config,
        })
    }

    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            config: self.config.clone(),
            step: self.step,
            weights: self.weights.clone(),
            ema: self.ema.clone(),
            adam_m: self.adam_m.clone(),
            adam_v: self.adam_v.clone(),
            normalization: self.normalization.clone(),
            head_model: self.head_model.clone(),
            audio_encoder: self.audio_encoder.clone(),
            fps: self.fps,
            source: None,
        }
    }

    /// Random clips for step `self.step` (Eq. 3 forward process, Eq. 8 augmentation).
    fn batch(&self, sequences: &[Sequence]) -> Batch {
        let tc = &self.config.training;
        let (len, d) = (tc.clip_frames, self.config.model.expression_dim);
        let mut rng = step_rng(tc.seed, self.step, 1);
        // Clip starts are uniform over every valid position of every sequence (none in one
        // shorter than a clip).
        let positions: Vec<usize> = sequences
            .iter()
            .map(|s| (s.frames() + 1).saturating_sub(len))
            .collect();
        let total: usize = positions.iter().sum();
        let mut batch = Batch::default();
        for _ in 0..tc.batch_size {
            let mut pick = (rng.uniform() * total as f64) as usize % total;
            let mut s = 0;
            while pick >= positions[s] {
                pick -= positions[s];
                s += 1;
            }
            let r = (tc.augment_min + (tc.augment_max - tc.augment_min) * rng.uniform()) as f32;
            let t = (rng.uniform() * self.schedule.timesteps() as f64) as usize;
            let eps = rng.normal_vec(len * d, 1.0);
            let keep = rng.uniform() >= tc.null_audio_probability;
            self.push_clip(&mut batch, &sequences[s], pick, r, t, &eps, keep);
        }
        if tc.audio_noise > 0.0 {
            // A stream of its own: the draws above are those of a run without noise.
            let mut noise = step_rng(tc.seed, self.step, 3);
            let a = self.config.model.audio_dim;
            for row in batch.audio.chunks_exact_mut(a) {
                let z = noise.normal_vec(a, tc.audio_noise);
                for ((v, z), s) in row.iter_mut().zip(z).zip(&self.audio_std) {
                    *v += z * s;
                }
            }
        }
        batch
    }

    /// Appends the clip of `seq` starting at frame `start`: its codes scaled by `scale` and
    /// normalised (the target x0), noised to timestep `t` with `eps` (x_t), and its audio.
    #[allow(clippy::too_many_arguments)]
    fn push_clip(
        &self,
        batch: &mut Batch,
        seq: &Sequence,
        start: usize,
        scale: f32,
        t: usize,
        eps: &[f32],
        keep: bool,
    ) {
        let (len, d, a) = (
            self.config.training.clip_frames,
            self.config.model.expression_dim,
            self.config.model.audio_dim,
        );
        let mut clip: Vec<f32> = seq.codes.data[start * d..(start + len) * d]
            .iter()
            .map(|v| v * scale)
            .collect();
        self.normalization.normalize(&mut clip);
        let mut noisy = vec![0.0; clip.len()];
        self.schedule.noise(&clip, eps, t, &mut noisy);
        batch.x_t.extend_from_slice(&noisy);
        batch.x0.extend_from_slice(&clip);
        batch
            .audio
            .extend_from_slice(&seq.audio.data[start * a..(start + len) * a]);
        batch.t.push(t);
        batch.keep.push(keep);
        batch.scale.push(scale);
        batch.batch += 1;
    }

    /// The training loss on `batch` with `model`: Eq. 4, plus the velocity term at
    /// `velocity_weight`.
    fn loss(
        &self,
        model: &Denoiser,
        batch: &Batch,
        device: &Device,
        dropout: Option<&Dropout>,
        velocity_weight: f64,
    ) -> Result<Tensor<1>> {
        let tc = &self.config.training;
        let (len, d, a) = (
            tc.clip_frames,
            self.config.model.expression_dim,
            self.config.model.audio_dim,
        );
        let shape = |w| [batch.batch, len, w];
        let tensor =
            |v: &Vec<f32>, w| Tensor::<3>::from_data(TensorData::new(v.clone(), shape(w)), device);
        let context = model.audio_context(tensor(&batch.audio, a), &batch.keep);
        let x0_hat =
            model.denoise_with_dropout(tensor(&batch.x_t, d), &batch.t, &context, dropout)?;
        Ok(x0_loss(x0_hat, tensor(&batch.x0, d), velocity_weight))
    }

    /// Computes the training step's loss and gradients through Burn's autodiff on the CPU too
    /// (the reference the host pass is tested against; other devices always do).
    pub fn with_burn_ops(mut self) -> Self {
        self.burn_ops = true;
        self.model =
            assign_params(self.model.clone(), &self.weights).expect("same structure as before");
        self
    }

    /// One optimiser step; returns the batch loss.
    pub fn train_step(&mut self, data: &TrainData) -> Result<f64> {
        let batch = self.batch(&data.train);
        let dropout = Dropout::new(
            self.config.model.dropout,
            step_rng(self.config.training.seed, self.step, 2).next_u64(),
        );
        let (value, grads) = if self.burn_ops {
            let loss = self.loss(
                &self.model,
                &batch,
                &self.device,
                Some(&dropout),
                self.config.training.velocity_weight,
            )?;
            let value = loss.clone().into_scalar::<f32>() as f64;
            (value, named_grads(&self.model, &loss.backward()))
        } else {
            let host = HostDenoiser::from_params(&self.weights, &self.config.model)?;
            let batch = TrainingBatch {
                x_t: &batch.x_t,
                x0: &batch.x0,
                audio: &batch.audio,
                t: &batch.t,
                keep: &batch.keep,
                frames: self.config.training.clip_frames,
                velocity_weight: self.config.training.velocity_weight,
            };
            let (value, grads) = host.loss_and_gradients(&batch, Some(&dropout))?;
            (value, grads.to_params())
        };
        if !value.is_finite() {
            return Err(DiffusionError::Shape(format!(
                "training loss became {value} at step {}; lower training.learning_rate",
                self.step
            )));
        }
        self.step += 1;
        self.adam_update(&grads);
        self.ema_update();
        if self.burn_ops {
            self.model =
                assign_params(self.model.clone(), &self.weights).expect("same structure as before");
        }
        Ok(value)
    }

    /// Adam with PyTorch's update rule (bias-corrected moments, epsilon outside the root).
    fn adam_update(&mut self, grads: &BTreeMap<String, HostTensor>) {
        let tc = &self.config.training;
        let adam = Adam {
            learning_rate: tc.learning_rate as f32,
            beta1: tc.adam_beta1 as f32,
            beta2: tc.adam_beta2 as f32,
            epsilon: tc.adam_epsilon as f32,
        };
        adam.update(
            self.step,
            &mut self.weights,
            &mut self.adam_m,
            &mut self.adam_v,
            grads,
        );
    }

    fn ema_update(&mut self) {
        let decay = self.config.training.ema_decay;
        ema_update(self.step, decay, &mut self.ema, &self.weights);
    }

    /// Validation loss on held-out sequences: fixed clips, timesteps and noise (the same at
    /// every evaluation), audio kept, no augmentation; Eq. 4 alone, so that runs with another
    /// `velocity_weight` compare. `ema` selects the EMA weights.
    pub fn validation_loss(&self, sequences: &[Sequence], ema: bool) -> Result<Option<f64>> {
        let tc = &self.config.training;
        let (len, d) = (tc.clip_frames, self.config.model.expression_dim);
        let usable: Vec<&Sequence> = sequences.iter().filter(|s| s.frames() >= len).collect();
        if usable.is_empty() {
            return Ok(None);
        }
        let device = self.device.clone().inner();
        let model = assign_params(
            self.config.model.init(&device),
            if ema { &self.ema } else { &self.weights },
        )
        .expect("same structure")
        .valid();
        let mut rng = SeededRng::new(tc.seed ^ 0x005E_ED0F_DA7A);
        let clips = tc.validation_clips.max(1);
        let (mut total, mut count) = (0.0, 0usize);
        for s in usable {
            let mut batch = Batch::default();
            for c in 0..clips {
                let start = if clips == 1 {
                    0
                } else {
                    (s.frames() - len) * c / (clips - 1)
                };
                // Timesteps spread evenly over the schedule, so the loss covers every noise level.
                let t = (c * self.schedule.timesteps() + self.schedule.timesteps() / 2) / clips;
                let eps = rng.normal_vec(len * d, 1.0);
                self.push_clip(&mut batch, s, start, 1.0, t, &eps, true);
            }
            total += self
                .loss(&model, &batch, &device, None, 0.0)?
                .into_scalar::<f32>() as f64;
            count += 1;
        }
        Ok(Some(total / count as f64))
    }
}

/// Whether a step must run on Burn's autodiff: off the CPU, or for a model the host pass does
/// not implement (no alignment mask).
fn needs_burn_ops(config: &DiffusionConfig, device: &Device) -> bool {
    !is_flex(device) || !config.model.alignment_mask
}

/// Each audio feature's standard deviation over the training sequences' frames.
fn feature_std(data: &TrainData) -> Vec<f32> {
    let a = data.audio_dim();
    let (mut sum, mut square, mut n) = (vec![0.0f64; a], vec![0.0f64; a], 0usize);
    for s in &data.train {
        for row in s.audio.data.chunks_exact(a) {
            for ((m, q), &v) in sum.iter_mut().zip(&mut square).zip(row) {
                *m += v as f64;
                *q += v as f64 * v as f64;
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    sum.iter()
        .zip(&square)
        .map(|(m, q)| ((q / n - (m / n).powi(2)).max(0.0)).sqrt() as f32)
        .collect()
}

fn validate(config: &DiffusionConfig, data: &TrainData) -> Result<()> {
    config.model.validate().map_err(DiffusionError::Config)?;
    let tc = &config.training;
    if tc.clip_frames == 0 || tc.batch_size == 0 {
        return Err(DiffusionError::Config(
            "training.clip_frames and training.batch_size must be positive".into(),
        ));
    }
    if !(tc.augment_min > 0.0 && tc.augment_min <= tc.augment_max) {
        return Err(DiffusionError::Config(format!(
            "training.augment_min/max must satisfy 0 < min <= max, got {} and {}",
            tc.augment_min, tc.augment_max
        )));
    }
    for (name, value) in [
        ("audio_noise", tc.audio_noise),
        ("velocity_weight", tc.velocity_weight),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(DiffusionError::Config(format!(
                "training.{name} must be finite and >= 0, got {value}"
            )));
        }
    }
    if !(0.0..=1.0).contains(&tc.null_audio_probability) {
        return Err(DiffusionError::Config(
            "training.null_audio_probability must be in [0, 1]".into(),
        ));
    }
    let (d, a) = (data.expression_dim(), data.audio_dim());
    if d != config.model.expression_dim || a != config.model.audio_dim {
        return Err(DiffusionError::Config(format!(
            "the data has codes of {d} and audio features of {a} values per frame, the config \
             says model.expression_dim = {} and model.audio_dim = {}",
            config.model.expression_dim, config.model.audio_dim
        )));
    }
    let usable = data
        .train
        .iter()
        .filter(|s| s.frames() >= tc.clip_frames)
        .count();
    if usable == 0 {
        return Err(DiffusionError::NoData(format!(
            "no training sequence has the {} frames of one clip",
            tc.clip_frames
        )));
    }
    Ok(())
}

/// What [`train_run`] reports as it goes.
#[derive(Debug, Clone)]
pub enum TrainEvent {
    Resumed {
        step: usize,
    },
    Step {
        step: usize,
        loss: f64,
    },
    Validation {
        step: usize,
        loss: Option<f64>,
        ema_loss: Option<f64>,
    },
    Checkpoint {
        step: usize,
    },
}

/// Trains into `run_dir` up to `config.training.steps`, resuming from
/// `run_dir/checkpoint.safetensors` when it exists. Writes a checkpoint every
/// `checkpoint_every` steps and at the end, `loss.csv` (step, train loss averaged over
/// `log_every` steps, validation losses, seconds), and at the end `model.safetensors`, the
/// sampling-only file (EMA weights, normalisation, config).
pub fn train_run(
    run_dir: &Path,
    config: DiffusionConfig,
    data: &TrainData,
    device: &Device,
    on_event: &mut dyn FnMut(&TrainEvent),
) -> Result<Trainer> {
    std::fs::create_dir_all(run_dir).map_err(|e| DiffusionError::io(run_dir, e))?;
    let checkpoint_path = run_dir.join("checkpoint.safetensors");
    let log_path = run_dir.join("loss.csv");
    let mut trainer = if checkpoint_path.exists() {
        let mut checkpoint = Checkpoint::load(&checkpoint_path)?;
        // The run's length may be extended on resume; everything else comes from the checkpoint.
        checkpoint.config.training.steps = config.training.steps;
        let trainer = Trainer::resume(checkpoint, data, device)?;
        on_event(&TrainEvent::Resumed { step: trainer.step });
        trainer
    } else {
        Trainer::new(config, data, device)?
    };
    let mut log = read_log(&log_path, trainer.step)?;
    if log.is_empty() {
        log.push("step,train_loss,validation_loss,validation_loss_ema,seconds".into());
    }
    let tc = trainer.config.training.clone();
    let started = Instant::now();
    let mut window = (0.0, 0usize);
    while trainer.step < tc.steps {
        let loss = trainer.train_step(data)?;
        let step = trainer.step;
        on_event(&TrainEvent::Step { step, loss });
        window = (window.0 + loss, window.1 + 1);
        let checkpoint_now = step % tc.checkpoint_every.max(1) == 0 || step == tc.steps;
        if step % tc.log_every.max(1) == 0 || checkpoint_now {
            let (val, val_ema) = if checkpoint_now {
                let v = trainer.validation_loss(&data.validation, false)?;
                let e = trainer.validation_loss(&data.validation, true)?;
                on_event(&TrainEvent::Validation {
                    step,
                    loss: v,
                    ema_loss: e,
                });
                (v, e)
            } else {
                (None, None)
            };
            let cell = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
            log.push(format!(
                "{step},{:.6},{},{},{:.1}",
                window.0 / window.1.max(1) as f64,
                cell(val),
                cell(val_ema),
                started.elapsed().as_secs_f64()
            ));
            window = (0.0, 0);
        }
        if checkpoint_now {
            trainer.checkpoint().save(&checkpoint_path)?;
            let text = log.join("\n") + "\n";
            atomic_write(&log_path, |w| w.write_all(text.as_bytes()))?;
            on_event(&TrainEvent::Checkpoint { step });
        }
    }
    trainer
        .checkpoint()
        .for_sampling()
        .save(run_dir.join("model.safetensors"))?;
    Ok(trainer)
}

/// The log's lines up to `step` (later ones belong to steps a resumed run will redo).
fn read_log(path: &Path, step: usize) -> Result<Vec<String>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| DiffusionError::io(path, e))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(i, line)| {
            *i == 0
                || line
                    .split(',')
                    .next()
                    .and_then(|s| s.parse::<usize>().ok())
                    .is_some_and(|s| s <= step)
        })
        .map(|(_, l)| l.to_string())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{DenoiserConfig, SampleConfig, SamplerKind, TrainConfig};
    use crate::inference::DiffusionModel;
    use facetalk_tensor::HostTensor;

    /// Training data of one sequence, nothing held out.
    fn one_sequence(codes: HostTensor, audio: HostTensor) -> TrainData {
        TrainData {
            train: vec![Sequence {
                name: "s".into(),
                codes,
                audio,
            }],
            validation: vec![],
            head_model: None,
            fps: None,
            audio_encoder: None,
        }
    }

    /// The host pass and Burn's autodiff train alike: three steps from the same start (dropout
    /// on, null audio drawn) give the same losses and weights to float rounding.
    #[test]
    fn host_and_burn_training_steps_agree() {
        let config = DiffusionConfig {
            model: DenoiserConfig {
                expression_dim: 5,
                audio_dim: 3,
                d_model: 16,
                n_layers: 2,
                n_heads: 2,
                d_ff: 24,
                dropout: 0.1,
                alibi_period: 1,
                alignment_mask: true,
            },
            training: TrainConfig {
                batch_size: 6,
                clip_frames: 7,
                learning_rate: 1e-3,
                ..TrainConfig::default()
            },
            ..DiffusionConfig::default()
        };
        let mut rng = SeededRng::new(5);
        let data = one_sequence(
            HostTensor::new(vec![30, 5], rng.normal_vec(150, 1.0)),
            HostTensor::new(vec![30, 3], rng.normal_vec(90, 1.0)),
        );
        let device = Device::flex().autodiff();
        let mut host = Trainer::new(config.clone(), &data, &device).unwrap();
        let mut burn = Trainer::new(config, &data, &device)
            .unwrap()
            .with_burn_ops();
        for step in 0..3 {
            let (a, b) = (
                host.train_step(&data).unwrap(),
                burn.train_step(&data).unwrap(),
            );
            assert!(
                (a - b).abs() < 1e-5 * b,
                "step {step}: loss {a} against {b}"
            );
        }
        // The key bias adds q.b to every score of a row, which softmax ignores: its gradient is
        // rounding noise, which Adam scales up to steps of the learning rate.
        let key_bias = |name: &str| name.ends_with("self_attention.key.bias");
        for (name, w) in burn.weights.iter().filter(|(name, _)| !key_bias(name)) {
            let max = w
                .data
                .iter()
                .zip(&host.weights[name].data)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max);
            assert!(max < 1e-5, "{name}: {max:e}");
        }
    }

    /// A model without the alignment mask trains on Burn's autodiff (the host pass implements
    /// the aligned form only), its cross query and key projections learn, and it samples.
    #[test]
    fn a_model_without_the_alignment_mask_trains_on_the_tape_and_samples() {
        let config = DiffusionConfig {
            model: DenoiserConfig {
                alignment_mask: false,
                ..two_feature_model()
            },
            training: TrainConfig {
                batch_size: 4,
                clip_frames: 6,
                learning_rate: 1e-2,
                ..TrainConfig::default()
            },
            ..DiffusionConfig::default()
        };
        let mut rng = SeededRng::new(6);
        let data = one_sequence(
            HostTensor::new(vec![20, 2], rng.normal_vec(40, 1.0)),
            HostTensor::new(vec![20, 2], rng.normal_vec(40, 1.0)),
        );
        let mut trainer = Trainer::new(config, &data, &Device::flex().autodiff()).unwrap();
        assert!(trainer.burn_ops);
        let query = "blocks.0.cross_attention.full.query.weight";
        let before = trainer.weights[query].clone();
        for _ in 0..3 {
            assert!(trainer.train_step(&data).unwrap().is_finite());
        }
        assert_ne!(trainer.weights[query], before);
        let model =
            DiffusionModel::from_checkpoint(&trainer.checkpoint(), &Device::flex()).unwrap();
        assert!(!model.denoiser.is_aligned());
        let sampling = SampleConfig {
            sampler: SamplerKind::Ddim,
            steps: 5,
            ..SampleConfig::default()
        };
        let samples = model
            .sample(
                &data.train[0].audio,
                2,
                &sampling,
                &Device::flex(),
                &mut |_, _| {},
            )
            .unwrap();
        assert_eq!(samples.len(), 2);
        assert!(
            samples
                .iter()
                .all(|s| s.shape == vec![20, 2] && s.data.iter().all(|v| v.is_finite()))
        );
    }

    /// A one-layer denoiser of 2 expression and 2 audio features, for counting training draws.
    fn two_feature_model() -> DenoiserConfig {
        DenoiserConfig {
            expression_dim: 2,
            audio_dim: 2,
            d_model: 8,
            n_layers: 1,
            n_heads: 2,
            d_ff: 8,
            dropout: 0.0,
            alibi_period: 1,
            alignment_mask: true,
        }
    }

    /// `training.audio_noise`: N(0, (s sigma_f)^2) on each audio feature f, none on a constant
    /// one, and the same clips, times and null-audio draws as without it; a negative or
    /// non-finite noise or velocity weight is refused.
    #[test]
    fn audio_noise_is_scaled_per_feature_and_leaves_the_other_draws_alone() {
        let config = |audio_noise: f64| DiffusionConfig {
            model: two_feature_model(),
            training: TrainConfig {
                batch_size: 64,
                clip_frames: 4,
                audio_noise,
                ..TrainConfig::default()
            },
            ..DiffusionConfig::default()
        };
        // Feature 0 alternates -1 / +1 (standard deviation 1), feature 1 is constant.
        let audio: Vec<f32> = (0..10)
            .flat_map(|f| [if f % 2 == 0 { -1.0 } else { 1.0 }, 5.0])
            .collect();
        let data = one_sequence(
            HostTensor::new(vec![10, 2], (0..20).map(|i| i as f32).collect()),
            HostTensor::new(vec![10, 2], audio),
        );
        let device = Device::flex().autodiff();
        let plain = Trainer::new(config(0.0), &data, &device)
            .unwrap()
            .batch(&data.train);
        let noisy = Trainer::new(config(0.5), &data, &device)
            .unwrap()
            .batch(&data.train);
        assert_eq!(
            (&plain.x_t, &plain.t, &plain.keep),
            (&noisy.x_t, &noisy.t, &noisy.keep)
        );
        let diff: Vec<[f32; 2]> = plain
            .audio
            .chunks_exact(2)
            .zip(noisy.audio.chunks_exact(2))
            .map(|(a, b)| [b[0] - a[0], b[1] - a[1]])
            .collect();
        assert!(
            diff.iter().all(|d| d[1] == 0.0),
            "a constant feature gets no noise"
        );
        let rms =
            (diff.iter().map(|d| (d[0] * d[0]) as f64).sum::<f64>() / diff.len() as f64).sqrt();
        // 256 draws of N(0, 0.5^2): the RMS is within 0.06 of 0.5 (three standard errors).
        assert!((rms - 0.5).abs() < 0.06, "noise RMS {rms}");
        // Negative or non-finite weights of either are refused, naming the key.
        for (bad, key) in [
            (
                TrainConfig {
                    audio_noise: -0.1,
                    ..config(0.0).training
                },
                "training.audio_noise",
            ),
            (
                TrainConfig {
                    velocity_weight: f64::NAN,
                    ..config(0.0).training
                },
                "training.velocity_weight",
            ),
        ] {
            let config = DiffusionConfig {
                training: bad,
                ..config(0.0)
            };
            let err = Trainer::new(config, &data, &device).err().expect("refused");
            assert!(err.to_string().contains(key), "{err}");
        }
    }

    /// The paper's training draws, counted: the audio is dropped to the null condition in 25 %
    /// of clips (classifier-free guidance) and r ~ U(0.8, 1.2) (Eq. 8).
    #[test]
    fn null_audio_rate_and_augmentation_follow_the_paper() {
        let config = DiffusionConfig {
            model: two_feature_model(),
            training: TrainConfig {
                batch_size: 32,
                clip_frames: 4,
                ..TrainConfig::default()
            },
            ..DiffusionConfig::default()
        };
        let data = one_sequence(
            HostTensor::new(vec![10, 2], (0..20).map(|i| i as f32).collect()),
            HostTensor::new(vec![10, 2], vec![0.0; 20]),
        );
        let mut trainer = Trainer::new(config, &data, &Device::flex().autodiff()).unwrap();
        let (mut kept, mut scales) = (0usize, Vec::new());
        for step in 0..200 {
            trainer.step = step;
            let b = trainer.batch(&data.train);
            kept += b.keep.iter().filter(|&&k| k).count();
            scales.extend(b.scale);
        }
        let n = scales.len() as f64;
        let null_rate = 1.0 - kept as f64 / n;
        // 6,400 draws: the binomial standard deviation of the rate is 0.0054.
        assert!(
            (null_rate - 0.25).abs() < 0.02,
            "null-audio rate {null_rate}"
        );
        assert!(scales.iter().all(|r| (0.8..=1.2).contains(r)));
        // Uniform: each fifth of [0.8, 1.2] holds a fifth of the draws (sd 0.005).
        for k in 0..5 {
            let lo = 0.8 + 0.08 * k as f32;
            let share = scales.iter().filter(|&&r| r >= lo && r < lo + 0.08).count() as f64 / n;
            assert!((share - 0.2).abs() < 0.02, "bin {k}: {share}");
        }
    }
}
