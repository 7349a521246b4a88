//! A small seeded generator for host-side random data (random weights for benchmarks and
//! demo assets, test signals). Stable across platforms and releases, unlike a library RNG.

use rayon::prelude::*;

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: draw k of a stream is `mix(seed + k * GOLDEN_GAMMA)`, so any
/// stretch of the stream can be computed out of order.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 with Box-Muller normals.
#[derive(Debug, Clone)]
pub struct SeededRng {
    state: u64,
    spare: Option<f64>,
}

impl SeededRng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed,
            spare: None,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A dropout mask from the next `n` draws, exactly as `n` calls of [`Self::uniform`] would
    /// give it: 0 where the draw rounded to f32 is below `probability`, `keep` elsewhere.
    /// Computed in parallel, with the comparison on the draws' integer bits.
    pub fn dropout_mask(&mut self, n: usize, probability: f32, keep: f32) -> Vec<f32> {
        let mut mask = vec![0.0f32; n];
        self.dropout_mask_at(0, probability, keep, &mut mask);
        self.skip(n);
        mask
    }

    /// Draws `offset..offset + mask.len()` of [`Self::dropout_mask`] from this state, into
    /// `mask`, without advancing: a SplitMix64 draw is a function of its index, so parts of
    /// one mask can be made apart (each where it is used), and in parallel.
    pub fn dropout_mask_at(&self, offset: u64, probability: f32, keep: f32, mask: &mut [f32]) {
        // (m / 2^53) as f32 < p is monotone in the 53-bit integer m: find where it turns false.
        let below = |m: u64| (((m as f64) / (1u64 << 53) as f64) as f32) < probability;
        let (mut lo, mut hi) = (0u64, 1u64 << 53);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if below(mid) {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        let (threshold, start) = (lo, self.state);
        const CHUNK: usize = 1 << 14;
        mask.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                let first = offset + (c * CHUNK) as u64;
                for (i, m) in chunk.iter_mut().enumerate() {
                    let k = first + i as u64 + 1;
                    let draw = mix(start.wrapping_add(k.wrapping_mul(GOLDEN_GAMMA))) >> 11;
                    *m = if draw < threshold { 0.0 } else { keep };
                }
            });
    }

    /// Advances past `n` draws, as `n` calls of [`Self::next_u64`] would.
    pub fn skip(&mut self, n: usize) {
        self.state = self
            .state
            .wrapping_add((n as u64).wrapping_mul(GOLDEN_GAMMA));
    }

    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// `n` values ~ N(0, std^2).
    pub fn normal_vec(&mut self, n: usize, std: f64) -> Vec<f32> {
        (0..n).map(|_| (self.normal() * std) as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_have_unit_moments_and_are_reproducible() {
        let a = SeededRng::new(7).normal_vec(200_000, 1.0);
        let b = SeededRng::new(7).normal_vec(200_000, 1.0);
        assert_eq!(a, b);
        let mean = a.iter().map(|&x| x as f64).sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / a.len() as f64;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.01,
            "{mean} {var}"
        );
    }

    #[test]
    fn dropout_masks_are_the_sequential_draws() {
        for (p, n) in [
            (0.1f32, 40_000usize),
            (1.0 / 3.0, 50_001),
            (0.5, 7),
            (0.0, 100),
        ] {
            let keep = 1.0 / (1.0 - p);
            let (mut sequential, mut parallel) = (SeededRng::new(11), SeededRng::new(11));
            let expected: Vec<f32> = (0..n)
                .map(|_| {
                    if (sequential.uniform() as f32) < p {
                        0.0
                    } else {
                        keep
                    }
                })
                .collect();
            let mask = parallel.dropout_mask(n, p, keep);
            assert_eq!(mask, expected, "p = {p}, n = {n}");
            // A part drawn alone is that part of the whole.
            let (from, to) = (n / 3, n - n / 5);
            let mut part = vec![0.0; to - from];
            SeededRng::new(11).dropout_mask_at(from as u64, p, keep, &mut part);
            assert_eq!(part, expected[from..to], "p = {p}, n = {n}: part");
            // The generator goes on where the sequential one does.
            assert_eq!(parallel.next_u64(), sequential.next_u64());
            let dropped = mask.iter().filter(|&&m| m == 0.0).count() as f64 / n as f64;
            if n > 1000 {
                assert!(
                    (dropped - p as f64).abs() < 0.01,
                    "dropped {dropped} at p = {p}"
                );
            }
        }
    }
}
