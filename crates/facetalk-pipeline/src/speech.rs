//! Folders of phoneme-timed speech (`audio.wav` + `phonemes.tsv`, as `synth` writes them):
//! finding them, scoring an encoder's phoneme classifier on them, and placing a known phoneme
//! sequence in a recording (forced alignment).

use std::path::{Path, PathBuf};

use facetalk_audio::align::{Segment, viterbi};
use facetalk_audio::load_wav_16k;
use facetalk_audio::wav2vec2::{FrameRate, PhonemeHead, WindowConfig};
use facetalk_eval::FrameAccuracy;
use facetalk_synth::articulation::without_stress;

use crate::error::{Context, PipelineError, Result};
use crate::models::Encoder;
use crate::progress::{Progress, Stage};

/// The utterance folders under `roots`; an error when there are none.
pub fn utterances_under(roots: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    for root in roots {
        utterance_dirs(root, &mut dirs)?;
    }
    if dirs.is_empty() {
        let roots: Vec<String> = roots.iter().map(|p| p.display().to_string()).collect();
        return Err(PipelineError::Invalid(format!(
            "no utterances (folders with audio.wav and phonemes.tsv) under {}",
            roots.join(", ")
        )));
    }
    Ok(dirs)
}

/// Each folder's `phonemes.tsv`.
pub fn phoneme_timings(dirs: &[PathBuf]) -> Result<Vec<Vec<(u32, String)>>> {
    dirs.iter()
        .map(|d| Ok(facetalk_synth::read_phonemes(&d.join("phonemes.tsv"))?))
        .collect()
}

/// Every folder at or below `root` holding both files, sorted.
fn utterance_dirs(root: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if root.join("audio.wav").is_file() && root.join("phonemes.tsv").is_file() {
        out.push(root.to_path_buf());
        return Ok(());
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| PipelineError::io(root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for d in dirs {
        utterance_dirs(&d, out)?;
    }
    Ok(())
}

/// The frame accuracy of `encoder`'s phoneme classifier on the features at `fps` (the
/// inference path of `facetalk features`) of the utterances under each of `roots`.
pub fn frame_accuracy(
    encoder: &Encoder,
    head: &PhonemeHead,
    roots: &[PathBuf],
    fps: f64,
    progress: &dyn Progress,
) -> Result<Vec<FrameAccuracy>> {
    let per_root: Vec<Vec<PathBuf>> = roots
        .iter()
        .map(|root| utterances_under(std::slice::from_ref(root)))
        .collect::<Result<_>>()?;
    let total = per_root.iter().map(Vec::len).sum();
    let mut done = 0;
    let rate = FrameRate::Fps(fps);
    let mut accuracies = Vec::with_capacity(roots.len());
    for dirs in &per_root {
        let mut accuracy = FrameAccuracy::default();
        for (dir, phonemes) in dirs.iter().zip(phoneme_timings(dirs)?) {
            let wav = load_wav_16k(dir.join("audio.wav"))?;
            let features = encoder
                .model
                .encode(&wav, rate, &WindowConfig::default())
                .context(|| format!("encoding {}", dir.display()))?;
            let config = &encoder.model.config;
            let scored = facetalk_eval::frame_accuracy(
                head,
                config,
                rate,
                &wav.samples,
                &features,
                &phonemes,
            )
            .context(|| format!("scoring {}", dir.display()))?;
            accuracy = accuracy + scored;
            done += 1;
            progress.update(Stage::Encode, done, total);
        }
        accuracies.push(accuracy);
    }
    progress.finish(Stage::Encode);
    Ok(accuracies)
}

/// The settings of forced alignment ([`align`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignOptions {
    /// The rate the encoder's classifier is read at: the rate it was trained at (24 for the
    /// bundled encoder, `fps` in its training config).
    pub fps: f64,
    /// The grid the phonemes are placed on, ms: the posteriors are interpolated to it.
    pub resolution_ms: f64,
    /// The shortest a phoneme may be, ms.
    pub min_phoneme_ms: f64,
    /// The shortest a pause may be where the speaker pauses at all, ms.
    pub min_pause_ms: f64,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            fps: 24.0,
            resolution_ms: 10.0,
            min_phoneme_ms: 30.0,
            min_pause_ms: 30.0,
        }
    }
}

