//! The phoneme classifier of a `train-encoder` export (`Wav2Vec2ForCTC`'s `lm_head` over the
//! last hidden state, with its `vocab.json`), applied to features on the host: each frame's
//! phoneme log-posteriors, for frame accuracy and forced alignment.

use std::collections::BTreeMap;
use std::path::Path;

use facetalk_tensor::{HostTensor, TensorFile};

use super::train::PhonemeVocab;
use crate::error::{AudioError, Result};

/// `lm_head` ([classes, hidden] weight, [classes] bias) and the classes' symbols.
#[derive(Debug, Clone)]
pub struct PhonemeHead {
    pub vocab: PhonemeVocab,
    weight: HostTensor,
    bias: HostTensor,
}

impl PhonemeHead {
    /// The head of an encoder folder (`model.safetensors` with `lm_head.*`, `vocab.json`).
    pub fn load(dir: &Path) -> Result<Self> {
        let vocab_path = dir.join("vocab.json");
        let text = std::fs::read_to_string(&vocab_path).map_err(|source| AudioError::Open {
            path: vocab_path.clone(),
            source,
        })?;
        Self::from_parts(
            &text,
            &vocab_path,
            &TensorFile::open(dir.join("model.safetensors"))?,
        )
    }

    /// The head from the text of `vocab.json` (read from `vocab_path`) and the weights file.
    pub fn from_parts(vocab_json: &str, vocab_path: &Path, weights: &TensorFile) -> Result<Self> {
        let vocab = vocab_from_json(vocab_json).map_err(|message| AudioError::Config {
            path: vocab_path.into(),
            message,
        })?;
        let classes = vocab.symbols.len();
        let hidden = weights.tensor("lm_head.weight")?.shape.get(1).copied();
        let weight = weights
            .get("lm_head.weight", &[classes, hidden.unwrap_or(0)])?
            .clone();
        let bias = weights.get("lm_head.bias", &[classes])?.clone();
        Ok(Self {
            vocab,
            weight,
            bias,
        })
    }

    /// The width of the features the head reads.
    pub fn hidden_size(&self) -> usize {
        self.weight.shape[1]
    }

    /// Log-posteriors [frames, classes] (log-softmax of the logits) of features [frames, hidden].
    pub fn log_posteriors(&self, features: &HostTensor) -> Result<HostTensor> {
        let hidden = self.hidden_size();
        if features.shape.len() != 2 || features.shape[1] != hidden {
            return Err(AudioError::Invalid(format!(
                "the phoneme head reads features [frames, {hidden}], got {:?}",
                features.shape
            )));
        }
        let classes = self.vocab.symbols.len();
        let mut out = Vec::with_capacity(features.shape[0] * classes);
        for frame in features.data.chunks_exact(hidden) {
            let logits: Vec<f32> = self
                .weight
                .data
                .chunks_exact(hidden)
                .zip(&self.bias.data)
                .map(|(w, b)| b + w.iter().zip(frame).map(|(w, x)| w * x).sum::<f32>())
                .collect();
            let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let log_sum = logits.iter().map(|l| (l - max).exp()).sum::<f32>().ln() + max;
            out.extend(logits.iter().map(|l| l - log_sum));
        }
        Ok(HostTensor::new(vec![features.shape[0], classes], out))
    }

    /// The most likely class of each frame.
    pub fn most_likely(&self, features: &HostTensor) -> Result<Vec<usize>> {
        let posteriors = self.log_posteriors(features)?;
        Ok(posteriors
            .data
            .chunks_exact(posteriors.shape[1])
            .map(|row| {
                (0..row.len())
                    .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                    .unwrap_or(0)
            })
            .collect())
    }
}

/// `{symbol: index}` as [`PhonemeVocab::to_json`] writes it: the indices must be the symbols'
/// sorted order, 0 to n - 1.
fn vocab_from_json(text: &str) -> std::result::Result<PhonemeVocab, String> {
    let map: BTreeMap<String, usize> =
        serde_json::from_str(text).map_err(|e| format!("expected {{symbol: index}}: {e}"))?;
    let vocab = PhonemeVocab::from_symbols(map.keys().map(String::as_str));
    for (symbol, index) in &map {
        if vocab.index(symbol) != Some(*index) {
            return Err(format!(
                "symbol {symbol:?} has index {index}; the indices must be the symbols' sorted \
                 order (as train-encoder writes them)"
            ));
        }
    }
    if vocab.symbols.is_empty() {
        return Err("no symbols".into());
    }
    Ok(vocab)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vocab_round_trips_and_refuses_another_order() {
        let vocab = PhonemeVocab::from_symbols(["b", "a", "_"]);
        assert_eq!(vocab_from_json(&vocab.to_json()).unwrap(), vocab);
        let err = vocab_from_json(r#"{"a": 1, "b": 0}"#).unwrap_err();
        assert!(err.contains("\"a\" has index 1"), "{err}");
    }

    #[test]
    fn log_posteriors_are_a_log_softmax_of_the_logits() {
        let head = PhonemeHead {
            vocab: PhonemeVocab::from_symbols(["a", "b", "c"]),
            weight: HostTensor::new(vec![3, 2], vec![1.0, 0.0, 0.0, 1.0, -1.0, -1.0]),
            bias: HostTensor::new(vec![3], vec![0.0, 0.5, 0.0]),
        };
        let x = HostTensor::new(vec![2, 2], vec![2.0, 0.0, 0.0, 3.0]);
        let lp = head.log_posteriors(&x).unwrap();
        // Frame 0: logits [2, 0.5, -2]; frame 1: [0, 3.5, -3].
        for (row, logits) in lp
            .data
            .chunks(3)
            .zip([[2.0f32, 0.5, -2.0], [0.0, 3.5, -3.0]])
        {
            let z: f32 = logits.iter().map(|l| l.exp()).sum();
            for (got, l) in row.iter().zip(logits) {
                assert!((got - (l.exp() / z).ln()).abs() < 1e-6);
            }
        }
        assert_eq!(head.most_likely(&x).unwrap(), vec![0, 1]);
        assert!(
            head.log_posteriors(&HostTensor::new(vec![1, 3], vec![0.0; 3]))
                .is_err()
        );
    }
}
