//! The cosine noise schedule (paper Eq. 3; Nichol & Dhariwal 2021), computed in f64.
//!
//! ```text
//! abar(k) = cos^2((k / T + s) / (1 + s) * pi / 2) / abar_raw(0),   k = 0..T
//! beta_t  = min(1 - abar(t + 1) / abar(t), max_beta),              t = 0..T-1
//! ```
//! `alphas_cumprod[t]` is the product of `1 - beta` up to and including t; index -1 means the
//! clean data (alpha-bar 1).

use crate::config::ScheduleConfig;

#[derive(Debug, Clone)]
pub struct CosineSchedule {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
    /// Posterior q(x_{t-1} | x_t, x_0) = N(coef_x0 * x_0 + coef_xt * x_t, variance).
    pub posterior_coef_x0: Vec<f64>,
    pub posterior_coef_xt: Vec<f64>,
    pub posterior_variance: Vec<f64>,
}

impl CosineSchedule {
    pub fn new(config: &ScheduleConfig) -> Self {
        let t_max = config.timesteps;
        let s = config.cosine_s;
        let f = |k: usize| {
            let x = (k as f64 / t_max as f64 + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2;
            x.cos().powi(2)
        };
        let betas: Vec<f64> = (0..t_max)
            .map(|t| (1.0 - f(t + 1) / f(t)).clamp(0.0, config.max_beta))
            .collect();
        let mut alphas_cumprod = Vec::with_capacity(t_max);
        let mut acc = 1.0;
        for &b in &betas {
            acc *= 1.0 - b;
            alphas_cumprod.push(acc);
        }
        let mut coef_x0 = Vec::with_capacity(t_max);
        let mut coef_xt = Vec::with_capacity(t_max);
        let mut variance = Vec::with_capacity(t_max);
        for t in 0..t_max {
            let abar = alphas_cumprod[t];
            let abar_prev = if t == 0 { 1.0 } else { alphas_cumprod[t - 1] };
            let beta = betas[t];
            coef_x0.push(beta * abar_prev.sqrt() / (1.0 - abar));
            coef_xt.push((1.0 - abar_prev) * (1.0 - beta).sqrt() / (1.0 - abar));
            variance.push(beta * (1.0 - abar_prev) / (1.0 - abar));
        }
        Self {
            betas,
            alphas_cumprod,
            posterior_coef_x0: coef_x0,
            posterior_coef_xt: coef_xt,
            posterior_variance: variance,
        }
    }

    pub fn timesteps(&self) -> usize {
        self.betas.len()
    }

    /// alpha-bar at `t`, with t = -1 the clean data.
    pub fn alpha_bar(&self, t: i64) -> f64 {
        if t < 0 {
            1.0
        } else {
            self.alphas_cumprod[t as usize]
        }
    }

    /// x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps (forward process, Eq. 2).
    pub fn noise(&self, x0: &[f32], eps: &[f32], t: usize, out: &mut [f32]) {
        let a = self.alphas_cumprod[t].sqrt() as f32;
        let b = (1.0 - self.alphas_cumprod[t]).sqrt() as f32;
        for ((o, &x), &e) in out.iter_mut().zip(x0).zip(eps) {
            *o = a * x + b * e;
        }
    }

    /// The network calls of a `steps`-step sampler: `steps` original timesteps from T-1 down,
    /// evenly spaced (EDGE's `linspace(-1, T-1, steps + 1)`, truncated), each paired with the
    /// timestep it steps to; the last pair steps to -1, the clean data.
    pub fn strided(&self, steps: usize) -> Vec<(i64, i64)> {
        let t_max = self.timesteps() as f64;
        let steps = steps.clamp(1, self.timesteps());
        let grid: Vec<i64> = (0..=steps)
            .map(|i| (-1.0 + (t_max) * i as f64 / steps as f64).trunc() as i64)
            .rev()
            .collect();
        grid.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule() -> CosineSchedule {
        CosineSchedule::new(&ScheduleConfig::default())
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Reference values: the formula in exact arithmetic (mpmath, 30 digits), rounded to 12.
    #[test]
    fn schedule_matches_the_reference_table() {
        let s = schedule();
        let reference: [(usize, f64, f64); 7] = [
            (0, 4.12842248218e-5, 0.999958715775),
            (19, 1.33634446074e-4, 0.998252486466),
            (99, 5.26904808857e-4, 0.972092737114),
            (499, 3.14588623048e-3, 0.493843590441),
            (899, 1.95441798072e-2, 2.40917241401e-2),
            (998, 0.749999392901, 2.42876690703e-6),
            (999, 0.999, 2.42876690703e-9),
        ];
        for (t, beta, abar) in reference {
            assert!(
                rel(s.betas[t], beta) <= 1e-6,
                "beta_{t} {} vs {beta}",
                s.betas[t]
            );
            assert!(
                rel(s.alphas_cumprod[t], abar) <= 1e-6,
                "abar_{t} {} vs {abar}",
                s.alphas_cumprod[t]
            );
        }
        // Only the last beta is clipped; three exceed 0.5.
        assert_eq!(s.betas.iter().filter(|&&b| b >= 0.999).count(), 1);
        assert_eq!(s.betas.iter().filter(|&&b| b > 0.5).count(), 3);
    }

    #[test]
    fn posterior_matches_the_reference_table() {
        let s = schedule();
        assert_eq!(s.posterior_variance[0], 0.0);
        assert!(rel(s.posterior_variance[1], 2.17894961457e-5) <= 1e-6);
        assert!(rel(s.posterior_variance[999], 0.998997576088) <= 1e-6);
        // The posterior mean of x_0 = x_t = x is x itself at t = 0 (nothing left to denoise).
        assert!(rel(s.posterior_coef_x0[0], 1.0) <= 1e-12);
        assert!(s.posterior_coef_xt[0].abs() <= 1e-12);
        // Posterior mean of a constant signal with x_t on the forward mean: coefficients
        // reproduce sqrt(abar_{t-1}) when x_t = sqrt(abar_t) (no noise).
        for t in [1usize, 10, 500, 998] {
            let mean = s.posterior_coef_x0[t] + s.posterior_coef_xt[t] * s.alphas_cumprod[t].sqrt();
            assert!(rel(mean, s.alphas_cumprod[t - 1].sqrt()) <= 1e-9, "t = {t}");
        }
    }

    #[test]
    fn strided_timesteps_follow_edge() {
        let s = schedule();
        let pairs = s.strided(50);
        assert_eq!(pairs.len(), 50);
        assert_eq!(pairs[0], (999, 979));
        assert_eq!(pairs[1], (979, 959));
        assert_eq!(pairs[49], (19, -1));
        let full = s.strided(1000);
        assert_eq!(full[0], (999, 998));
        assert_eq!(full[999], (0, -1));
    }
}
