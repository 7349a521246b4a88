//! WAV decoding, downmixing, resampling, and the errors bad files give.

use std::path::Path;

use facetalk_audio::{AudioError, MIN_SAMPLES_16K, Waveform, decode_wav, load_wav_16k, resample};
use hound::{SampleFormat, WavSpec, WavWriter};

/// Writes a `channels`-channel WAV whose channel c carries `amplitude * (c + 1) / channels` times
/// a sine of `freq` Hz; returns the expected mono mix.
fn write_sine(path: &Path, spec: WavSpec, freq: f64, amplitude: f64, frames: usize) -> Vec<f32> {
    let mut w = WavWriter::create(path, spec).unwrap();
    let channels = spec.channels as usize;
    let mut mono = Vec::with_capacity(frames);
    for i in 0..frames {
        let s = (std::f64::consts::TAU * freq * i as f64 / spec.sample_rate as f64).sin();
        let mut sum = 0.0;
        for c in 0..channels {
            let v = amplitude * s * (c + 1) as f64 / channels as f64;
            sum += v;
            match (spec.sample_format, spec.bits_per_sample) {
                (SampleFormat::Float, _) => w.write_sample(v as f32).unwrap(),
                (SampleFormat::Int, 8) => w.write_sample((v * 127.0).round() as i8).unwrap(),
                (SampleFormat::Int, 16) => w.write_sample((v * 32767.0).round() as i16).unwrap(),
                (SampleFormat::Int, bits) => w
                    .write_sample((v * ((1i64 << (bits - 1)) - 1) as f64).round() as i32)
                    .unwrap(),
            }
        }
        mono.push((sum / channels as f64) as f32);
    }
    w.finalize().unwrap();
    mono
}

fn spec(channels: u16, sample_rate: u32, bits: u16, format: SampleFormat) -> WavSpec {
    WavSpec {
        channels,
        sample_rate,
        bits_per_sample: bits,
        sample_format: format,
    }
}

fn decode(path: &Path) -> Result<Waveform, AudioError> {
    decode_wav(std::fs::File::open(path).unwrap(), path)
}

#[test]
fn every_pcm_and_float_format_decodes_and_downmixes() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (spec(1, 16_000, 8, SampleFormat::Int), 1.0 / 127.0),
        (spec(2, 44_100, 16, SampleFormat::Int), 1.0 / 32767.0),
        (spec(2, 48_000, 24, SampleFormat::Int), 1e-6),
        (spec(1, 22_050, 32, SampleFormat::Int), 1e-6),
        (spec(3, 8_000, 32, SampleFormat::Float), 1e-7),
    ];
    for (i, (spec, quantum)) in cases.into_iter().enumerate() {
        let path = dir.path().join(format!("{i}.wav"));
        let want = write_sine(&path, spec, 440.0, 0.5, 1000);
        let got = decode(&path).unwrap();
        assert_eq!(got.sample_rate, spec.sample_rate);
        assert_eq!(got.samples.len(), 1000, "{spec:?}");
        let max = got
            .samples
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(max <= 1.5 * quantum as f32, "{spec:?}: max error {max}");
    }
}

/// Frequency from the spacing of the first and last upward zero crossings (exact for a pure
/// tone, independent of amplitude and phase).
fn frequency(x: &[f32], rate: u32) -> f64 {
    let ups: Vec<f64> = x
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[0] < 0.0 && w[1] >= 0.0)
        .map(|(i, w)| i as f64 + (-w[0] / (w[1] - w[0])) as f64)
        .collect();
    let (first, last) = (ups[0], ups[ups.len() - 1]);
    (ups.len() - 1) as f64 / (last - first) * rate as f64
}

