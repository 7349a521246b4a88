//! Parity of the Burn wav2vec 2.0 with Hugging Face transformers 5.27.1 on random-weight
//! fixtures (tests/fixtures/wav2vec2, produced by the original PyTorch code).

use std::path::PathBuf;

use burn::prelude::*;
use facetalk_audio::wav2vec2::{interpolate_frames, normalize_waveform};
use facetalk_audio::{FrameRate, Wav2Vec2, Waveform, WindowConfig};
use facetalk_kernels::Precision;
use facetalk_tensor::{HostTensor, TensorFile};

const TOL: f32 = 1e-4;
/// Relative RMS error of the bf16 path against the f32 reference (measured: see the test).
const BF16_TOL: f64 = 2e-2;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/wav2vec2")
}

fn device() -> Device {
    Device::flex()
}

/// Reference tensor without its leading batch axis.
fn reference(io: &TensorFile, key: &str) -> HostTensor {
    let t = io
        .tensors
        .get(key)
        .unwrap_or_else(|| panic!("fixture has no {key}"));
    HostTensor::new(t.shape[1..].to_vec(), t.data.clone())
}

fn assert_close(what: &str, got: &HostTensor, want: &HostTensor, tol: f32) {
    assert_eq!(got.shape, want.shape, "{what}: shape");
    let max = got
        .data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!("{what}: max abs error {max:.2e}");
    assert!(max <= tol, "{what}: max abs error {max:e} > {tol:e}");
}

/// Checks every stage the fixture file holds, under the two naming schemes of the fixtures.
struct Keys {
    raw: &'static str,
    input_values: &'static str,
    conv: &'static str,
    extract: &'static str,
    hidden: &'static str,
    conv_interp: &'static str,
    proj_interp: &'static str,
    hidden_interp: &'static str,
}

fn check_model(model_dir: &str, io_file: &str, keys: &Keys) {
    let dev = device();
    let enc = Wav2Vec2::load(fixtures().join(model_dir), &dev).expect("fixture loads");
    let io = TensorFile::open(fixtures().join(io_file)).unwrap();

    let raw = reference(&io, keys.raw);
    let input_values = HostTensor::new(raw.shape.clone(), normalize_waveform(&raw.data));
    assert_close(
        "input_values",
        &input_values,
        &reference(&io, keys.input_values),
        1e-5,
    );

    // Native path, stage by stage.
    let conv = enc.conv_features(&input_values.data, usize::MAX).unwrap();
    assert_close("conv features", &conv, &reference(&io, keys.conv), TOL);
    let (_, extract) = enc
        .model()
        .feature_projection
        .forward(conv.to_tensor::<2>(&dev).unwrap().unsqueeze_dim(0));
    let extract = HostTensor::from_tensor(extract.squeeze_dim::<2>(0));
    assert_close(
        "extract_features",
        &extract,
        &reference(&io, keys.extract),
        TOL,
    );
    let hidden = enc.encode_features(&conv);
    assert_close(
        "last_hidden_state",
        &hidden,
        &reference(&io, keys.hidden),
        TOL,
    );

    // The one-call API gives the same.
    let wav = Waveform {
        samples: raw.data.clone(),
        sample_rate: 16_000,
    };
    let native = enc
        .encode(&wav, FrameRate::Native, &WindowConfig::default())
        .unwrap();
    assert_close("encode(Native)", &native, &reference(&io, keys.hidden), TOL);

    // FaceFormer path: conv features -> interpolation -> projection -> encoder.
    let want_interp = reference(&io, keys.conv_interp);
    let n = want_interp.shape[0];
    let interp = interpolate_frames(&conv, n);
    assert_close("interpolated conv features", &interp, &want_interp, TOL);
    let (proj, _) = enc
        .model()
        .feature_projection
        .forward(interp.to_tensor::<2>(&dev).unwrap().unsqueeze_dim(0));
    let proj = HostTensor::from_tensor(proj.squeeze_dim::<2>(0));
    assert_close(
        "projected interpolated",
        &proj,
        &reference(&io, keys.proj_interp),
        TOL,
    );
    let out = enc
        .encode(&wav, FrameRate::Frames(n), &WindowConfig::default())
        .unwrap();
    assert_close(
        "encode(Frames)",
        &out,
        &reference(&io, keys.hidden_interp),
        TOL,
    );
}

