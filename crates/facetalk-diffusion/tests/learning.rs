//! The diffusion model learns a synthetic audio-to-expression task.
//!
//! Audio features are smooth random signals. Expression codes have two kinds of dimensions:
//! audio-driven ones, a fixed nonlinear function of the same frame's features (the mouth), and
//! audio-independent blink-like pulses at random times (the eyes). After training, on held-out
//! audio, the audio-driven dimensions must follow the truth (correlation >= 0.8) and agree
//! across seeds, the independent ones must differ across seeds (diversity, paper Eq. 20), and
//! the fast samplers must reach DDPM-1000's correlation within 0.05.

use std::time::Instant;

use burn::prelude::*;
use facetalk_diffusion::{
    Checkpoint, DenoiserConfig, DiffusionConfig, DiffusionModel, SampleConfig, SamplerKind,
    Sequence, TrainConfig, TrainData, Trainer, train_run,
};
use facetalk_tensor::{HostTensor, SeededRng};

const AUDIO_DIM: usize = 8;
const DRIVEN: usize = 3;
const PULSES: usize = 2;
const EXPRESSION_DIM: usize = DRIVEN + PULSES;

/// Smooth features: per dimension, two sinusoids of random frequency and phase.
fn audio_features(rng: &mut SeededRng, frames: usize) -> Vec<f32> {
    let waves: Vec<[f64; 4]> = (0..AUDIO_DIM * 2)
        .map(|_| {
            [
                0.03 + 0.12 * rng.uniform(),
                std::f64::consts::TAU * rng.uniform(),
                0.5 + rng.uniform(),
                0.0,
            ]
        })
        .collect();
    let mut out = Vec::with_capacity(frames * AUDIO_DIM);
    for t in 0..frames {
        for k in 0..AUDIO_DIM {
            let v: f64 = waves[2 * k..2 * k + 2]
                .iter()
                .map(|w| w[2] * (std::f64::consts::TAU * w[0] * t as f64 + w[1]).sin())
                .sum();
            out.push(v as f32);
        }
    }
    out
}

/// The audio-driven part of the codes: tanh of a fixed mix of the frame's features.
fn driven(audio: &[f32], mix: &[f32]) -> Vec<f32> {
    audio
        .chunks_exact(AUDIO_DIM)
        .flat_map(|f| {
            (0..DRIVEN).map(move |j| {
                let s: f32 = (0..AUDIO_DIM).map(|k| mix[j * AUDIO_DIM + k] * f[k]).sum();
                s.tanh()
            })
        })
        .collect()
}

/// Blink-like pulses: bumps of width ~2 frames at random times, independent of the audio.
fn pulses(rng: &mut SeededRng, frames: usize) -> Vec<Vec<f32>> {
    (0..PULSES)
        .map(|_| {
            let mut v = vec![0.0f32; frames];
            let mut t = rng.uniform() * 30.0;
            while t < frames as f64 {
                for (i, x) in v.iter_mut().enumerate() {
                    let z = (i as f64 - t) / 2.0;
                    *x += (1.5 * (-z * z).exp()) as f32;
                }
                t += 20.0 + 30.0 * rng.uniform();
            }
            v
        })
        .collect()
}

fn sequence(rng: &mut SeededRng, mix: &[f32], frames: usize, name: String) -> Sequence {
    let audio = audio_features(rng, frames);
    let mouth = driven(&audio, mix);
    let eyes = pulses(rng, frames);
    let mut codes = Vec::with_capacity(frames * EXPRESSION_DIM);
    for t in 0..frames {
        codes.extend_from_slice(&mouth[t * DRIVEN..(t + 1) * DRIVEN]);
        codes.extend(eyes.iter().map(|e| e[t]));
    }
    Sequence {
        name,
        codes: HostTensor::new(vec![frames, EXPRESSION_DIM], codes),
        audio: HostTensor::new(vec![frames, AUDIO_DIM], audio),
    }
}

fn dataset() -> TrainData {
    let mut rng = SeededRng::new(11);
    let mix: Vec<f32> = rng.normal_vec(DRIVEN * AUDIO_DIM, 0.45);
    let train = (0..48)
        .map(|i| sequence(&mut rng, &mix, 96, format!("train{i}")))
        .collect();
    let validation = (0..4)
        .map(|i| sequence(&mut rng, &mix, 120, format!("held-out{i}")))
        .collect();
    TrainData {
        train,
        validation,
        head_model: None,
        fps: Some(24.0),
        audio_encoder: None,
    }
}

