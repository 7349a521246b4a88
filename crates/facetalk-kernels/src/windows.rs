//! Covering a sequence with overlapping windows: the audio encoder's chunks and the diffusion
//! sampler's windows follow the same rule.

/// Start frames of the fewest windows of `win` frames that cover `n` frames with each window
/// overlapping the next by at least `overlap`, spread evenly: the first starts at 0, the last
/// ends at frame `n`. One window at 0 when `n <= win`. An `overlap` of `win` or more means a
/// stride of one frame.
pub fn window_starts(n: usize, win: usize, overlap: usize) -> Vec<usize> {
    let win = win.max(1);
    if n <= win {
        return vec![0];
    }
    let stride = win.saturating_sub(overlap).max(1);
    let overlap = win - stride;
    let count = (n - overlap).div_ceil(stride);
    // Evenly spaced starts are at most `stride` apart, and so are their roundings.
    (0..count)
        .map(|i| ((i * (n - win)) as f64 / (count - 1) as f64).round() as usize)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_with_the_overlap_and_are_the_fewest() {
        for n in 1..300 {
            for win in 1..40 {
                for overlap in [0, 1, win / 3, win / 2, win - 1, win, win + 5] {
                    let starts = window_starts(n, win, overlap);
                    let wanted = overlap.min(win - 1);
                    assert_eq!(starts[0], 0);
                    assert_eq!(
                        starts.last().unwrap() + win.min(n),
                        n,
                        "{n} {win} {overlap}"
                    );
                    for pair in starts.windows(2) {
                        assert!(pair[0] < pair[1], "{n} {win} {overlap}: {starts:?}");
                        assert!(pair[0] + win >= pair[1] + wanted, "{n} {win} {overlap}");
                    }
                    // One window fewer cannot reach the end with that overlap.
                    let k = starts.len();
                    if k > 1 {
                        assert!(win + (k - 2) * (win - wanted) < n, "{n} {win} {overlap}");
                    }
                }
            }
        }
    }
}
