//! Sampler and training-state invariants on small random models (no training needed).

use burn::prelude::*;
use facetalk_diffusion::sample::{GuidedDenoiser, run_sampler};
use facetalk_diffusion::{
    Checkpoint, CosineSchedule, DenoiserConfig, DiffusionConfig, DiffusionModel, SampleConfig,
    SamplerKind, Sequence, TrainConfig, TrainData, Trainer, train_run,
};
use facetalk_kernels::Precision;
use facetalk_tensor::{HostTensor, SeededRng};

fn small() -> DiffusionConfig {
    DiffusionConfig {
        model: DenoiserConfig {
            expression_dim: 4,
            audio_dim: 3,
            d_model: 16,
            n_layers: 2,
            n_heads: 2,
            d_ff: 32,
            dropout: 0.1,
            alibi_period: 1,
            alignment_mask: true,
        },
        training: TrainConfig {
            batch_size: 4,
            clip_frames: 12,
            steps: 40,
            learning_rate: 1e-3,
            checkpoint_every: 20,
            log_every: 5,
            ..TrainConfig::default()
        },
        ..DiffusionConfig::default()
    }
}

fn random_sequence(rng: &mut SeededRng, frames: usize, name: &str) -> Sequence {
    Sequence {
        name: name.into(),
        codes: HostTensor::new(vec![frames, 4], rng.normal_vec(frames * 4, 0.5)),
        audio: HostTensor::new(vec![frames, 3], rng.normal_vec(frames * 3, 1.0)),
    }
}

fn data() -> TrainData {
    let mut rng = SeededRng::new(4);
    TrainData {
        train: (0..5)
            .map(|i| random_sequence(&mut rng, 20 + i, "t"))
            .collect(),
        validation: vec![random_sequence(&mut rng, 30, "v")],
        head_model: Some("test head model".into()),
        fps: Some(24.0),
        audio_encoder: None,
    }
}

/// A small model with random weights, as a sampler sees it.
fn model() -> DiffusionModel {
    let trainer = Trainer::new(small(), &data(), &Device::flex().autodiff()).unwrap();
    DiffusionModel::from_checkpoint(&trainer.checkpoint(), &Device::flex()).unwrap()
}

fn audio(seed: u64, frames: usize) -> HostTensor {
    HostTensor::new(
        vec![frames, 3],
        SeededRng::new(seed).normal_vec(frames * 3, 1.0),
    )
}

fn sample(model: &DiffusionModel, audio: &HostTensor, config: &SampleConfig) -> Vec<HostTensor> {
    model
        .sample(audio, 2, config, &Device::flex(), &mut |_, _| {})
        .unwrap()
}

#[test]
fn same_seed_same_samples_and_other_seeds_differ() {
    let m = model();
    let a = audio(1, 30);
    for sampler in [SamplerKind::Ddpm, SamplerKind::Ddim, SamplerKind::Dpm] {
        let config = SampleConfig {
            sampler,
            steps: 10,
            eta: 1.0,
            guidance: 2.0,
            ..SampleConfig::default()
        };
        let first = sample(&m, &a, &config);
        assert_eq!(first, sample(&m, &a, &config), "{sampler:?}");
        assert_eq!(first[0].shape, [30, 4]);
        assert_ne!(first[0], first[1], "{sampler:?}: the K samples differ");
        let other = sample(&m, &a, &SampleConfig { seed: 9, ..config });
        assert_ne!(first, other, "{sampler:?}");
    }
}

