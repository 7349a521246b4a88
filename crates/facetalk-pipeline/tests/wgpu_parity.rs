//! The wgpu backend against the CPU default (flex) and the original implementations'
//! outputs: wav2vec 2.0 features, NPHM queries and one DDIM run, on the random-weight
//! fixtures (tests/fixtures). Built only with the `wgpu` feature; CI runs it on Mesa's
//! software Vulkan (lavapipe), so it checks the GPU code path, not a GPU.
//!
//! `cargo test --release -p facetalk-pipeline --features wgpu --test wgpu_parity`
#![cfg(feature = "wgpu")]

use std::path::PathBuf;
use std::process::Command;

use burn::prelude::*;
use facetalk_audio::{FrameRate, Wav2Vec2, Waveform, WindowConfig};
use facetalk_diffusion::{
    DenoiserConfig, DiffusionConfig, DiffusionModel, SampleConfig, SamplerKind, Sequence,
    TrainConfig, TrainData, Trainer,
};
use facetalk_nphm::{EvalOptions, HeadModel, load};
use facetalk_tensor::{DeviceChoice, HostTensor, SeededRng, TensorFile};

/// GPU kernels sum in another order than the CPU's; lavapipe's float math is IEEE single.
/// Measured on lavapipe (Mesa 22.3), largest against either reference: wav2vec 2.0 features
/// 1.5e-5, NPHM posed SDF 8.9e-7, DDIM codes 4.2e-7.
const FEATURES_TOL: f32 = 1e-4;
const NPHM_TOL: f32 = 1e-5;
const DDIM_TOL: f32 = 5e-6;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

fn wgpu() -> Device {
    DeviceChoice::Wgpu
        .device()
        .expect("a wgpu adapter (lavapipe: Debian mesa-vulkan-drivers)")
}

fn max_abs_difference(what: &str, got: &HostTensor, want: &HostTensor) -> f32 {
    let max = facetalk_test_support::max_diff(got, want);
    eprintln!("{what}: max abs difference {max:.2e}");
    max
}

#[test]
fn wav2vec2_features_on_wgpu_match_flex_and_transformers() {
    let dir = fixtures().join("wav2vec2");
    let io = TensorFile::open(dir.join("tiny_randomized_io.safetensors")).unwrap();
    let strip = |key: &str| {
        let t = &io.tensors[key];
        HostTensor::new(t.shape[1..].to_vec(), t.data.clone())
    };
    let wav = Waveform {
        samples: strip("in.raw_wav").data,
        sample_rate: 16_000,
    };
    let frames = strip("out.interp_hidden").shape[0];
    let encode = |device: &Device, rate: FrameRate| {
        Wav2Vec2::load(dir.join("tiny_randomized"), device)
            .expect("fixture loads")
            .encode(&wav, rate, &WindowConfig::default())
            .unwrap()
    };
    let (gpu, cpu) = (wgpu(), Device::flex());
    for (rate, key) in [
        (FrameRate::Native, "out.last_hidden_state"),
        (FrameRate::Frames(frames), "out.interp_hidden"),
    ] {
        let on_gpu = encode(&gpu, rate);
        let d_flex = max_abs_difference("wav2vec2 wgpu vs flex", &on_gpu, &encode(&cpu, rate));
        let d_ref = max_abs_difference("wav2vec2 wgpu vs transformers", &on_gpu, &strip(key));
        assert!(d_flex <= FEATURES_TOL && d_ref <= FEATURES_TOL, "{key}");
    }
}

#[test]
fn nphm_queries_on_wgpu_match_flex_and_the_original() {
    let path = fixtures().join("nphm/backward_small.safetensors");
    let io = TensorFile::open(&path).unwrap();
    let posed_sdf = |device: &Device| {
        let mut model = load(&path, device).expect("fixture loads");
        // The networks on the device, not the CPU's host path.
        model.set_options(EvalOptions {
            chunk_points: 1 << 20,
            member_weight_threshold: 0.0,
            forward_eval_quirk: false,
            host: false,
        });
        let input = |key: &str| io.tensors[key].clone();
        let id = model
            .identity(input("in.z_geo").to_tensor::<1>(device).unwrap())
            .unwrap();
        let ex = model
            .expression(&id, input("in.z_exp").to_tensor::<1>(device).unwrap())
            .unwrap();
        let x = input("in.x_posed").to_tensor::<2>(device).unwrap();
        HostTensor::from_tensor(model.posed_sdf(x, &id, &ex).unwrap())
    };
    let on_gpu = posed_sdf(&wgpu());
    let d_flex = max_abs_difference("NPHM wgpu vs flex", &on_gpu, &posed_sdf(&Device::flex()));
    let d_ref = max_abs_difference("NPHM wgpu vs original", &on_gpu, &io.tensors["out.sdf"]);
    assert!(d_flex <= NPHM_TOL && d_ref <= NPHM_TOL);
}

#[test]
fn a_ddim_run_on_wgpu_matches_flex() {
    // A small random denoiser (initialised on the CPU, then moved): the sampler's noise comes
    // from the seeded host generator, so both devices denoise the same draws.
    let config = DiffusionConfig {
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
            clip_frames: 12,
            ..TrainConfig::default()
        },
        ..DiffusionConfig::default()
    };
    let mut rng = SeededRng::new(4);
    let mut sequence = |frames: usize| Sequence {
        name: "s".into(),
        codes: HostTensor::new(vec![frames, 4], rng.normal_vec(frames * 4, 0.5)),
        audio: HostTensor::new(vec![frames, 3], rng.normal_vec(frames * 3, 1.0)),
    };
    let data = TrainData {
        train: vec![sequence(20), sequence(24)],
        validation: vec![sequence(30)],
        head_model: None,
        fps: Some(24.0),
        audio_encoder: None,
    };
    let checkpoint = Trainer::new(config, &data, &Device::flex().autodiff())
        .unwrap()
        .checkpoint();
    let audio = HostTensor::new(vec![30, 3], SeededRng::new(1).normal_vec(90, 1.0));
    let sample = SampleConfig {
        sampler: SamplerKind::Ddim,
        steps: 10,
        guidance: 2.0,
        ..SampleConfig::default()
    };
    let run = |device: &Device| {
        DiffusionModel::from_checkpoint(&checkpoint, device)
            .unwrap()
            .sample(&audio, 2, &sample, device, &mut |_, _| {})
            .unwrap()
    };
    let (on_gpu, on_cpu) = (run(&wgpu()), run(&Device::flex()));
    for (g, c) in on_gpu.iter().zip(&on_cpu) {
        assert!(max_abs_difference("DDIM codes wgpu vs flex", g, c) <= DDIM_TOL);
    }
}

/// Run by `no_adapter_is_a_clear_error` in a process that asks for a discrete GPU (CI's
/// machines have none: only the software rasteriser).
#[test]
#[ignore = "run by no_adapter_is_a_clear_error"]
fn wgpu_device_without_a_driver() {
    let error = DeviceChoice::Wgpu.device().unwrap_err().to_string();
    println!("ERROR: {error}");
}

#[test]
fn no_adapter_is_a_clear_error() {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "wgpu_device_without_a_driver",
            "--ignored",
            "--nocapture",
        ])
        .env("CUBECL_WGPU_DEFAULT_DEVICE", "DiscreteGpu(0)")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("ERROR: --device wgpu: no usable graphics adapter")
            && stdout.contains("mesa-vulkan-drivers"),
        "{stdout}"
    );
}
