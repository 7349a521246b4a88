//! Reverse processes: DDPM (paper Eq. 9), DDIM and DPM-Solver++(2M), with classifier-free
//! guidance (Eq. 10) and overlapping windows for sequences of any length.
//!
//! The noisy state of the whole sequence lives on the host ([K, N, d_exp]); only the network
//! runs on the device. A sequence longer than `window_frames` is cut into windows overlapping by
//! at least `overlap_frames`; at every step each window predicts x0 for its frames and the
//! predictions are blended with linear ramps over the overlaps before the sampler update. All
//! windows share one state, so they agree on the overlaps at every noise level (no seams), and
//! memory is bounded by `windows_per_batch` windows whatever the length.

use burn::prelude::*;
use facetalk_kernels::Precision;
use facetalk_tensor::{HostTensor, SeededRng};

use crate::config::{SampleConfig, SamplerKind};
use crate::host::{HostContext, HostDenoiser};
use crate::model::{AudioContext, Denoiser};
use crate::schedule::CosineSchedule;
use crate::{DiffusionError, Result};

/// A window of the sequence: first frame and length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub start: usize,
    pub len: usize,
}

/// Windows covering `n` frames, overlapping by at least `overlap` (the audio encoder's rule,
/// [`facetalk_kernels::window_starts`]).
pub fn windows(n: usize, window: usize, overlap: usize) -> Vec<Window> {
    let len = window.max(1).min(n);
    facetalk_kernels::window_starts(n, window, overlap)
        .into_iter()
        .map(|start| Window { start, len })
        .collect()
}

/// Blending weight of each frame of `w`: 1 inside, ramping down towards a window edge that
/// lies inside the sequence (over `overlap` frames), so overlapping windows crossfade.
fn blend_weights(w: Window, n: usize, overlap: usize) -> Vec<f32> {
    let ramp = (overlap + 1) as f32;
    (0..w.len)
        .map(|p| {
            let mut weight = 1.0f32;
            if w.start > 0 {
                weight = weight.min((p + 1) as f32 / ramp);
            }
            if w.start + w.len < n {
                weight = weight.min((w.len - p) as f32 / ramp);
            }
            weight
        })
        .collect()
}

/// Which passes a guidance weight needs: w = 1 is the conditional model alone, w = 0 the
/// unconditional one alone; otherwise both, batched in one forward.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Passes {
    Conditional,
    Unconditional,
    Both(f32),
}

impl Passes {
    /// Rows per sequence in a network call.
    fn copies(self) -> usize {
        if matches!(self, Self::Both(_)) { 2 } else { 1 }
    }

    fn of(w: f64) -> Self {
        if w == 1.0 {
            Self::Conditional
        } else if w == 0.0 {
            Self::Unconditional
        } else {
            Self::Both(w as f32)
        }
    }
}

/// Audio contexts are kept across steps while they fit in this many bytes (at the paper's size
/// with guidance about 40 minutes of audio per sample); beyond, each step recomputes them, so
/// memory stays at the features, the state and `windows_per_batch` windows.
const CONTEXT_CACHE_BYTES: usize = 1 << 29;

/// A group of windows evaluated in one network call, with its audio context when cached.
struct Group {
    windows: Vec<(Window, Vec<f32>)>,
    context: Option<Context>,
}

/// An audio context in the form the network runs on.
enum Context {
    Burn(Box<AudioContext>),
    Host(HostContext),
}

/// The guided x0 prediction for a whole [K, N, d] state, window by window.
pub struct GuidedDenoiser<'a> {
    model: &'a Denoiser,
    /// The network on host slices, on the CPU ([`crate::host`]); Burn ops elsewhere.
    host: Option<HostDenoiser>,
    audio: &'a HostTensor,
    device: Device,
    passes: Passes,
    samples: usize,
    frames: usize,
    dim: usize,
    groups: Vec<Group>,
}

