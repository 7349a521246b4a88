//! `facetalk evaluate --encoder`: the phoneme frame accuracy of an encoder per speech folder.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use facetalk_pipeline::{demo, speech};
use serde::Serialize;

use crate::bars::Bars;

#[derive(Serialize)]
pub struct SpeechAccuracy {
    speech: PathBuf,
    correct: usize,
    frames: usize,
    accuracy: f64,
}

/// Prints one line per folder (folder, frames right, frames, fraction) and returns them.
pub fn frame_accuracy(dir: &Path, speech: &[PathBuf], fps: f64) -> Result<Vec<SpeechAccuracy>> {
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps must be positive");
    }
    let (encoder, head) =
        demo::phoneme_encoder_or_bundled(Some(dir), &burn::prelude::Device::flex())?;
    let accuracies = speech::frame_accuracy(&encoder, &head, speech, fps, &Bars::default())?;
    Ok(speech
        .iter()
        .zip(accuracies)
        .map(|(folder, a)| {
            println!(
                "{}\t{}\t{}\t{:.4}",
                folder.display(),
                a.correct,
                a.frames,
                a.fraction()
            );
            SpeechAccuracy {
                speech: folder.clone(),
                correct: a.correct,
                frames: a.frames,
                accuracy: a.fraction(),
            }
        })
        .collect())
}
