//! What real recordings do to speech and a synthesiser never does, applied to training clips
//! (`[training.augmentation]` of `configs/encoder.toml`): room reverberation, the telephone
//! band, additive noise at a drawn SNR, G.711 mu-law quantisation, clipping. Each happens to a
//! clip with its own probability; the clip is normalised again afterwards, as the inference
//! path normalises the recording it is given. All off by default.

use facetalk_tensor::SeededRng;
use serde::{Deserialize, Serialize};

use super::model::normalize_waveform;

/// Probabilities and ranges of each augmentation (ranges drawn uniformly per clip).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augmentation {
    /// Room reverberation: the clip convolved with an exponentially decaying noise impulse
    /// response whose RT60 (s) is drawn from `reverb_rt60_s`, mixed with the dry clip.
    pub reverb: f64,
    pub reverb_rt60_s: [f64; 2],
    /// The telephone band: second-order high-pass at 300 Hz and low-pass at 3400 Hz.
    pub telephone: f64,
    /// White noise at an SNR (dB) drawn from `noise_snr_db`.
    pub noise: f64,
    pub noise_snr_db: [f64; 2],
    /// G.711 mu-law: 8 bits a sample, as telephone prompts are stored.
    pub mu_law: f64,
    /// Clipping at a fraction of the clip's peak drawn from `clip_level` (an overdriven input).
    pub clipping: f64,
    pub clip_level: [f64; 2],
}

impl Default for Augmentation {
    fn default() -> Self {
        Self {
            reverb: 0.0,
            reverb_rt60_s: [0.2, 0.8],
            telephone: 0.0,
            noise: 0.0,
            noise_snr_db: [5.0, 30.0],
            mu_law: 0.0,
            clipping: 0.0,
            clip_level: [0.3, 0.8],
        }
    }
}

const RATE: f64 = 16_000.0;

impl Augmentation {
    /// Whether no augmentation ever happens.
    pub fn is_off(&self) -> bool {
        [
            self.reverb,
            self.telephone,
            self.noise,
            self.mu_law,
            self.clipping,
        ]
        .iter()
        .all(|&p| p <= 0.0)
    }

    pub fn validate(&self) -> Result<(), String> {
        let probabilities = [
            ("reverb", self.reverb),
            ("telephone", self.telephone),
            ("noise", self.noise),
            ("mu_law", self.mu_law),
            ("clipping", self.clipping),
        ];
        if let Some((name, p)) = probabilities.iter().find(|(_, p)| !(0.0..=1.0).contains(p)) {
            return Err(format!("augmentation.{name} = {p} is not a probability"));
        }
        let ranges = [
            ("reverb_rt60_s", self.reverb_rt60_s, 0.01, 5.0),
            ("noise_snr_db", self.noise_snr_db, -20.0, 80.0),
            ("clip_level", self.clip_level, 0.01, 1.0),
        ];
        for (name, [lo, hi], min, max) in ranges {
            if !(min <= lo && lo <= hi && hi <= max) {
                return Err(format!(
                    "augmentation.{name} = [{lo}, {hi}]: expected {min} <= low <= high <= {max}"
                ));
            }
        }
        Ok(())
    }

    /// `clip` (16 kHz) augmented with draws from `rng`, then normalised.
    pub fn apply(&self, clip: &[f32], rng: &mut SeededRng) -> Vec<f32> {
        let mut x = clip.to_vec();
        let mut happens = |p: f64| p > 0.0 && rng.uniform() < p;
        let reverb = happens(self.reverb);
        let telephone = happens(self.telephone);
        let noise = happens(self.noise);
        let mu_law = happens(self.mu_law);
        let clipping = happens(self.clipping);
        let draw = |rng: &mut SeededRng, [lo, hi]: [f64; 2]| lo + (hi - lo) * rng.uniform();
        if reverb {
            let rt60 = draw(rng, self.reverb_rt60_s);
            x = reverberate(&x, rt60, rng);
        }
        if telephone {
            x = biquad(&x, Biquad::high_pass(300.0));
            x = biquad(&x, Biquad::low_pass(3400.0));
        }
        if noise {
            let snr_db = draw(rng, self.noise_snr_db);
            let power = x.iter().map(|v| (v * v) as f64).sum::<f64>() / x.len().max(1) as f64;
            let std = (power / 10f64.powf(snr_db / 10.0)).sqrt();
            for v in &mut x {
                *v += (rng.normal() * std) as f32;
            }
        }
        if mu_law {
            x = mu_law_round_trip(&x);
        }
        if clipping {
            let peak = x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let level = peak * draw(rng, self.clip_level) as f32;
            for v in &mut x {
                *v = v.clamp(-level, level);
            }
        }
        normalize_waveform(&x)
    }
}