const TINY_KEYS: Keys = Keys {
    raw: "raw_wav",
    input_values: "input_values",
    conv: "conv_feats_50fps",
    extract: "extract_features",
    hidden: "last_hidden_state",
    conv_interp: "conv_feats_24fps",
    proj_interp: "proj_24fps",
    hidden_interp: "encoder_24fps",
};

#[test]
fn tiny_matches_transformers() {
    check_model("tiny", "tiny_reference_io.safetensors", &TINY_KEYS);
}

#[test]
fn tiny_legacy_weight_norm_spelling_matches_transformers() {
    check_model("tiny_legacy", "tiny_reference_io.safetensors", &TINY_KEYS);
}

#[test]
fn tiny_randomized_matches_transformers() {
    // Every LayerNorm, bias and gain is random here, so a swapped weight/bias would show.
    check_model(
        "tiny_randomized",
        "tiny_randomized_io.safetensors",
        &Keys {
            raw: "in.raw_wav",
            input_values: "in.input_values",
            conv: "out.conv_features",
            extract: "out.extract_features",
            hidden: "out.last_hidden_state",
            conv_interp: "out.conv_features_interp",
            proj_interp: "out.interp_projected",
            hidden_interp: "out.interp_hidden",
        },
    );
}

#[test]
fn bf16_stays_near_transformers() {
    // bf16 keeps 8 significant bits (a relative rounding error up to 2^-8 = 0.4 % per operand):
    // the outputs move by about that, through every layer of the random fixture.
    let dev = device();
    let io = TensorFile::open(fixtures().join("tiny_randomized_io.safetensors")).unwrap();
    let wav = Waveform {
        samples: reference(&io, "in.raw_wav").data,
        sample_rate: 16_000,
    };
    let enc = Wav2Vec2::load(fixtures().join("tiny_randomized"), &dev)
        .unwrap()
        .with_precision(Precision::Bf16)
        .unwrap();
    assert_eq!(enc.precision(), Precision::Bf16);
    let window = WindowConfig::default();
    let native = enc.encode(&wav, FrameRate::Native, &window).unwrap();
    let want = reference(&io, "out.last_hidden_state");
    let n = reference(&io, "out.interp_hidden").shape[0];
    let interpolated = enc.encode(&wav, FrameRate::Frames(n), &window).unwrap();
    for (what, got, want) in [
        ("native", &native, &want),
        (
            "interpolated",
            &interpolated,
            &reference(&io, "out.interp_hidden"),
        ),
    ] {
        let error = got.relative_rms(want);
        eprintln!("bf16 {what}: relative RMS error {error:.2e}");
        assert!(
            error < BF16_TOL,
            "bf16 {what}: relative RMS error {error:e}"
        );
        // Rounding happened: f32 is at 1e-6 of this fixture.
        assert!(
            error > 1e-4,
            "bf16 {what}: relative RMS error {error:e}, as f32"
        );
    }
    // The Burn path has no bf16: asking for it is an error.
    let burn = Wav2Vec2::load(fixtures().join("tiny_randomized"), &dev)
        .unwrap()
        .with_burn_ops();
    let err = burn
        .with_precision(Precision::Bf16)
        .unwrap_err()
        .to_string();
    assert!(err.contains("bf16"), "{err}");
}