#[test]
fn guidance_zero_ignores_audio_and_one_is_the_conditional_model() {
    let m = model();
    let (a1, a2) = (audio(1, 25), audio(2, 25));
    let base = SampleConfig {
        steps: 8,
        ..SampleConfig::default()
    };
    let w0 = SampleConfig {
        guidance: 0.0,
        ..base.clone()
    };
    assert_eq!(sample(&m, &a1, &w0), sample(&m, &a2, &w0));
    let w1 = SampleConfig {
        guidance: 1.0,
        ..base.clone()
    };
    assert_ne!(sample(&m, &a1, &w1), sample(&m, &a2, &w1));

    // w = 1 is the conditional network's prediction; the batched two-pass form
    // u + w (c - u) at w = 1 agrees with it, and at any w with separate passes.
    let d = 4;
    let x = SeededRng::new(3).normal_vec(2 * 25 * d, 1.0);
    let device = Device::flex();
    let guided = |w: f64, burn_ops: bool| {
        let g = GuidedDenoiser::new(
            &m.denoiser,
            &a1,
            d,
            2,
            &SampleConfig {
                guidance: w,
                ..base.clone()
            },
            &device,
        )
        .unwrap();
        let g = if burn_ops { g.with_burn_ops() } else { g };
        g.x0(&x, 500).unwrap()
    };
    let (c, u, both) = (guided(1.0, false), guided(0.0, false), guided(2.5, false));
    let input = Tensor::<3>::from_data(TensorData::new(x.clone(), [2, 25, d]), &device);
    let rows: Vec<f32> = a1.data.iter().chain(&a1.data).copied().collect();
    let audio_batch = Tensor::<3>::from_data(TensorData::new(rows, [2, 25, 3]), &device);
    let direct = m
        .denoiser
        .denoise(
            input,
            &[500, 500],
            &m.denoiser.audio_context(audio_batch, &[true, true]),
        )
        .unwrap();
    let direct = HostTensor::from_tensor(direct).data;
    // Through Burn ops exactly the network; on the host (what the CPU runs) to float rounding.
    assert_eq!(guided(1.0, true), direct);
    let max = c
        .iter()
        .zip(&direct)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 1e-5, "host network differs from Burn ops by {max}");
    let max = both
        .iter()
        .zip(c.iter().zip(&u))
        .map(|(g, (c, u))| (g - (u + 2.5 * (c - u))).abs())
        .fold(0.0f32, f32::max);
    assert!(
        max < 1e-5,
        "batched guidance differs from separate passes by {max}"
    );
}

#[test]
fn long_sequences_use_overlapping_windows_that_agree() {
    let m = model();
    let a = audio(5, 100);
    let config = SampleConfig {
        steps: 10,
        window_frames: 40,
        overlap_frames: 10,
        windows_per_batch: 2,
        ..SampleConfig::default()
    };
    let windowed = sample(&m, &a, &config);
    assert_eq!(windowed[0].shape, [100, 4]);
    assert!(windowed[0].data.iter().all(|v| v.is_finite()));
    // How the windows are batched does not change the result.
    let batched = sample(
        &m,
        &a,
        &SampleConfig {
            windows_per_batch: 8,
            ..config.clone()
        },
    );
    let max = windowed[0]
        .data
        .iter()
        .zip(&batched[0].data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 1e-4, "{max}");

    // Without the context cache (long audio) each step recomputes the same contexts.
    let guided = |cached: bool| {
        let g = GuidedDenoiser::new(&m.denoiser, &a, 4, 2, &config, &Device::flex()).unwrap();
        let g = if cached { g } else { g.without_context_cache() };
        g.x0(&SeededRng::new(8).normal_vec(2 * 100 * 4, 1.0), 300)
            .unwrap()
    };
    assert_eq!(guided(true), guided(false));
}

#[test]
fn ddim_with_all_steps_and_eta_one_is_ddpm_on_the_same_chain() {
    // With every timestep and eta = 1, DDIM's update is the DDPM posterior; both draw the same
    // noise sequence, so they agree up to float rounding until the last step, where DDIM
    // returns x0_hat and DDPM its posterior mean at t = 0 (the same value).
    let m = model();
    let a = audio(7, 16);
    let schedule = CosineSchedule::new(&m.config.schedule);
    let run = |sampler, eta| {
        let config = SampleConfig {
            sampler,
            steps: 1000,
            eta,
            ..SampleConfig::default()
        };
        let g = GuidedDenoiser::new(&m.denoiser, &a, 4, 1, &config, &Device::flex()).unwrap();
        run_sampler(&g, &schedule, &config, &mut |_, _| {}).unwrap()
    };
    let (ddpm, ddim) = (run(SamplerKind::Ddpm, 0.0), run(SamplerKind::Ddim, 1.0));
    let max = ddpm
        .iter()
        .zip(&ddim)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 2e-3, "DDIM(eta = 1, 1000 steps) vs DDPM: {max}");
}

