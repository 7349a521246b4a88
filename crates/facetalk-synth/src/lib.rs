//! The synthetic world: phoneme-timed speech (espeak-ng), an articulation rule from phonemes to
//! the parametric head's expressions, and NeRSemble-style captures with exact ground truth
//! (docs/synthetic.md). The head model itself lives with the other head models
//! (`facetalk_nphm::parametric`), so every `--nphm` consumer takes it unchanged; this crate
//! only makes data.
//!
//! Dataset layout (`facetalk synth`):
//! ```text
//! DATASET/head.safetensors                 the parametric head model file
//! DATASET/subject_000/identity.bin         identity parameters (f32), for `fit --id`
//! DATASET/subject_000/seq_000/audio.wav    speech, 22,050 Hz mono
//!                            /frame_00000.ply ...  scans, one per 24 fps frame
//!                            /phonemes.tsv start_ms<TAB>phoneme
//!                            /landmarks.safetensors  `landmarks` [N, 8, 3], detected (noisy)
//!                            /truth.safetensors    `expression` [N, 8], `identity` [10];
//!                                                  written last: a sequence is done when it exists
//! ```

pub mod articulation;
pub mod capture;
pub mod corpus;
pub mod error;
pub mod espeak;
pub mod lexicon;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_nphm::parametric::LANDMARKS;
use facetalk_nphm::{HeadModel, IdentityState, ParametricHead};
use facetalk_tensor::{HostTensor, SeededRng, write_safetensors};

pub use capture::CaptureConfig;
pub use corpus::{CorpusSpec, Item};
pub use error::{Result, SynthError};

pub const FPS: f64 = 24.0;

/// Identity parameters of subject `s`: uniform in [-0.8, 0.8] from the seed.
pub fn subject_identity(seed: u64, s: usize) -> Vec<f32> {
    let mut rng = SeededRng::new(seed.wrapping_mul(0x9e3779b97f4a7c15) ^ s as u64);
    (0..facetalk_nphm::parametric::IDENTITY_PARAMETERS.len())
        .map(|_| (rng.uniform() as f32 * 2.0 - 1.0) * 0.8)
        .collect()
}

pub fn subject_dir(dataset: &Path, s: usize) -> PathBuf {
    dataset.join(format!("subject_{s:03}"))
}

pub fn sequence_dir(dataset: &Path, s: usize, k: usize) -> PathBuf {
    subject_dir(dataset, s).join(format!("seq_{k:03}"))
}

/// Writes the model file and a subject's identity code (idempotent).
pub fn write_subject(dataset: &Path, s: usize, identity: &[f32], device: &Device) -> Result<()> {
    let dir = subject_dir(dataset, s);
    std::fs::create_dir_all(&dir).map_err(|source| SynthError::Io {
        path: dir.clone(),
        source,
    })?;
    let head_path = dataset.join("head.safetensors");
    if !head_path.exists() {
        facetalk_nphm::parametric::write_model_file(&head_path, device)?;
    }
    let bytes: Vec<u8> = identity.iter().flat_map(|v| v.to_le_bytes()).collect();
    facetalk_tensor::atomic_write(dir.join("identity.bin"), |w| {
        std::io::Write::write_all(w, &bytes)
    })?;
    Ok(())
}