#[test]
fn both_weight_norm_spellings_give_identical_outputs() {
    let dev = device();
    let io = TensorFile::open(fixtures().join("tiny_reference_io.safetensors")).unwrap();
    let wav = Waveform {
        samples: reference(&io, "raw_wav").data,
        sample_rate: 16_000,
    };
    let run = |dir: &str| {
        Wav2Vec2::load(fixtures().join(dir), &dev)
            .unwrap()
            .encode(&wav, FrameRate::Fps(24.0), &WindowConfig::default())
            .unwrap()
    };
    let (new, legacy) = (run("tiny"), run("tiny_legacy"));
    assert_eq!(
        new.shape,
        [24, 32],
        "1 s at 24 fps is 24 frames, not FaceFormer's 23"
    );
    assert_eq!(new, legacy);
}

/// A deterministic test signal with speech-like structure, `seconds` long at 16 kHz.
fn chirp(seconds: f64) -> Waveform {
    let n = (seconds * 16_000.0) as usize;
    let samples = (0..n)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            let envelope = 0.5 + 0.5 * (std::f64::consts::TAU * 3.0 * t).sin();
            (envelope
                * (0.3 * (std::f64::consts::TAU * (150.0 + 40.0 * t) * t).sin()
                    + 0.1 * (std::f64::consts::TAU * 1700.0 * t).sin())) as f32
        })
        .collect();
    Waveform {
        samples,
        sample_rate: 16_000,
    }
}

#[test]
fn chunked_convolutions_equal_one_pass() {
    let enc = Wav2Vec2::load(fixtures().join("tiny_randomized"), &device()).unwrap();
    let x = normalize_waveform(&chirp(3.3).samples);
    let whole = enc.conv_features(&x, usize::MAX).unwrap();
    for chunk in [1, 7, 50, 163] {
        let parts = enc.conv_features(&x, chunk).unwrap();
        assert_close(&format!("chunks of {chunk} frames"), &parts, &whole, 1e-5);
    }
}

#[test]
fn audio_shorter_than_the_window_is_exactly_one_pass() {
    let enc = Wav2Vec2::load(fixtures().join("tiny_randomized"), &device()).unwrap();
    let wav = chirp(2.5);
    for rate in [FrameRate::Native, FrameRate::Fps(24.0)] {
        let windowed = enc.encode(&wav, rate, &WindowConfig::default()).unwrap();
        let single = enc
            .encode(&wav, rate, &WindowConfig::single_pass())
            .unwrap();
        assert_eq!(windowed, single, "{rate:?}");
    }
}

#[test]
fn windowed_encoding_covers_every_frame_and_stays_close_to_one_pass() {
    let enc = Wav2Vec2::load(fixtures().join("tiny_randomized"), &device()).unwrap();
    let wav = chirp(12.0);
    let window = WindowConfig {
        window_s: 4.0,
        overlap_s: 1.0,
    };
    let windowed = enc.encode(&wav, FrameRate::Fps(24.0), &window).unwrap();
    let single = enc
        .encode(&wav, FrameRate::Fps(24.0), &WindowConfig::single_pass())
        .unwrap();
    assert_eq!(windowed.shape, [288, 32]);
    assert!(windowed.data.iter().all(|v| v.is_finite()));
    // Post-LN outputs are unit-scale per frame; windows see less context, so they differ, but
    // far less than unrelated frames do.
    let rms = |a: &[f32], b: &[f32]| {
        (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>() / a.len() as f32).sqrt()
    };
    let err = rms(&windowed.data, &single.data);
    let shifted = rms(
        &single.data[32 * 48..],
        &single.data[..single.data.len() - 32 * 48],
    );
    assert!(
        err < 0.5 * shifted,
        "windowed rms error {err} vs 2 s shift {shifted}"
    );
}

#[test]
fn tiny_windows_still_cover_every_frame() {
    let enc = Wav2Vec2::load(fixtures().join("tiny"), &device()).unwrap();
    let wav = chirp(1.0);
    let window = WindowConfig {
        window_s: 0.001,
        overlap_s: 5.0,
    };
    let out = enc.encode(&wav, FrameRate::Fps(24.0), &window).unwrap();
    assert_eq!(out.shape, [24, 32]);
    assert!(out.data.iter().all(|v| v.is_finite()));
}