fn config(steps: usize) -> DiffusionConfig {
    DiffusionConfig {
        model: DenoiserConfig {
            expression_dim: EXPRESSION_DIM,
            audio_dim: AUDIO_DIM,
            d_model: 64,
            n_layers: 2,
            n_heads: 4,
            d_ff: 128,
            dropout: 0.0,
            alibi_period: 1,
            alignment_mask: true,
        },
        training: TrainConfig {
            batch_size: 16,
            steps,
            learning_rate: 1e-3,
            ema_decay: 0.995,
            checkpoint_every: 250,
            log_every: 50,
            ..TrainConfig::default()
        },
        ..DiffusionConfig::default()
    }
}

/// Pearson correlation of the given dimensions of two [N, d] sequences.
fn correlation(a: &[f32], b: &[f32], dims: std::ops::Range<usize>) -> f64 {
    let pick = |v: &[f32]| -> Vec<f64> {
        v.chunks_exact(EXPRESSION_DIM)
            .flat_map(|row| row[dims.clone()].iter().map(|&x| x as f64))
            .collect()
    };
    let (x, y) = (pick(a), pick(b));
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let cov: f64 = x.iter().zip(&y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt().max(1e-12)
}

/// Paper Eq. 20 on the given dimensions, per frame: mean over frames and ordered pairs of
/// samples of the L2 distance between the samples' codes.
fn diversity(samples: &[HostTensor], dims: std::ops::Range<usize>) -> f64 {
    let k = samples.len();
    let frames = samples[0].shape[0];
    let mut total = 0.0;
    for j in 0..k {
        for l in 0..k {
            if j == l {
                continue;
            }
            for t in 0..frames {
                let d2: f64 = dims
                    .clone()
                    .map(|c| {
                        let i = t * EXPRESSION_DIM + c;
                        (samples[j].data[i] as f64 - samples[l].data[i] as f64).powi(2)
                    })
                    .sum();
                total += d2.sqrt();
            }
        }
    }
    total / (frames * k) as f64
}

struct Scores {
    correlation: f64,
    driven_diversity: f64,
    pulse_diversity: f64,
}

fn evaluate(model: &DiffusionModel, data: &TrainData, sampling: &SampleConfig) -> Scores {
    let device = Device::flex();
    let mut corr = Vec::new();
    let (mut dd, mut dp) = (0.0, 0.0);
    for s in &data.validation {
        let samples = model
            .sample(&s.audio, 3, sampling, &device, &mut |_, _| {})
            .expect("sampling");
        for x in &samples {
            corr.push(correlation(&x.data, &s.codes.data, 0..DRIVEN));
        }
        dd += diversity(&samples, 0..DRIVEN);
        dp += diversity(&samples, DRIVEN..EXPRESSION_DIM);
    }
    let n = data.validation.len() as f64;
    Scores {
        correlation: corr.iter().sum::<f64>() / corr.len() as f64,
        driven_diversity: dd / n,
        pulse_diversity: dp / n,
    }
}

#[test]
fn learns_audio_driven_motion_and_keeps_independent_motion_diverse() {
    let data = dataset();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex().autodiff();
    let started = Instant::now();
    let mut first_validation = None;
    let trainer = train_run(dir.path(), config(1500), &data, &device, &mut |e| {
        if let facetalk_diffusion::TrainEvent::Validation { ema_loss, .. } = e {
            first_validation.get_or_insert(*ema_loss);
        }
    })
    .expect("training");
    let train_s = started.elapsed().as_secs_f64();
    let start_loss = Trainer::new(config(1), &data, &device)
        .unwrap()
        .validation_loss(&data.validation, false)
        .unwrap()
        .unwrap();
    let end_loss = trainer
        .validation_loss(&data.validation, true)
        .unwrap()
        .unwrap();
    let log = std::fs::read_to_string(dir.path().join("loss.csv")).unwrap();
    assert!(log.starts_with("step,train_loss,validation_loss,validation_loss_ema,seconds\n"));
    assert_eq!(log.lines().count(), 1 + 1500 / 50);

    let model = DiffusionModel::load(dir.path().join("checkpoint.safetensors"), &Device::flex())
        .expect("checkpoint loads");
    assert_eq!(model.step, 1500);
    let run = |sampler, steps| {
        let t = Instant::now();
        let s = evaluate(
            &model,
            &data,
            &SampleConfig {
                sampler,
                steps,
                ..SampleConfig::default()
            },
        );
        (s, t.elapsed().as_secs_f64())
    };
    let (ddpm, ddpm_s) = run(SamplerKind::Ddpm, 1000);
    let (ddim, ddim_s) = run(SamplerKind::Ddim, 50);
    let (dpm, dpm_s) = run(SamplerKind::Dpm, 20);
    // The held-out sequences (120 frames) again, in 48-frame windows overlapping by 16.
    let windowed = evaluate(
        &model,
        &data,
        &SampleConfig {
            window_frames: 48,
            overlap_frames: 16,
            ..SampleConfig::default()
        },
    );
    eprintln!(
        "training {train_s:.0} s; validation loss {start_loss:.4} -> {end_loss:.4} (EMA)\n\
         correlation of audio-driven dims: DDPM-1000 {:.3} ({ddpm_s:.1} s), DDIM-50 {:.3} \
         ({ddim_s:.1} s), DPM-Solver++-20 {:.3} ({dpm_s:.1} s)\n\
         DDIM-50 in 48-frame windows {:.3}\n\
         diversity (Eq. 20) audio-driven / pulses: DDPM {:.3} / {:.3}, DDIM {:.3} / {:.3}, \
         DPM {:.3} / {:.3}",
        ddpm.correlation,
        ddim.correlation,
        dpm.correlation,
        windowed.correlation,
        ddpm.driven_diversity,
        ddpm.pulse_diversity,
        ddim.driven_diversity,
        ddim.pulse_diversity,
        dpm.driven_diversity,
        dpm.pulse_diversity,
    );
    assert!(end_loss < 0.3 * start_loss, "{start_loss} -> {end_loss}");
    assert!(
        ddpm.correlation >= 0.8,
        "DDPM correlation {}",
        ddpm.correlation
    );
    for (name, s) in [
        ("DDIM-50", &ddim),
        ("DPM-Solver++-20", &dpm),
        ("windowed DDIM-50", &windowed),
    ] {
        assert!(
            s.correlation >= ddpm.correlation - 0.05,
            "{name} correlation {} vs DDPM {}",
            s.correlation,
            ddpm.correlation
        );
    }
    for s in [&ddpm, &ddim, &dpm] {
        assert!(s.pulse_diversity > 0.2, "pulses must differ across seeds");
        assert!(
            s.driven_diversity < 0.5 * s.pulse_diversity,
            "audio-driven dims must agree across seeds: {} vs {}",
            s.driven_diversity,
            s.pulse_diversity
        );
    }

    // Guidance (Eq. 10): with the same noise, w = 0 is the unconditional model and w > 1
    // moves the samples further along the audio's direction than the conditional model does.
    let draws = |guidance: f64| -> Vec<HostTensor> {
        let sampling = SampleConfig {
            guidance,
            ..SampleConfig::default()
        };
        data.validation
            .iter()
            .flat_map(|s| {
                model
                    .sample(&s.audio, 3, &sampling, &Device::flex(), &mut |_, _| {})
                    .expect("sampling")
            })
            .collect()
    };
    let unconditional = draws(0.0);
    let audio_effect = |samples: &[HostTensor]| {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (x, u) in samples.iter().zip(&unconditional) {
            for (row_x, row_u) in x
                .data
                .chunks(EXPRESSION_DIM)
                .zip(u.data.chunks(EXPRESSION_DIM))
            {
                for d in 0..DRIVEN {
                    sum += ((row_x[d] - row_u[d]) as f64).powi(2);
                    n += 1;
                }
            }
        }
        (sum / n as f64).sqrt()
    };
    // Per sequence, how much its three samples disagree on the audio-driven dims.
    let agreement = |samples: &[HostTensor]| {
        samples
            .chunks(3)
            .map(|draws| diversity(draws, 0..DRIVEN))
            .sum::<f64>()
            / data.validation.len() as f64
    };
    let (conditional, guided) = (draws(1.0), draws(2.0));
    let (effect_1, effect_2) = (audio_effect(&conditional), audio_effect(&guided));
    let (spread_1, spread_2) = (agreement(&conditional), agreement(&guided));
    eprintln!(
        "audio-driven dims, w = 1 / w = 2: RMS distance from the w = 0 samples {effect_1:.3} / \
         {effect_2:.3}, diversity (Eq. 20) {spread_1:.3} / {spread_2:.3}"
    );
    assert!(
        effect_1 > 0.05,
        "the conditional model follows the audio: {effect_1}"
    );
    // The model already follows the audio closely here (correlation 0.998), so guidance has
    // little to add: measured 0.941 -> 0.963, diversity 0.132 -> 0.131.
    assert!(
        effect_2 > 1.01 * effect_1 && spread_2 <= spread_1,
        "w = 2 moves further from the unconditional samples, and they do not spread more"
    );
    let _ = Checkpoint::load(dir.path().join("checkpoint.safetensors")).unwrap();
}