#[test]
fn resampling_keeps_frequency_and_gives_exact_lengths() {
    for (rate, n) in [
        (44_100u32, 44_100usize),
        (48_000, 30_001),
        (22_050, 12_345),
        (8_000, 9_999),
    ] {
        let tone = 440.0;
        let wav = Waveform {
            samples: (0..n)
                .map(|i| {
                    (0.5 * (std::f64::consts::TAU * tone * i as f64 / rate as f64).sin()) as f32
                })
                .collect(),
            sample_rate: rate,
        };
        let out = resample(&wav, 16_000).unwrap();
        assert_eq!(out.sample_rate, 16_000);
        assert_eq!(
            out.samples.len(),
            (n as u64 * 16_000).div_ceil(rate as u64) as usize,
            "{rate} Hz, {n} samples"
        );
        // Skip the edges, where the filter sees zeros beyond the clip.
        let m = out.samples.len();
        let f = frequency(&out.samples[m / 10..m - m / 10], 16_000);
        assert!((f - tone).abs() < 0.5, "{rate} Hz: {f} Hz after resampling");
        // Delay-compensated: the phase is kept (sample k of the output is at time k / 16000).
        let k = m / 2;
        let expected = 0.5 * (std::f64::consts::TAU * tone * k as f64 / 16_000.0).sin();
        assert!(
            (out.samples[k] as f64 - expected).abs() < 0.02,
            "{rate} Hz: phase"
        );
    }
}

#[test]
fn sixteen_khz_passes_through_unchanged() {
    let wav = Waveform {
        samples: vec![0.1, -0.2, 0.3],
        sample_rate: 16_000,
    };
    assert_eq!(resample(&wav, 16_000).unwrap(), wav);
}

#[test]
fn load_resamples_to_16k() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stereo.wav");
    write_sine(
        &path,
        spec(2, 44_100, 16, SampleFormat::Int),
        300.0,
        0.4,
        44_100,
    );
    let wav = load_wav_16k(&path).unwrap();
    assert_eq!((wav.sample_rate, wav.samples.len()), (16_000, 16_000));
}

fn error_of(path: &Path) -> String {
    let e = load_wav_16k(path).unwrap_err().to_string();
    assert!(
        e.contains(&path.display().to_string()),
        "error must name the file: {e}"
    );
    e
}

#[test]
fn bad_files_give_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();

    let missing = dir.path().join("missing.wav");
    assert!(error_of(&missing).contains("cannot open"));

    let text = dir.path().join("notes.wav");
    std::fs::write(&text, "these are not samples").unwrap();
    assert!(error_of(&text).contains("not a readable WAV"));

    let good = dir.path().join("good.wav");
    write_sine(
        &good,
        spec(1, 16_000, 16, SampleFormat::Int),
        440.0,
        0.5,
        8000,
    );
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.path().join("truncated.wav");
    std::fs::write(&truncated, &bytes[..bytes.len() - 1001]).unwrap();
    assert!(
        error_of(&truncated).contains("truncated"),
        "{}",
        error_of(&truncated)
    );

    let header_only = dir.path().join("header.wav");
    std::fs::write(&header_only, &bytes[..20]).unwrap();
    assert!(error_of(&header_only).contains("not a readable WAV"));

    let empty = dir.path().join("empty.wav");
    WavWriter::create(&empty, spec(1, 16_000, 16, SampleFormat::Int))
        .unwrap()
        .finalize()
        .unwrap();
    assert!(error_of(&empty).contains("no audio samples"));

    let short = dir.path().join("short.wav");
    write_sine(
        &short,
        spec(1, 16_000, 16, SampleFormat::Int),
        440.0,
        0.5,
        MIN_SAMPLES_16K - 1,
    );
    let e = error_of(&short);
    assert!(
        e.contains("too short") && e.contains("399") && e.contains("400"),
        "{e}"
    );

    // Exactly one frame's worth is fine.
    let one_frame = dir.path().join("one.wav");
    write_sine(
        &one_frame,
        spec(1, 16_000, 16, SampleFormat::Int),
        440.0,
        0.5,
        MIN_SAMPLES_16K,
    );
    assert_eq!(
        load_wav_16k(&one_frame).unwrap().samples.len(),
        MIN_SAMPLES_16K
    );
}