impl<'a> GuidedDenoiser<'a> {
    /// `audio` [N, audio_dim]; `samples` sequences are denoised together.
    pub fn new(
        model: &'a Denoiser,
        audio: &'a HostTensor,
        expression_dim: usize,
        samples: usize,
        config: &SampleConfig,
        device: &Device,
    ) -> Result<Self> {
        let [frames, _] = audio.shape[..] else {
            return Err(DiffusionError::Shape(format!(
                "audio features must be [frames, dim], found {:?}",
                audio.shape
            )));
        };
        if frames == 0 || samples == 0 {
            return Err(DiffusionError::Shape(format!(
                "nothing to sample: {frames} frames, {samples} samples"
            )));
        }
        let passes = Passes::of(config.guidance);
        let all = windows(frames, config.window_frames, config.overlap_frames);
        let covered: usize = all.iter().map(|w| w.len).sum();
        let context_bytes = covered
            * samples
            * passes.copies()
            * model.context_width()
            * std::mem::size_of::<f32>();
        let mut host = facetalk_kernels::activation::is_flex(device)
            .then(|| HostDenoiser::new(model))
            .flatten();
        match (&mut host, config.precision) {
            (_, Precision::F32) => {}
            (Some(host), precision) => host.set_precision(precision),
            (None, precision) => {
                return Err(DiffusionError::Config(format!(
                    "sampling in {precision} (--precision) runs on the CPU's host path only \
                     (device flex); other devices sample in f32"
                )));
            }
        }
        let mut this = Self {
            model,
            host,
            audio,
            device: device.clone(),
            passes,
            samples,
            frames,
            dim: expression_dim,
            groups: Vec::new(),
        };
        for chunk in all.chunks(config.windows_per_batch.max(1)) {
            let windows: Vec<(Window, Vec<f32>)> = chunk
                .iter()
                .map(|&w| (w, blend_weights(w, frames, config.overlap_frames)))
                .collect();
            let context = (context_bytes <= CONTEXT_CACHE_BYTES).then(|| this.context(&windows));
            this.groups.push(Group { windows, context });
        }
        Ok(this)
    }

    /// Drops the cached audio contexts: every step recomputes them (what long audio does).
    pub fn without_context_cache(mut self) -> Self {
        for g in &mut self.groups {
            g.context = None;
        }
        self
    }

    /// Runs the network through Burn ops on the CPU too (the reference for the host path).
    pub fn with_burn_ops(mut self) -> Self {
        self.host = None;
        for i in 0..self.groups.len() {
            if self.groups[i].context.is_some() {
                let context = self.burn_context(&self.groups[i].windows);
                self.groups[i].context = Some(Context::Burn(Box::new(context)));
            }
        }
        self
    }

    /// A group's audio context, in the form the network runs on.
    fn context(&self, windows: &[(Window, Vec<f32>)]) -> Context {
        let context = self.burn_context(windows);
        match &self.host {
            Some(host) => Context::Host(host.context(&context)),
            None => Context::Burn(Box::new(context)),
        }
    }

    /// The audio context of a group's rows: conditional rows (window by window, each repeated
    /// for the K samples), then null rows, as the passes need.
    fn burn_context(&self, windows: &[(Window, Vec<f32>)]) -> AudioContext {
        let audio_dim = self.audio.shape[1];
        let len = windows[0].0.len;
        let mut rows = Vec::new();
        let mut keep = Vec::new();
        let flags: &[bool] = match self.passes {
            Passes::Conditional => &[true],
            Passes::Unconditional => &[false],
            Passes::Both(_) => &[true, false],
        };
        for &flag in flags {
            for (w, _) in windows {
                let slice = &self.audio.data[w.start * audio_dim..(w.start + w.len) * audio_dim];
                for _ in 0..self.samples {
                    rows.extend_from_slice(slice);
                    keep.push(flag);
                }
            }
        }
        let batch = keep.len();
        let audio =
            Tensor::<3>::from_data(TensorData::new(rows, [batch, len, audio_dim]), &self.device);
        self.model.audio_context(audio, &keep)
    }

    /// x0_hat of a group's rows [B, len, d] at timestep `t`.
    fn network(&self, rows: Vec<f32>, t: usize, context: &Context) -> Result<Vec<f32>> {
        match (context, &self.host) {
            (Context::Host(context), Some(host)) => {
                host.denoise(&rows, &vec![t; context.batch()], context)
            }
            (Context::Burn(context), _) => {
                let shape = [context.batch, context.frames, self.dim];
                let input = Tensor::<3>::from_data(TensorData::new(rows, shape), &self.device);
                let out = self
                    .model
                    .denoise(input, &vec![t; context.batch], context)?;
                Ok(HostTensor::from_tensor(out).data)
            }
            (Context::Host(_), None) => unreachable!("host contexts are made for the host path"),
        }
    }

