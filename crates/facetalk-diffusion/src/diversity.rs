//! The diversity score of paper Eq. 20: how far the expression sequences sampled for one audio
//! (different noise) are from each other.
//!
//! `D = 1 / (|N| |K|) sum_i sum_j sum_{l != j} |e_ij - e_il|_2` over N audio clips and K samples
//! each. Here `e` is one frame's code, and the distance is averaged over the frames, so that D
//! does not grow with the clip's length; restricting the code to some dimensions (the mouth's,
//! the upper face's) tells which parts vary.

use std::ops::Range;

use facetalk_core::HostTensor;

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
}