/// `(start_ms, phoneme)` rows of `text`'s phonemes placed in the speech of `wav` by a Viterbi
/// pass over `head`'s log-posteriors (`facetalk_audio::align`), in the format `synth` writes.
/// Pauses (`_...`) may be skipped, and an optional pause is added at either end and between
/// words (a reader pauses where espeak-ng does not), so silence gets a row of its own.
pub fn align(
    encoder: &Encoder,
    head: &PhonemeHead,
    wav: &Path,
    text: &SpokenText,
    options: &AlignOptions,
) -> Result<Vec<(u32, String)>> {
    let invalid = |what: &str| PipelineError::Invalid(format!("align: {what}"));
    if !(options.fps > 0.0 && options.resolution_ms > 0.0) {
        return Err(invalid("the rate and the resolution must be positive"));
    }
    let audio = load_wav_16k(wav)?;
    let rate = FrameRate::Fps(options.fps);
    let features = encoder
        .model
        .encode(&audio, rate, &WindowConfig::default())
        .context(|| format!("encoding {}", wav.display()))?;
    let posteriors = head.log_posteriors(&features)?;
    let centres_ms: Vec<f64> = rate
        .centres(&encoder.model.config, audio.samples.len())
        .iter()
        .map(|c| c / 16.0)
        .collect();
    let grid = (audio.duration_s() * 1000.0 / options.resolution_ms).ceil() as usize;
    let classes = posteriors.shape[1];
    let on_grid = resample_rows(
        &posteriors.data,
        classes,
        &centres_ms,
        grid,
        options.resolution_ms,
    );

    let is_pause = |p: &str| without_stress(p).starts_with('_');
    let mut sequence: Vec<String> = Vec::with_capacity(text.phonemes.len() * 2);
    for (i, p) in text.phonemes.iter().enumerate() {
        let word = i == 0 || text.word_starts.contains(&i);
        if word && !is_pause(p) && !sequence.last().is_some_and(|q: &String| is_pause(q)) {
            sequence.push("_".into());
        }
        sequence.push(p.clone());
    }
    if !sequence.last().is_some_and(|p| is_pause(p)) {
        sequence.push("_".into());
    }
    let frames = |ms: f64| ((ms / options.resolution_ms).ceil() as usize).max(1);
    let pause_class = head.vocab.index("_");
    let segments: Vec<Segment> = sequence
        .iter()
        .map(|p| {
            let pause = is_pause(p);
            Segment {
                class: head.vocab.index(without_stress(p)).or(if pause {
                    pause_class
                } else {
                    None
                }),
                min_frames: frames(if pause {
                    options.min_pause_ms
                } else {
                    options.min_phoneme_ms
                }),
                optional: pause,
            }
        })
        .collect();
    let placed = viterbi(&on_grid, classes, &segments).context(|| {
        format!(
            "aligning {} phonemes to {}",
            text.phonemes.len(),
            wav.display()
        )
    })?;
    Ok(sequence
        .into_iter()
        .zip(placed)
        .filter_map(|(p, placed)| {
            placed.map(|at| ((at.start as f64 * options.resolution_ms).round() as u32, p))
        })
        .collect())
}

/// Rows of `classes` values at times `at_ms` (increasing), linearly interpolated to the
/// centres of a grid of `n` cells of `resolution_ms` (held constant beyond the ends).
fn resample_rows(
    rows: &[f32],
    classes: usize,
    at_ms: &[f64],
    n: usize,
    resolution_ms: f64,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * classes);
    for i in 0..n {
        let t = (i as f64 + 0.5) * resolution_ms;
        let next = at_ms.partition_point(|&c| c <= t);
        let (a, b, w) = match next {
            0 => (0, 0, 0.0),
            k if k == at_ms.len() => (k - 1, k - 1, 0.0),
            k => (
                k - 1,
                k,
                ((t - at_ms[k - 1]) / (at_ms[k] - at_ms[k - 1])) as f32,
            ),
        };
        let (ra, rb) = (
            &rows[a * classes..][..classes],
            &rows[b * classes..][..classes],
        );
        out.extend(ra.iter().zip(rb).map(|(x, y)| x + w * (y - x)));
    }
    out
}

/// A text as espeak-ng speaks it: its phoneme mnemonics in order (the sequence `synth` writes
/// timings for), and where each word begins.
#[derive(Debug, Clone, PartialEq)]
pub struct SpokenText {
    pub phonemes: Vec<String>,
    /// Indices into `phonemes` of each word's first phoneme.
    pub word_starts: Vec<usize>,
}

impl SpokenText {
    /// `text` in `voice` (e.g. `en-us`; its accent decides the phonemes).
    pub fn new(text: &str, voice: &str) -> Result<Self> {
        let voice = facetalk_synth::espeak::Voice {
            name: voice.into(),
            rate: 175,
            pitch: 50,
        };
        let spoken = facetalk_synth::espeak::speak(text, &voice)?;
        Ok(Self {
            phonemes: spoken.phonemes.into_iter().map(|(_, p)| p).collect(),
            word_starts: spoken.word_starts,
        })
    }
}
