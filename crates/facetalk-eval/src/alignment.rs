//! How far forced-aligned phoneme timings are from the true ones: per phoneme, the distance of
//! its start from the true start, pauses left out (an aligner may skip a pause the speaker did
//! not make).

use facetalk_synth::articulation::without_stress;
use serde::Serialize;

use crate::error::{EvalError, Result};

/// The rows that are not pauses, stress marks dropped.
fn spoken(rows: &[(u32, String)]) -> Vec<(u32, String)> {
    rows.iter()
        .map(|(ms, p)| (*ms, without_stress(p).to_string()))
        .filter(|(_, p)| !p.starts_with('_'))
        .collect()
}

/// The start errors of `aligned` against `truth` (both `(start_ms, phoneme)` rows of the same
/// phonemes in order, pauses aside), ms.
pub fn boundary_errors_ms(aligned: &[(u32, String)], truth: &[(u32, String)]) -> Result<Vec<f64>> {
    let (a, t) = (spoken(aligned), spoken(truth));
    if let Some(i) =
        (0..a.len().max(t.len())).find(|&i| a.get(i).map(|r| &r.1) != t.get(i).map(|r| &r.1))
    {
        return Err(EvalError::Invalid(format!(
            "the aligned phonemes differ from the true ones at phoneme {i}: {:?} against {:?}",
            a.get(i).map(|r| &r.1),
            t.get(i).map(|r| &r.1)
        )));
    }
    Ok(a.iter()
        .zip(&t)
        .map(|(x, y)| (x.0 as f64 - y.0 as f64).abs())
        .collect())
}

/// The start errors of the phonemes `aligned` and `truth` share when their sequences differ
/// (another phoneme set or pronunciation: a reference labelled by hand or by another
/// aligner): the phonemes are matched in order by a longest common subsequence of their names,
/// pauses aside, and each matched pair gives |start - true start|, ms.
pub fn matched_errors_ms(aligned: &[(u32, String)], truth: &[(u32, String)]) -> Vec<f64> {
    let (a, t) = (spoken(aligned), spoken(truth));
    // lcs[i][j]: the longest common subsequence of a[i..] and t[j..].
    let mut lcs = vec![vec![0u32; t.len() + 1]; a.len() + 1];
    for i in (0..a.len()).rev() {
        for j in (0..t.len()).rev() {
            lcs[i][j] = if a[i].1 == t[j].1 {
                lcs[i + 1][j + 1] + 1
            } else {
                lcs[i + 1][j].max(lcs[i][j + 1])
            };
        }
    }
    let (mut i, mut j, mut errors) = (0, 0, Vec::new());
    while i < a.len() && j < t.len() {
        if a[i].1 == t[j].1 {
            errors.push((a[i].0 as f64 - t[j].0 as f64).abs());
            (i, j) = (i + 1, j + 1);
        } else if lcs[i + 1][j] >= lcs[i][j + 1] {
            i += 1;
        } else {
            j += 1;
        }
    }
    errors
}

/// The median and 90th percentile of boundary errors, over however many clips.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundaryErrors {
    pub phonemes: usize,
    pub median_ms: f64,
    pub p90_ms: f64,
    pub max_ms: f64,
}

impl BoundaryErrors {
    pub fn of(errors: &[f64]) -> Self {
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        Self {
            phonemes: sorted.len(),
            median_ms: quantile(&sorted, 0.5),
            p90_ms: quantile(&sorted, 0.9),
            max_ms: quantile(&sorted, 1.0),
        }
    }
}

/// The value at fraction `q` of ascending `sorted` values, by nearest rank (NaN for none).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((q * (n - 1) as f64).round() as usize).min(n - 1)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(r: &[(u32, &str)]) -> Vec<(u32, String)> {
        r.iter().map(|(ms, p)| (*ms, p.to_string())).collect()
    }

    #[test]
    fn errors_skip_pauses_and_stress_and_refuse_other_phonemes() {
        let truth = rows(&[(0, "_"), (54, "p"), (97, "l"), (187, "'i:"), (300, "_:")]);
        let aligned = rows(&[(0, "p"), (90, "l"), (200, "i:")]);
        assert_eq!(
            boundary_errors_ms(&aligned, &truth).unwrap(),
            vec![54.0, 7.0, 13.0]
        );
        let other = rows(&[(0, "p"), (90, "l"), (200, "u:")]);
        let err = boundary_errors_ms(&other, &truth).unwrap_err().to_string();
        assert!(err.contains("phoneme 2"), "{err}");
        assert!(boundary_errors_ms(&aligned[..2], &truth).is_err());
        // Other sequences: the shared phonemes, in order.
        let other_names = rows(&[(10, "h"), (60, "I"), (250, "t"), (300, "3:")]);
        let reference = rows(&[(0, "_"), (0, "h"), (200, "i:"), (270, "t"), (375, "3:")]);
        assert_eq!(
            matched_errors_ms(&other_names, &reference),
            vec![10.0, 20.0, 75.0]
        );
        let e = BoundaryErrors::of(&[5.0, 1.0, 3.0, 2.0, 4.0, 100.0, 0.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(
            (e.phonemes, e.median_ms, e.p90_ms, e.max_ms),
            (11, 5.0, 9.0, 100.0)
        );
    }
}
