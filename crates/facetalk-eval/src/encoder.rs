//! Frame accuracy of a phoneme-trained encoder on the features the diffusion model reads: at
//! each frame, its classifier's most likely phoneme against the phoneme sounding at the frame's
//! centre, labelled where `train-encoder` labels a frame at that rate ([`FrameRate::centres`]).
//! Phonemes outside the encoder's vocabulary count as errors.

pub use facetalk_audio::wav2vec2::FrameAccuracy;
use facetalk_audio::wav2vec2::{LabelledUtterance, PhonemeHead};
use facetalk_audio::{FrameRate, Wav2Vec2Config};
use facetalk_tensor::HostTensor;

use crate::error::{EvalError, Result};

/// One utterance: `features` [frames, hidden] at `rate` of `samples_16k`, against its
/// `(start_ms, phoneme)` timings.
pub fn frame_accuracy(
    head: &PhonemeHead,
    config: &Wav2Vec2Config,
    rate: FrameRate,
    samples_16k: &[f32],
    features: &HostTensor,
    phonemes: &[(u32, String)],
) -> Result<FrameAccuracy> {
    let centres = rate.centres(config, samples_16k.len());
    if centres.len() != features.shape[0] {
        return Err(EvalError::Invalid(format!(
            "{} feature frames for {} frames at the rate asked for",
            features.shape[0],
            centres.len()
        )));
    }
    let truth = LabelledUtterance::held_out(samples_16k, phonemes, &head.vocab)?;
    let predicted = head.most_likely(features)?;
    let correct = predicted
        .iter()
        .zip(&centres)
        .filter(|&(&p, &c)| truth.label_at(c) == p)
        .count();
    Ok(FrameAccuracy {
        correct,
        frames: centres.len(),
    })
}