/// A Schroeder reverberator (four parallel feedback combs, two all-passes in series) whose
/// tail falls 60 dB in `rt60` seconds, mixed half wet. The comb delays (29.7-43.7 ms) are
/// scaled by a factor drawn per clip, so rooms differ in more than their decay.
fn reverberate(x: &[f32], rt60: f64, rng: &mut SeededRng) -> Vec<f32> {
    let size = 0.8 + 0.4 * rng.uniform();
    let combs = [0.0297, 0.0371, 0.0411, 0.0437].map(|d: f64| ((d * size * RATE) as usize).max(1));
    let mut wet = vec![0.0f32; x.len()];
    for d in combs {
        // Each pass through the loop is d samples: -60 dB after rt60 seconds.
        let g = 10f64.powf(-3.0 * d as f64 / (rt60 * RATE)) as f32;
        let mut y = vec![0.0f32; x.len()];
        for n in 0..x.len() {
            y[n] = x[n] + if n >= d { g * y[n - d] } else { 0.0 };
            wet[n] += 0.25 * y[n];
        }
    }
    for (d, g) in [(0.005, 0.7f32), (0.0017, 0.7)] {
        let d = ((d * RATE) as usize).max(1);
        let input = wet.clone();
        for n in 0..wet.len() {
            let delayed_in = if n >= d { input[n - d] } else { 0.0 };
            let delayed_out = if n >= d { wet[n - d] } else { 0.0 };
            wet[n] = -g * input[n] + delayed_in + g * delayed_out;
        }
    }
    let (dry_rms, wet_rms) = (rms(x), rms(&wet).max(1e-12));
    x.iter()
        .zip(&wet)
        .map(|(d, w)| 0.5 * d + 0.5 * w * dry_rms / wet_rms)
        .collect()
}

fn rms(x: &[f32]) -> f32 {
    (x.iter().map(|v| v * v).sum::<f32>() / x.len().max(1) as f32).sqrt()
}

/// A second-order section (RBJ cookbook, Q = 1/sqrt 2).
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    fn new(f0: f64, high: bool) -> Self {
        let w = std::f64::consts::TAU * f0 / RATE;
        let alpha = w.sin() / std::f64::consts::SQRT_2;
        let c = w.cos();
        let a0 = 1.0 + alpha;
        let b = if high {
            [(1.0 + c) / 2.0, -(1.0 + c), (1.0 + c) / 2.0]
        } else {
            [(1.0 - c) / 2.0, 1.0 - c, (1.0 - c) / 2.0]
        };
        Self {
            b: b.map(|v| v / a0),
            a: [-2.0 * c / a0, (1.0 - alpha) / a0],
        }
    }

    fn low_pass(f0: f64) -> Self {
        Self::new(f0, false)
    }

    fn high_pass(f0: f64) -> Self {
        Self::new(f0, true)
    }
}

fn biquad(x: &[f32], f: Biquad) -> Vec<f32> {
    let (mut x1, mut x2, mut y1, mut y2) = (0.0, 0.0, 0.0, 0.0);
    x.iter()
        .map(|&v| {
            let v = v as f64;
            let y = f.b[0] * v + f.b[1] * x1 + f.b[2] * x2 - f.a[0] * y1 - f.a[1] * y2;
            (x2, x1, y2, y1) = (x1, v, y1, y);
            y as f32
        })
        .collect()
}

