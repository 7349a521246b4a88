//! CPU cost of the audio encoder and of the dense layers the other stages are made of.
//!
//!   cargo bench -p facetalk-audio --bench wav2vec2 [-- --seconds 10 --repeats 3 --device flex
//!                                                     --window-check 60 --ops host,burn
//!                                                     --precision f32,bf16]
//!
//! Reports seconds and achieved GFLOP/s for: a 1024^2 matmul (the machine's practical ceiling
//! through Burn), a wav2vec2-base forward pass (random weights, base config) over a test signal,
//! and a batched MLP of the NPHM deformation-network shape. `scripts/bench_wav2vec2.sh` runs this
//! and the PyTorch reference alternately in one run so the ratios compare like with like.

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::softplus;
use facetalk_audio::wav2vec2::{
    Wav2Vec2Config, frames_in, loader, normalize_waveform, window_starts,
};
use facetalk_audio::{FrameRate, Wav2Vec2, Waveform, WindowConfig};
use std::time::Instant;

use facetalk_bench_support::{bench_arg, cpu_description, median_seconds};
use facetalk_kernels::Precision;
use facetalk_tensor::{DeviceChoice, HostTensor};

struct Options {
    seconds: f64,
    /// Length of the clip for the windowed-vs-single-pass comparison (0: skip).
    window_check_s: f64,
    repeats: usize,
    device: DeviceChoice,
    /// The CPU's feature encoder: `host` (what encoding runs), `burn` (Burn ops), or both.
    ops: String,
    /// The host path's products: `f32`, `bf16` or both (`f32,bf16`).
    precision: String,
}

fn options() -> Options {
    Options {
        seconds: bench_arg("--seconds", 10.0),
        window_check_s: bench_arg("--window-check", 0.0),
        repeats: bench_arg("--repeats", 3),
        device: bench_arg("--device", DeviceChoice::Flex),
        ops: bench_arg("--ops", "host".to_string()),
        precision: bench_arg("--precision", "f32".to_string()),
    }
}

fn sync(t: Tensor<2>) {
    let _ = t.slice([0..1, 0..1]).into_data();
}

fn matmul(dev: &Device, repeats: usize) {
    let n = 1024;
    let a = Tensor::<2>::random([n, n], Distribution::Default, dev);
    let b = Tensor::<2>::random([n, n], Distribution::Default, dev);
    let s = median_seconds(repeats, || sync(a.clone().matmul(b.clone())));
    let flop = 2.0 * (n * n * n) as f64;
    println!(
        "matmul {n}x{n}:            {:8.4} s  {:6.1} GFLOP/s",
        s,
        flop / s / 1e9
    );
}

/// Times the base model's passes; returns the native-rate output.
fn wav2vec2_base(
    dev: &Device,
    seconds: f64,
    repeats: usize,
    ops: &str,
    precision: Precision,
) -> HostTensor {
    let config = Wav2Vec2Config::base();
    let (model, _) = loader::random(&config, 0, dev);
    let enc = Wav2Vec2::new(config.clone(), model, dev);
    let enc = match ops {
        "host" => enc
            .with_precision(precision)
            .expect("the host path runs bf16"),
        "burn" => enc.with_burn_ops(),
        other => panic!("--ops takes host and / or burn, not {other:?}"),
    };
    let ops = if precision == Precision::F32 {
        ops.to_string()
    } else {
        format!("{ops} {precision}")
    };
    let n = (seconds * 16_000.0) as usize;
    let wav = Waveform {
        samples: (0..n)
            .map(|i| {
                let t = i as f32 / 16_000.0;
                0.3 * (std::f32::consts::TAU * 220.0 * t).sin()
                    + 0.1 * (std::f32::consts::TAU * 1700.0 * t).sin()
            })
            .collect(),
        sample_rate: 16_000,
    };
    let frames = config.num_frames(n);
    let flop = config.flops(n, frames);
    let single = WindowConfig::single_pass();
    let mut output = HostTensor::new(vec![0], vec![]);
    let total = median_seconds(repeats, || {
        output = enc
            .encode(&wav, FrameRate::Native, &single)
            .expect("encode");
    });
    let x = normalize_waveform(&wav.samples);
    let mut features = HostTensor::new(vec![0], vec![]);
    let conv = median_seconds(repeats, || {
        features = enc.conv_features(&x, usize::MAX).expect("conv")
    });
    let encoder = median_seconds(repeats, || {
        enc.encode_features(&features);
    });
    println!(
        "wav2vec2-base {seconds} s ({frames} frames, {:.0} GFLOP, {ops} ops): {total:8.3} s  {:6.1} GFLOP/s  \
         [conv features {conv:.3} s, projection + encoder {encoder:.3} s]",
        flop / 1e9,
        flop / total / 1e9
    );
    let fps24 = median_seconds(repeats, || {
        enc.encode(&wav, FrameRate::Fps(24.0), &single)
            .expect("encode");
    });
    println!("wav2vec2-base {seconds} s at 24 fps (interpolated path, {ops} ops): {fps24:8.3} s");
    output
}

