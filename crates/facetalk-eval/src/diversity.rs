//! The diversity score of paper Eq. 20: how far the expression sequences sampled for one audio
//! (different noise) are from each other.
//!
//! `D = 1 / (|N| |K|) sum_i sum_j sum_{l != j} |e_ij - e_il|_2` over N audio clips and K samples
//! each. Here `e` is one frame's code, and the distance is averaged over the frames, so that D
//! does not grow with the clip's length; restricting the code to some dimensions (the mouth's,
//! the upper face's) tells which parts vary.
//!
//! D has the units of the code, so groups of different sizes and ranges do not compare (the
//! jaw moves more than the brows). [`relative_diversity`] divides the mean distance between two
//! samples by the mean distance of a frame from its own sample's time average: 0 when the samples
//! agree, sqrt(2) when they are independent draws of the same motion.

use std::ops::Range;

use facetalk_tensor::HostTensor;

/// Eq. 20 for one clip: `samples` are K >= 2 sequences [frames, d] of the same audio.
/// Returns `None` for fewer than two samples or sequences of different shapes.
pub fn diversity(samples: &[HostTensor], dims: Range<usize>) -> Option<f32> {
    let k = samples.len();
    let shape = &samples.first()?.shape;
    if k < 2 || shape.len() != 2 || dims.end > shape[1] || samples.iter().any(|s| &s.shape != shape)
    {
        return None;
    }
    let (frames, d) = (shape[0], shape[1]);
    let mut total = 0.0f64;
    for j in 0..k {
        for l in (0..k).filter(|&l| l != j) {
            let (a, b) = (&samples[j].data, &samples[l].data);
            let per_frame: f64 = (0..frames)
                .map(|f| {
                    dims.clone()
                        .map(|c| (a[f * d + c] as f64 - b[f * d + c] as f64).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum();
            total += per_frame / frames.max(1) as f64;
        }
    }
    Some((total / k as f64) as f32)
}

/// D / (K - 1) (the mean distance between two samples at a frame) over the mean distance of a
/// frame from its sample's time average, for the dimensions `dims`. `None` as [`diversity`], or
/// when nothing moves.
pub fn relative_diversity(samples: &[HostTensor], dims: Range<usize>) -> Option<f32> {
    let pairwise = diversity(samples, dims.clone())? as f64 / (samples.len() - 1) as f64;
    let (frames, d) = (samples[0].shape[0], samples[0].shape[1]);
    let spread: f64 = samples
        .iter()
        .map(|s| {
            let mean: Vec<f64> = dims
                .clone()
                .map(|c| (0..frames).map(|f| s.data[f * d + c] as f64).sum::<f64>() / frames as f64)
                .collect();
            (0..frames)
                .map(|f| {
                    dims.clone()
                        .zip(&mean)
                        .map(|(c, m)| (s.data[f * d + c] as f64 - m).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum::<f64>()
                / frames as f64
        })
        .sum::<f64>()
        / samples.len() as f64;
    (spread > 0.0).then(|| (pairwise / spread) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equals_eq_20_on_a_worked_case() {
        // Three samples of two frames, 2-d codes; only dimension 1 differs, by 0, 1 and 3.
        let s = |y: f32| HostTensor::new(vec![2, 2], vec![0.5, y, 0.5, y]);
        let samples = [s(0.0), s(1.0), s(3.0)];
        // Ordered pairs: |0-1| + |0-3| + |1-3|, twice, over K = 3.
        let want = 2.0 * (1.0 + 3.0 + 2.0) / 3.0;
        assert!((diversity(&samples, 0..2).unwrap() - want).abs() < 1e-6);
        assert_eq!(diversity(&samples, 0..1), Some(0.0));
        assert_eq!(diversity(&samples[..1], 0..2), None);
        assert_eq!(diversity(&samples, 0..3), None);
    }

    #[test]
    fn relative_diversity_is_zero_for_agreement_and_sqrt_2_for_independent_motion() {
        let mut rng = facetalk_tensor::SeededRng::new(3);
        let (frames, d) = (4000, 3);
        let motion = |rng: &mut facetalk_tensor::SeededRng| {
            HostTensor::new(vec![frames, d], rng.normal_vec(frames * d, 0.7))
        };
        let shared = motion(&mut rng);
        let same = vec![shared.clone(); 4];
        assert_eq!(relative_diversity(&same, 0..d), Some(0.0));
        // Independent Gaussian motion: |x - y| has sqrt(2) times the scale of |x - mean|, in
        // any dimension.
        let independent: Vec<HostTensor> = (0..4).map(|_| motion(&mut rng)).collect();
        let r = relative_diversity(&independent, 0..d).unwrap();
        assert!((r - 2f32.sqrt()).abs() < 0.02, "{r}");
        // Scaling every sample leaves it unchanged (unlike D).
        let scaled: Vec<HostTensor> = independent
            .iter()
            .map(|s| HostTensor::new(s.shape.clone(), s.data.iter().map(|v| 5.0 * v).collect()))
            .collect();
        assert!((relative_diversity(&scaled, 0..d).unwrap() - r).abs() < 1e-4);
        let still = vec![HostTensor::new(vec![3, 2], vec![1.0; 6]); 2];
        assert_eq!(relative_diversity(&still, 0..2), None);
    }
}