/// Each sample through G.711 mu-law (mu = 255, 8 bits) and back, the clip's peak at full scale.
fn mu_law_round_trip(x: &[f32]) -> Vec<f32> {
    let peak = x.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    let mu = 255.0f32;
    x.iter()
        .map(|&v| {
            let s = v / peak;
            let y = s.signum() * (1.0 + mu * s.abs()).ln() / (1.0 + mu).ln();
            let q = (y * 127.0).round() / 127.0;
            q.signum() * ((1.0 + mu).powf(q.abs()) - 1.0) / mu * peak
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tone(hz: f64, n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (std::f64::consts::TAU * hz * i as f64 / RATE).sin() as f32)
            .collect()
    }

    #[test]
    fn off_draws_nothing_and_only_normalises() {
        let mut rng = SeededRng::new(1);
        let x = tone(440.0, 1600);
        let y = Augmentation::default().apply(&x, &mut rng);
        assert_eq!(y, normalize_waveform(&x));
        assert_eq!(rng.next_u64(), SeededRng::new(1).next_u64());
        assert!(Augmentation::default().is_off());
    }

    #[test]
    fn the_telephone_band_passes_speech_and_stops_the_rest() {
        let band = |hz: f64| {
            let x = tone(hz, 16_000);
            let y = biquad(
                &biquad(&x, Biquad::high_pass(300.0)),
                Biquad::low_pass(3400.0),
            );
            rms(&y[4000..]) / rms(&x[4000..])
        };
        assert!(band(1000.0) > 0.9, "{}", band(1000.0));
        // Second order: -12 dB an octave beyond each corner.
        assert!(band(100.0) < 0.15, "{}", band(100.0));
        assert!(band(7000.0) < 0.3, "{}", band(7000.0));
        assert!((band(300.0) - 0.707).abs() < 0.05, "{}", band(300.0));
    }

    #[test]
    fn noise_comes_at_the_drawn_snr() {
        let x = tone(500.0, 16_000);
        let a = Augmentation {
            noise: 1.0,
            noise_snr_db: [10.0, 10.0],
            ..Augmentation::default()
        };
        let y = a.apply(&x, &mut SeededRng::new(3));
        // Normalised: the clip is unit variance, the tone (0.707 rms) scaled with it.
        let clean = normalize_waveform(&x);
        let scale = rms(&y) / (1.0 + 0.1f32).sqrt();
        let residual: Vec<f32> = y.iter().zip(&clean).map(|(a, b)| a - b * scale).collect();
        let snr = 20.0 * (rms(&clean) * scale / rms(&residual)).log10();
        assert!((snr - 10.0).abs() < 0.5, "{snr}");
    }

    #[test]
    fn mu_law_keeps_8_bits_and_reverb_a_decaying_tail() {
        let x = tone(300.0, 1600);
        let y = mu_law_round_trip(&x);
        let levels: std::collections::BTreeSet<i32> =
            y.iter().map(|v| (v * 1e6).round() as i32).collect();
        assert!(levels.len() <= 255, "{}", levels.len());
        let err = y
            .iter()
            .zip(&x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 0.03, "{err}");
        // An impulse comes back with a tail that is 60 dB down after RT60 (0.3 s: 4800).
        let mut impulse = vec![0.0f32; 16_000];
        impulse[0] = 1.0;
        let r = reverberate(&impulse, 0.3, &mut SeededRng::new(5));
        let early = rms(&r[1..1600]);
        let at_rt60 = rms(&r[4000..5600]);
        let db = 20.0 * (at_rt60 / early).log10();
        assert!((-66.0..-40.0).contains(&db), "{db} dB");
    }

    #[test]
    fn bad_settings_are_named() {
        let a = Augmentation {
            noise: 1.5,
            ..Augmentation::default()
        };
        assert!(a.validate().unwrap_err().contains("augmentation.noise"));
        let b = Augmentation {
            noise_snr_db: [30.0, 5.0],
            ..Augmentation::default()
        };
        assert!(b.validate().unwrap_err().contains("noise_snr_db"));
    }
}
