//! Fitted or sampled expression codes against a synthetic sequence's true codes, per entry.

use facetalk_tensor::HostTensor;
use serde::Serialize;

use crate::error::{EvalError, Result};

/// Per-entry error of codes [frames, d] against the truth of the same shape.
#[derive(Debug, Clone, Serialize)]
pub struct CodeError {
    pub frames: usize,
    /// The entries' names (the head model's, else `dim_k`).
    pub parameters: Vec<String>,
    pub mean_absolute_error: Vec<f32>,
    pub max_absolute_error: Vec<f32>,
}

impl CodeError {
    /// `codes` (one row per frame) against `truth` [frames, d]; `names` of the d entries where
    /// the head model has them.
    pub fn measure(codes: &[Vec<f32>], truth: &HostTensor, names: Option<&[&str]>) -> Result<Self> {
        let d = codes.first().map_or(0, Vec::len);
        if truth.shape != [codes.len(), d] || codes.iter().any(|c| c.len() != d) {
            return Err(EvalError::Invalid(format!(
                "codes of {} frames x {d} against a truth of shape {:?}",
                codes.len(),
                truth.shape
            )));
        }
        let parameters = match names {
            Some(names) if names.len() == d => names.iter().map(|n| n.to_string()).collect(),
            _ => (0..d).map(|k| format!("dim_{k}")).collect(),
        };
        let mut mean = vec![0.0f32; d];
        let mut max = vec![0.0f32; d];
        for (row, code) in truth.data.chunks_exact(d.max(1)).zip(codes) {
            for k in 0..d {
                let e = (row[k] - code[k]).abs();
                mean[k] += e / codes.len() as f32;
                max[k] = max[k].max(e);
            }
        }
        Ok(Self {
            frames: codes.len(),
            parameters,
            mean_absolute_error: mean,
            max_absolute_error: max,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_are_per_entry_means_and_maxima() {
        let truth = HostTensor::new(vec![2, 2], vec![0.0, 1.0, 0.5, 1.0]);
        let e = CodeError::measure(&[vec![0.5, 1.0], vec![0.0, 0.0]], &truth, Some(&["a", "b"]))
            .unwrap();
        assert_eq!(e.parameters, ["a", "b"]);
        assert_eq!(e.mean_absolute_error, [0.5, 0.5]);
        assert_eq!(e.max_absolute_error, [0.5, 1.0]);
        assert!(CodeError::measure(&[vec![0.0]], &truth, None).is_err());
    }
}