/// Writes 16-bit mono PCM atomically.
pub fn write_wav(path: &Path, samples: &[i16], sample_rate: u32) -> Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    facetalk_tensor::atomic_write(path, |w| {
        let mut wav = hound::WavWriter::new(w, spec).map_err(std::io::Error::other)?;
        for &s in samples {
            wav.write_sample(s).map_err(std::io::Error::other)?;
        }
        wav.finalize().map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// One synthesised sequence, as written.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub dir: PathBuf,
    pub frames: usize,
    pub seconds: f64,
}

/// A sequence written by an earlier run: frames from its truth, seconds from its audio.
fn finished(dir: &Path, truth: &Path) -> Result<Sequence> {
    let frames = facetalk_tensor::TensorFile::open(truth)?
        .tensors
        .get("expression")
        .map_or(0, |t| t.shape[0]);
    let wav = dir.join("audio.wav");
    let seconds = hound::WavReader::open(&wav)
        .map(|r| r.duration() as f64 / r.spec().sample_rate as f64)
        .map_err(|e| SynthError::Io {
            path: wav,
            source: std::io::Error::other(e),
        })?;
    Ok(Sequence {
        dir: dir.into(),
        frames,
        seconds,
    })
}

/// Speaks `item`, articulates it and writes audio, scans, phonemes and truth into `dir`
/// (skipped when `truth.safetensors` already exists there).
#[allow(clippy::too_many_arguments)]
pub fn synthesize_sequence(
    head: &ParametricHead,
    identity: &IdentityState,
    identity_params: &[f32],
    canonical: &facetalk_mesh::Mesh,
    item: &Item,
    dir: &Path,
    capture: &CaptureConfig,
    seed: u64,
    device: &Device,
) -> Result<Sequence> {
    let truth = dir.join("truth.safetensors");
    if truth.exists() {
        return finished(dir, &truth);
    }
    let utterance = espeak::speak(&item.text, &item.voice)?;
    let seconds = utterance.seconds();
    let frames = articulation::articulate(&utterance.phonemes, seconds, FPS, seed);
    std::fs::create_dir_all(dir).map_err(|source| SynthError::Io {
        path: dir.into(),
        source,
    })?;
    write_wav(
        &dir.join("audio.wav"),
        &utterance.samples,
        utterance.sample_rate,
    )?;
    let tsv: String = utterance
        .phonemes
        .iter()
        .map(|(ms, p)| format!("{ms}\t{p}\n"))
        .collect();
    facetalk_tensor::atomic_write(dir.join("phonemes.tsv"), |w| {
        std::io::Write::write_all(w, tsv.as_bytes())
    })?;
    let mut landmarks = Vec::with_capacity(frames.len() * LANDMARKS.len() * 3);
    for (f, code) in frames.iter().enumerate() {
        let mesh = capture::posed_mesh(head, identity, canonical, code, device)?;
        let frame_seed = seed ^ (f as u64).wrapping_mul(0x2545f491);
        let points = capture::scan(&mesh, capture, frame_seed);
        capture::write_ply(&dir.join(format!("frame_{f:05}.ply")), &points)?;
        let detected =
            capture::detect_landmarks(head, identity, code, capture, !frame_seed, device);
        landmarks.extend(detected.iter().flatten());
    }
    write_safetensors(
        dir.join("landmarks.safetensors"),
        &[(
            "landmarks",
            &HostTensor::new(vec![frames.len(), LANDMARKS.len(), 3], landmarks),
        )],
        BTreeMap::from([("names".to_string(), LANDMARKS.join(","))]),
    )?;
    let n = head.info().expression_dim;
    let expression = HostTensor::new(
        vec![frames.len(), n],
        frames.iter().flatten().copied().collect(),
    );
    let id = HostTensor::new(vec![identity_params.len()], identity_params.to_vec());
    let meta = BTreeMap::from([
        ("fps".to_string(), FPS.to_string()),
        ("frames".to_string(), frames.len().to_string()),
        ("text".to_string(), item.text.clone()),
        ("voice".to_string(), item.voice.name.clone()),
        ("rate".to_string(), item.voice.rate.to_string()),
        ("pitch".to_string(), item.voice.pitch.to_string()),
        ("model".to_string(), "parametric".to_string()),
    ]);
    write_safetensors(
        &truth,
        &[("expression", &expression), ("identity", &id)],
        meta,
    )?;
    Ok(Sequence {
        dir: dir.into(),
        frames: frames.len(),
        seconds,
    })
}

/// Reads a phoneme-timings file (`start_ms<TAB>phoneme` lines, as `synth` writes them) into
/// `(start_ms, phoneme)` rows, stress marks dropped ([`articulation::without_stress`]). Errors
/// name the file and line.
pub fn read_phonemes(path: &Path) -> Result<Vec<(u32, String)>> {
    let text = std::fs::read_to_string(path).map_err(|source| SynthError::Io {
        path: path.into(),
        source,
    })?;
    let bad = |n: usize, message: String| SynthError::Corpus {
        path: path.into(),
        message: format!("line {}: {message}", n + 1),
    };
    let mut rows: Vec<(u32, String)> = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let (ms, phoneme) = line
            .split_once('\t')
            .ok_or_else(|| bad(n, "expected start_ms<TAB>phoneme".into()))?;
        let ms: u32 = ms
            .trim()
            .parse()
            .map_err(|_| bad(n, format!("start {ms:?} is not a whole number of ms")))?;
        if rows.last().is_some_and(|(prev, _)| *prev > ms) {
            return Err(bad(n, format!("start {ms} ms is before the previous one")));
        }
        let phoneme = articulation::without_stress(phoneme.trim());
        if phoneme.is_empty() {
            return Err(bad(n, "empty phoneme".into()));
        }
        rows.push((ms, phoneme.to_string()));
    }
    if rows.is_empty() {
        return Err(SynthError::Corpus {
            path: path.into(),
            message: "no phonemes".into(),
        });
    }
    Ok(rows)
}
