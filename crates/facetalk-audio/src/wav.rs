//! WAV decoding (PCM 8/16/24/32-bit, 32-bit float, any channel count and rate) and resampling
//! to the 16 kHz mono waveform wav2vec 2.0 expects.

use std::io::{BufReader, Read};
use std::path::Path;

use hound::{SampleFormat, WavReader};
use rubato::audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler};

use crate::error::{AudioError, Result};

/// Sample rate of every wav2vec 2.0 checkpoint.
pub const WAV2VEC2_RATE: u32 = 16_000;

/// A mono waveform in [-1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Waveform {
    pub samples: Vec<f32>,
    pub sample_rate: u32,
}

impl Waveform {
    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64 / self.sample_rate as f64
    }
}

/// Receptive field of the wav2vec 2.0 feature encoder in samples at 16 kHz: the shortest clip
/// that yields one frame.
pub const MIN_SAMPLES_16K: usize = 400;

/// Reads a WAV file and returns it as 16 kHz mono, ready for the encoder.
pub fn load_wav_16k(path: impl AsRef<Path>) -> Result<Waveform> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|source| AudioError::Open {
        path: path.into(),
        source,
    })?;
    let wav = resample(&decode_wav(BufReader::new(file), path)?, WAV2VEC2_RATE)?;
    if wav.samples.len() < MIN_SAMPLES_16K {
        return Err(AudioError::TooShort {
            path: path.into(),
            samples: wav.samples.len(),
            min: MIN_SAMPLES_16K,
        });
    }
    Ok(wav)
}

/// Decodes WAV bytes to mono by averaging the channels (librosa's `mono=True`).
/// `name` is only used in error messages.
pub fn decode_wav(reader: impl Read, name: &Path) -> Result<Waveform> {
    let reader = WavReader::new(reader).map_err(|e| AudioError::NotWav {
        path: name.into(),
        message: e.to_string(),
    })?;
    let spec = reader.spec();
    let truncated = |e: hound::Error| AudioError::Truncated {
        path: name.into(),
        message: e.to_string(),
    };
    let interleaved: Vec<f32> = match (spec.sample_format, spec.bits_per_sample) {
        (SampleFormat::Float, 32) => reader
            .into_samples::<f32>()
            .collect::<std::result::Result<_, _>>()
            .map_err(truncated)?,
        (SampleFormat::Int, bits @ 1..=32) => {
            // hound already turns unsigned 8-bit into signed; scale full range to [-1, 1).
            let scale = 1.0 / (1u64 << (bits - 1)) as f32;
            reader
                .into_samples::<i32>()
                .map(|s| s.map(|v| v as f32 * scale))
                .collect::<std::result::Result<_, _>>()
                .map_err(truncated)?
        }
        (format, bits) => {
            return Err(AudioError::NotWav {
                path: name.into(),
                message: format!("unsupported sample format {format:?} with {bits} bits"),
            });
        }
    };
    let channels = spec.channels.max(1) as usize;
    if !interleaved.len().is_multiple_of(channels) {
        return Err(AudioError::Truncated {
            path: name.into(),
            message: format!(
                "{} samples is not a whole number of {channels}-channel frames",
                interleaved.len()
            ),
        });
    }
    let samples: Vec<f32> = interleaved
        .chunks_exact(channels)
        .map(|frame| frame.iter().sum::<f32>() / channels as f32)
        .collect();
    if samples.is_empty() {
        return Err(AudioError::Empty { path: name.into() });
    }
    Ok(Waveform {
        samples,
        sample_rate: spec.sample_rate,
    })
}

/// Resamples a whole clip with rubato's FFT resampler, delay-compensated; the output has exactly
/// `ceil(n * rate / wav.sample_rate)` samples.
pub fn resample(wav: &Waveform, rate: u32) -> Result<Waveform> {
    if wav.sample_rate == rate {
        return Ok(wav.clone());
    }
    let err = |message: String| AudioError::Resample {
        from: wav.sample_rate,
        to: rate,
        message,
    };
    if wav.sample_rate == 0 {
        return Err(err("input sample rate is 0".into()));
    }
    let mut resampler = Fft::<f32>::new(
        wav.sample_rate as usize,
        rate as usize,
        1024,
        1,
        FixedSync::Both,
    )
    .map_err(|e| err(e.to_string()))?;
    let n = wav.samples.len();
    let input = InterleavedSlice::new(&wav.samples, 1, n).map_err(|e| err(e.to_string()))?;
    let samples = resampler
        .process_all(&input, n, None)
        .map_err(|e| err(e.to_string()))?
        .take_data();
    Ok(Waveform {
        samples,
        sample_rate: rate,
    })
}