    /// Guided x0_hat = u + w (c - u) (Eq. 10) of the state `x` [K, N, d] at timestep `t`.
    pub fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>> {
        let (k, n, d) = (self.samples, self.frames, self.dim);
        let mut sum = vec![0.0f32; k * n * d];
        let mut weight_sum = vec![0.0f32; n];
        for group in &self.groups {
            let len = group.windows[0].0.len;
            let copies = self.passes.copies();
            let mut rows = Vec::with_capacity(copies * group.windows.len() * k * len * d);
            for _ in 0..copies {
                for (w, _) in &group.windows {
                    for s in 0..k {
                        let base = (s * n + w.start) * d;
                        rows.extend_from_slice(&x[base..base + len * d]);
                    }
                }
            }
            let batch = rows.len() / (len * d);
            let out = match &group.context {
                Some(context) => self.network(rows, t, context)?,
                None => self.network(rows, t, &self.context(&group.windows))?,
            };
            let half = batch / copies * len * d;
            for (wi, (w, weights)) in group.windows.iter().enumerate() {
                for s in 0..k {
                    let row = (wi * k + s) * len * d;
                    for p in 0..len {
                        let weight = weights[p];
                        let dst = (s * n + w.start + p) * d;
                        for j in 0..d {
                            let c = out[row + p * d + j];
                            let guided = match self.passes {
                                Passes::Both(w) => {
                                    let u = out[half + row + p * d + j];
                                    u + w * (c - u)
                                }
                                _ => c,
                            };
                            sum[dst + j] += weight * guided;
                        }
                    }
                }
                for p in 0..len {
                    weight_sum[w.start + p] += weights[p];
                }
            }
        }
        for (i, v) in sum.iter_mut().enumerate() {
            *v /= weight_sum[(i / d) % n];
        }
        Ok(sum)
    }
}

/// The clean-data prediction the samplers step with: the guided network ([`GuidedDenoiser`]),
/// or, in tests, a distribution whose prediction is known in closed form.
pub trait Predictor {
    /// Values of the state (samples x frames x expression dimensions).
    fn state_len(&self) -> usize;
    /// x0_hat of the state `x` at timestep `t`.
    fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>>;
}

impl Predictor for GuidedDenoiser<'_> {
    fn state_len(&self) -> usize {
        self.samples * self.frames * self.dim
    }

    fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>> {
        GuidedDenoiser::x0(self, x, t)
    }
}

/// A prediction whose first frames are known: each sample's x0 over its first `known_frames`
/// frames is replaced by the given clean values (inpainting by replacement). With the
/// deterministic samplers (DDIM with eta 0, DPM-Solver++) those frames then follow q(x_t | x0)
/// with the noise they started from, the network sees them at every step's noise level, and
/// the frames after them are drawn as their continuation: how a stream carries the motion
/// across windows without a seam.
pub struct Continuation<'a, P> {
    inner: &'a P,
    /// [K, known_frames, d], in the model's (normalised) space.
    known: &'a [f32],
    /// Values per sample: known and all.
    known_len: usize,
    sample_len: usize,
}

impl<'a, P: Predictor> Continuation<'a, P> {
    /// `known` [K, known_frames, dim] for a predictor of K sequences of `frames` frames.
    pub fn new(
        inner: &'a P,
        known: &'a [f32],
        known_frames: usize,
        frames: usize,
        dim: usize,
    ) -> Result<Self> {
        let sample_len = frames * dim;
        let samples = inner.state_len().checked_div(sample_len).unwrap_or(0);
        if samples == 0
            || samples * sample_len != inner.state_len()
            || known_frames > frames
            || known.len() != samples * known_frames * dim
        {
            return Err(DiffusionError::Shape(format!(
                "known frames: {} values for {known_frames} of {frames} frames of {dim} values \
                 in a state of {}",
                known.len(),
                inner.state_len()
            )));
        }
        Ok(Self {
            inner,
            known,
            known_len: known_frames * dim,
            sample_len,
        })
    }
}

impl<P: Predictor> Predictor for Continuation<'_, P> {
    fn state_len(&self) -> usize {
        self.inner.state_len()
    }

    fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>> {
        let mut x0 = self.inner.x0(x, t)?;
        if self.known_len > 0 {
            for (sample, known) in x0
                .chunks_exact_mut(self.sample_len)
                .zip(self.known.chunks_exact(self.known_len))
            {
                sample[..self.known_len].copy_from_slice(known);
            }
        }
        Ok(x0)
    }
}