#[test]
fn resumed_training_continues_exactly() {
    let device = Device::flex().autodiff();
    let data = data();
    let (whole, parts) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let straight = train_run(whole.path(), small(), &data, &device, &mut |_| {}).unwrap();

    let mut half = small();
    half.training.steps = 20;
    train_run(parts.path(), half, &data, &device, &mut |_| {}).unwrap();
    let mut resumed_at = None;
    let resumed = train_run(parts.path(), small(), &data, &device, &mut |e| {
        if let facetalk_diffusion::TrainEvent::Resumed { step } = e {
            resumed_at = Some(*step);
        }
    })
    .unwrap();
    assert_eq!(resumed_at, Some(20));

    let (a, b) = (straight.checkpoint(), resumed.checkpoint());
    assert_eq!(a.step, 40);
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.ema, b.ema, "EMA restored on resume");
    assert_eq!(a.adam_m, b.adam_m);
    assert_eq!(a.adam_v, b.adam_v);
    assert_ne!(a.weights, a.ema);
    let log = |d: &tempfile::TempDir| std::fs::read_to_string(d.path().join("loss.csv")).unwrap();
    let strip_seconds = |s: String| -> Vec<String> {
        s.lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(head, _)| head).to_string())
            .collect()
    };
    assert_eq!(strip_seconds(log(&whole)), strip_seconds(log(&parts)));

    // The checkpoint file round-trips everything.
    let file = Checkpoint::load(whole.path().join("checkpoint.safetensors")).unwrap();
    assert_eq!(file.weights, a.weights);
    assert_eq!(file.normalization, a.normalization);
    assert_eq!(file.config, a.config);
    assert_eq!(file.head_model.as_deref(), Some("test head model"));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let m = model();
    let wrong = HostTensor::new(vec![10, 5], vec![0.0; 50]);
    let err = m
        .sample(
            &wrong,
            1,
            &SampleConfig::default(),
            &Device::flex(),
            &mut |_, _| {},
        )
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("[10, 5]") && err.contains("[frames, 3]"),
        "{err}"
    );

    let mut config = small();
    config.model.expression_dim = 7;
    let err = Trainer::new(config, &data(), &Device::flex().autodiff())
        .err()
        .expect("dimension mismatch")
        .to_string();
    assert!(err.contains("model.expression_dim = 7"), "{err}");

    let mut config = small();
    config.training.clip_frames = 500;
    let err = Trainer::new(config, &data(), &Device::flex().autodiff())
        .err()
        .expect("no usable sequence")
        .to_string();
    assert!(err.contains("500 frames"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not-a-checkpoint.safetensors");
    facetalk_tensor::write_safetensors(
        &path,
        &[("expression", &HostTensor::new(vec![1], vec![0.0]))],
        Default::default(),
    )
    .unwrap();
    let err = DiffusionModel::load(&path, &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not-a-checkpoint.safetensors") && err.contains("facetalk train"),
        "{err}"
    );
}

/// Relative RMS of ten guided DDIM steps of the small random model with the denoiser's products
/// in bf16 against f32 (measured: 0.005).
const BF16_SAMPLE_BOUND: f64 = 0.02;

#[test]
fn bf16_sampling_stays_near_f32() {
    let m = model();
    let a = audio(1, 30);
    let f32_config = SampleConfig {
        steps: 10,
        guidance: 2.0,
        ..SampleConfig::default()
    };
    let bf16_config = SampleConfig {
        precision: Precision::Bf16,
        ..f32_config.clone()
    };
    let (exact, rounded) = (sample(&m, &a, &f32_config), sample(&m, &a, &bf16_config));
    for (e, r) in exact.iter().zip(&rounded) {
        let off = r.relative_rms(e);
        println!("bf16 sample {off:.5} off f32 (relative RMS)");
        assert!(off > 0.0 && off < BF16_SAMPLE_BOUND, "{off}");
    }
    // A choice of the run, not of the model: config files and checkpoints never hold it.
    let text = toml::to_string(&bf16_config).unwrap();
    assert!(!text.contains("precision"), "{text}");
    assert!(toml::from_str::<SampleConfig>("precision = \"bf16\"").is_err());
}