/// Windowed against single-pass encoding of a long clip: relative RMS difference on the frames
/// where windows overlap and on the rest.
fn window_difference(dev: &Device, seconds: f64) {
    let config = Wav2Vec2Config::base();
    let (model, _) = loader::random(&config, 0, dev);
    let enc = Wav2Vec2::new(config, model, dev);
    let n = (seconds * 16_000.0) as usize;
    let wav = Waveform {
        samples: (0..n)
            .map(|i| {
                let t = i as f64 / 16_000.0;
                let syllables = 0.5 + 0.5 * (std::f64::consts::TAU * 4.0 * t).sin();
                (syllables
                    * 0.3
                    * (std::f64::consts::TAU * (140.0 + 30.0 * (0.7 * t).sin()) * t).sin()
                    + 0.05 * (std::f64::consts::TAU * 2300.0 * t).sin()) as f32
            })
            .collect(),
        sample_rate: 16_000,
    };
    let window = WindowConfig::default();
    let rate = FrameRate::Fps(24.0);
    let started = Instant::now();
    let windowed = enc.encode(&wav, rate, &window).expect("encode");
    let t_windowed = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let single = enc
        .encode(&wav, rate, &WindowConfig::single_pass())
        .expect("encode");
    let t_single = started.elapsed().as_secs_f64();
    let (frames, h) = (single.shape[0], single.shape[1]);
    let win = frames_in(window.window_s, 24.0);
    let overlap = frames_in(window.overlap_s, 24.0);
    let starts = window_starts(frames, win, overlap);
    let mut in_overlap = vec![false; frames];
    for pair in starts.windows(2) {
        (pair[1]..pair[0] + win).for_each(|t| in_overlap[t] = true);
    }
    let (mut diff, mut norm) = ([0.0f64; 2], [0.0f64; 2]);
    for (t, &overlapping) in in_overlap.iter().enumerate() {
        let k = overlapping as usize;
        for c in 0..h {
            let (a, b) = (
                windowed.data[t * h + c] as f64,
                single.data[t * h + c] as f64,
            );
            diff[k] += (a - b).powi(2);
            norm[k] += b * b;
        }
    }
    println!(
        "windowed vs single pass, {seconds} s, {} windows of {} s / {} s overlap: relative RMS \
         difference {:.4} on overlap frames, {:.4} elsewhere (windowed {t_windowed:.1} s, single {t_single:.1} s)",
        starts.len(),
        window.window_s,
        window.overlap_s,
        (diff[1] / norm[1]).sqrt(),
        (diff[0] / norm[0]).sqrt(),
    );
}

/// The NPHM deformation MLP shape: 235 -> 512 x 5 -> 5 with Softplus(beta = 100).
fn nphm_mlp(dev: &Device, repeats: usize) {
    let points = 25_000;
    let dims: [usize; 8] = [235, 512, 512, 512, 512, 512, 512, 5];
    let weights: Vec<Tensor<2>> = dims
        .windows(2)
        .map(|w| {
            Tensor::random(
                [w[0], w[1]],
                Distribution::Normal(0.0, 1.0 / (w[0] as f64).sqrt()),
                dev,
            )
        })
        .collect();
    let x = Tensor::<2>::random([points, dims[0]], Distribution::Default, dev);
    let flop: f64 = dims
        .windows(2)
        .map(|w| 2.0 * (points * w[0] * w[1]) as f64)
        .sum();
    for activation in [true, false] {
        let s = median_seconds(repeats, || {
            let mut h = x.clone();
            for (i, w) in weights.iter().enumerate() {
                h = h.matmul(w.clone());
                if activation && i + 1 < weights.len() {
                    h = softplus(h, 100.0);
                }
            }
            sync(h);
        });
        println!(
            "NPHM-shape MLP, {points} points, {}: {s:8.4} s  {:6.1} GFLOP/s  ({:.2} us/point)",
            if activation {
                "softplus"
            } else {
                "matmuls only"
            },
            flop / s / 1e9,
            s / points as f64 * 1e6
        );
    }
}

fn main() {
    facetalk_bench_support::bench_allocator();
    let o = options();
    let dev = o.device.device().expect("--device");
    println!("CPU: {}; device {:?}", cpu_description(), o.device);
    matmul(&dev, o.repeats);
    nphm_mlp(&dev, o.repeats);
    for ops in o.ops.split(',') {
        let mut f32_output = None;
        for precision in o.precision.split(',') {
            let precision: Precision = precision.parse().expect("--precision");
            if ops == "burn" && precision != Precision::F32 {
                continue;
            }
            let output = wav2vec2_base(&dev, o.seconds, o.repeats, ops, precision);
            match (&f32_output, precision) {
                (None, Precision::F32) => f32_output = Some(output),
                (Some(reference), Precision::Bf16) => println!(
                    "  {precision}: relative RMS difference from f32 {:.2e}",
                    output.relative_rms(reference)
                ),
                _ => {}
            }
        }
    }
    if o.window_check_s > 0.0 {
        window_difference(&dev, o.window_check_s);
    }
}