/// Runs the configured sampler from seeded noise; returns x0 [K, N, d] in the model's
/// (normalised) space. `progress(done, total)` after every network call.
pub fn run_sampler(
    denoiser: &impl Predictor,
    schedule: &CosineSchedule,
    config: &SampleConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<f32>> {
    let len = denoiser.state_len();
    let mut rng = SeededRng::new(config.seed);
    let mut x = rng.normal_vec(len, 1.0);
    match config.sampler {
        SamplerKind::Ddpm => {
            let total = schedule.timesteps();
            for (done, t) in (0..total).rev().enumerate() {
                let x0 = denoiser.x0(&x, t)?;
                let (a, b) = (
                    schedule.posterior_coef_x0[t] as f32,
                    schedule.posterior_coef_xt[t] as f32,
                );
                let sigma = schedule.posterior_variance[t].sqrt() as f32;
                for (xi, &x0i) in x.iter_mut().zip(&x0) {
                    *xi = a * x0i + b * *xi;
                }
                if t > 0 {
                    for xi in x.iter_mut() {
                        *xi += sigma * rng.normal() as f32;
                    }
                }
                progress(done + 1, total);
            }
            Ok(x)
        }
        SamplerKind::Ddim => strided(
            denoiser,
            schedule,
            config.steps,
            x,
            progress,
            |x, x0, abar, abar_next| {
                let sigma = config.eta
                    * ((1.0 - abar / abar_next) * (1.0 - abar_next) / (1.0 - abar)).sqrt();
                let c = (1.0 - abar_next - sigma * sigma).max(0.0).sqrt();
                let (sa, sb) = (abar.sqrt(), (1.0 - abar).sqrt());
                for (xi, &x0i) in x.iter_mut().zip(&x0) {
                    let eps = (*xi as f64 - sa * x0i as f64) / sb;
                    let mut v = abar_next.sqrt() * x0i as f64 + c * eps;
                    if sigma > 0.0 {
                        v += sigma * rng.normal();
                    }
                    *xi = v as f32;
                }
            },
        ),
        SamplerKind::Dpm => {
            let lambda = |abar: f64| 0.5 * (abar / (1.0 - abar)).ln();
            let mut previous: Option<(Vec<f32>, f64)> = None;
            strided(
                denoiser,
                schedule,
                config.steps,
                x,
                progress,
                |x, x0, abar, abar_next| {
                    let h = lambda(abar_next) - lambda(abar);
                    let ratio = ((1.0 - abar_next) / (1.0 - abar)).sqrt();
                    let gain = abar_next.sqrt() * (1.0 - (-h).exp());
                    match &previous {
                        // First step: first order (DDIM with eta = 0).
                        None => {
                            for (xi, &d) in x.iter_mut().zip(&x0) {
                                *xi = (ratio * *xi as f64 + gain * d as f64) as f32;
                            }
                        }
                        // Multistep second order: D = (1 + 1/2r) x0_i - (1/2r) x0_{i-1}.
                        Some((x0_prev, h_prev)) => {
                            let r = h_prev / h;
                            let (c0, c1) = (1.0 + 0.5 / r, 0.5 / r);
                            for ((xi, &d), &dp) in x.iter_mut().zip(&x0).zip(x0_prev) {
                                let d2 = c0 * d as f64 - c1 * dp as f64;
                                *xi = (ratio * *xi as f64 + gain * d2) as f32;
                            }
                        }
                    }
                    previous = Some((x0, h));
                },
            )
        }
    }
}

/// The loop of the few-step samplers: over `schedule.strided(steps)`, predict x0 at t, then
/// `update(x, x0, abar_t, abar_next)`; the last pair steps to the clean data, i.e. x0 itself.
fn strided(
    denoiser: &impl Predictor,
    schedule: &CosineSchedule,
    steps: usize,
    mut x: Vec<f32>,
    progress: &mut dyn FnMut(usize, usize),
    mut update: impl FnMut(&mut [f32], Vec<f32>, f64, f64),
) -> Result<Vec<f32>> {
    let pairs = schedule.strided(steps);
    for (done, &(t, next)) in pairs.iter().enumerate() {
        let x0 = denoiser.x0(&x, t as usize)?;
        progress(done + 1, pairs.len());
        if next < 0 {
            return Ok(x0);
        }
        update(&mut x, x0, schedule.alpha_bar(t), schedule.alpha_bar(next));
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_the_sequence_with_the_requested_overlap() {
        assert_eq!(windows(100, 240, 48), vec![Window { start: 0, len: 100 }]);
        let ws = windows(500, 240, 48);
        assert_eq!(
            ws,
            vec![
                Window { start: 0, len: 240 },
                Window {
                    start: 130,
                    len: 240
                },
                Window {
                    start: 260,
                    len: 240
                },
            ]
        );
        for pair in ws.windows(2) {
            assert!(pair[0].start + pair[0].len >= pair[1].start + 48);
        }
        // Weights: full at the sequence ends, positive everywhere, ramped at inner edges.
        let first = blend_weights(ws[0], 500, 48);
        assert_eq!(first[0], 1.0);
        assert!(first[239] > 0.0 && first[239] < 0.05);
        let last = blend_weights(ws[2], 500, 48);
        assert_eq!(last[239], 1.0);
        assert!(last[0] < 0.05);
    }

    /// Data x0 ~ N(mu, s^2) in every value: x0_hat (the posterior mean) is affine in x_t, and
    /// the probability-flow ODE keeps each value's standard score, so the deterministic
    /// samplers' exact answer is known in closed form.
    struct Gaussian {
        mu: f64,
        s: f64,
        schedule: CosineSchedule,
        len: usize,
    }

    impl Gaussian {
        fn mean(&self, x: f64, t: i64) -> f64 {
            let (a, v) = (self.schedule.alpha_bar(t), self.s * self.s);
            (v * a.sqrt() * x + (1.0 - a) * self.mu) / (a * v + 1.0 - a)
        }

        /// What an exact ODE solver returns from `noise` at T-1: the ODE's state at the last
        /// timestep a `steps`-step sampler evaluates, then x0_hat there.
        fn exact(&self, noise: f64, steps: usize) -> f64 {
            let v = self.s * self.s;
            let spread = |a: f64| (a * v + 1.0 - a).sqrt();
            let t_max = self.schedule.timesteps() as i64 - 1;
            let a = self.schedule.alpha_bar(t_max);
            let z = (noise - self.mu * a.sqrt()) / spread(a);
            let t_last = self.schedule.strided(steps).last().expect("a step").0;
            let a = self.schedule.alpha_bar(t_last);
            self.mean(self.mu * a.sqrt() + spread(a) * z, t_last)
        }
    }

    impl Predictor for Gaussian {
        fn state_len(&self) -> usize {
            self.len
        }

        fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>> {
            Ok(x.iter()
                .map(|&v| self.mean(v as f64, t as i64) as f32)
                .collect())
        }
    }

    #[test]
    fn dpm_solver_starts_as_ddim_and_converges_faster_to_the_exact_ode_solution() {
        let schedule = CosineSchedule::new(&crate::config::ScheduleConfig::default());
        let data = Gaussian {
            mu: 0.5,
            s: 0.3,
            schedule: schedule.clone(),
            len: 64,
        };
        let seed = 7;
        let noise = SeededRng::new(seed).normal_vec(data.len, 1.0);
        let sample = |sampler, steps| {
            let config = SampleConfig {
                sampler,
                steps,
                eta: 0.0,
                seed,
                ..SampleConfig::default()
            };
            run_sampler(&data, &schedule, &config, &mut |_, _| {}).unwrap()
        };
        let error = |sampler, steps| {
            sample(sampler, steps)
                .iter()
                .zip(&noise)
                .map(|(&x, &n)| (x as f64 - data.exact(n as f64, steps)).abs())
                .fold(0.0f64, f64::max)
        };

        // Two network calls, one update: DPM-Solver++'s first step is DDIM's with eta 0.
        let (ddim, dpm) = (sample(SamplerKind::Ddim, 2), sample(SamplerKind::Dpm, 2));
        let first = ddim.iter().zip(&dpm).map(|(a, b)| (a - b).abs());
        assert!(first.fold(0.0f32, f32::max) < 1e-6);

        // Doubling the steps halves DDIM's error (first order); DPM-Solver++(2M)'s falls by
        // 2.5-3 (second order but for its first, first-order step from T-1) and stays 4-12x
        // below DDIM's (measured 2.6e-2 / 6.7e-3 at 50 steps ... 4.1e-3 / 3.4e-4 at 400).
        let steps = [50, 100, 200, 400];
        let ddim: Vec<f64> = steps.iter().map(|&n| error(SamplerKind::Ddim, n)).collect();
        let dpm: Vec<f64> = steps.iter().map(|&n| error(SamplerKind::Dpm, n)).collect();
        let show = |e: &[f64]| e.iter().map(|v| format!("{v:.1e}")).collect::<Vec<_>>();
        println!(
            "steps {steps:?}: DDIM errors {:?}, DPM-Solver++ errors {:?}",
            show(&ddim),
            show(&dpm)
        );
        for i in 0..steps.len() - 1 {
            let (rd, rp) = (ddim[i] / ddim[i + 1], dpm[i] / dpm[i + 1]);
            assert!((1.6..2.2).contains(&rd), "DDIM error ratio {rd}");
            assert!(rp > 2.3, "DPM-Solver++ error ratio {rp}");
        }
        for (d, p) in ddim.iter().zip(&dpm) {
            assert!(p * 3.5 < *d, "DPM-Solver++ {p} vs DDIM {d}");
        }
        assert!(dpm[3] < 5e-4, "{}", dpm[3]);
    }

    /// Records the state each call sees at its timestep.
    struct Recording<'a> {
        inner: &'a Gaussian,
        seen: std::cell::RefCell<Vec<(usize, Vec<f32>)>>,
    }

    impl Predictor for Recording<'_> {
        fn state_len(&self) -> usize {
            self.inner.state_len()
        }

        fn x0(&self, x: &[f32], t: usize) -> Result<Vec<f32>> {
            self.seen.borrow_mut().push((t, x.to_vec()));
            self.inner.x0(x, t)
        }
    }

    #[test]
    fn a_continuation_carries_its_known_frames_along_the_forward_process() {
        let schedule = CosineSchedule::new(&crate::config::ScheduleConfig::default());
        // Two sequences of 6 frames of 4 values; the first 2 frames of each are known.
        let (samples, frames, dim, known_frames) = (2, 6, 4, 2);
        let data = Gaussian {
            mu: 0.5,
            s: 0.3,
            schedule: schedule.clone(),
            len: samples * frames * dim,
        };
        let known: Vec<f32> = (0..samples * known_frames * dim)
            .map(|i| -1.0 + 0.1 * i as f32)
            .collect();
        for sampler in [SamplerKind::Ddim, SamplerKind::Dpm] {
            let config = SampleConfig {
                sampler,
                steps: 20,
                eta: 0.0,
                seed: 3,
                ..SampleConfig::default()
            };
            let noise = SeededRng::new(config.seed).normal_vec(data.len, 1.0);
            let recording = Recording {
                inner: &data,
                seen: Default::default(),
            };
            let continued = Continuation::new(&recording, &known, known_frames, frames, dim)
                .expect("consistent shapes");
            let x0 = run_sampler(&continued, &schedule, &config, &mut |_, _| {}).unwrap();
            let seen = recording.seen.borrow();
            assert_eq!(seen.len(), 20);
            // At every step the known values are sqrt(abar) x0 + sqrt(1 - abar) eps with the
            // initial noise eps: the state the forward process gives them.
            let (prefix, sequence) = (known_frames * dim, frames * dim);
            for (t, x) in seen.iter() {
                let abar = schedule.alpha_bar(*t as i64);
                for s in 0..samples {
                    for i in 0..prefix {
                        let (k, at) = (known[s * prefix + i] as f64, s * sequence + i);
                        let expected = abar.sqrt() * k + (1.0 - abar).sqrt() * noise[at] as f64;
                        let error = (x[at] as f64 - expected).abs();
                        assert!(error < 1e-4, "{sampler:?} t {t}: {} vs {expected}", x[at]);
                    }
                }
            }
            for s in 0..samples {
                let got = &x0[s * sequence..s * sequence + prefix];
                assert_eq!(got, &known[s * prefix..(s + 1) * prefix]);
            }
        }
        // Shapes that do not add up are refused.
        assert!(Continuation::new(&data, &known[1..], known_frames, frames, dim).is_err());
        assert!(Continuation::new(&data, &known, frames + 1, frames, dim).is_err());
    }
}
