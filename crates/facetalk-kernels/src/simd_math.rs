//! Vectorised exp, ln and erf, and the activations built on them (GELU, Softplus(100)), over
//! whole slices with the widest SIMD the CPU has, chosen at run time.
//!
//! libm's `erff` / `expf` / `logf` run one element per call (GELU 70 ns, Softplus 17 ns an
//! element on a 2 GHz Xeon, `benches/activations.rs`). Here each function is written branch-free
//! on one `f32` (range reduction, then a polynomial; selects instead of branches), so that a
//! loop over a slice compiled with AVX-512 or AVX2 + FMA enabled becomes 16- or 8-lane code;
//! [`level`] picks the variant once.
//! Without FMA (or off x86-64) the kernels fall back to the scalar libm formulas.
//!
//! Accuracy against f64 (tests below): exp within 2 ulp, ln within 3, erf within 2.5e-7 absolute
//! (libm's `erff`: 6e-8), GELU within 1e-6 absolute on [-8, 8].
//! `FACETALK_SIMD=portable` forces the scalar path (benchmarks compare both in one run).

use std::sync::OnceLock;

/// The instruction set the kernels run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimdLevel {
    Avx512,
    Avx2Fma,
    /// Scalar libm formulas.
    Portable,
}

/// The widest level this CPU supports, unless `FACETALK_SIMD=portable` (detected once).
pub fn level() -> SimdLevel {
    static LEVEL: OnceLock<SimdLevel> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        if std::env::var("FACETALK_SIMD").is_ok_and(|v| v == "portable") {
            return SimdLevel::Portable;
        }
        detect()
    })
}

#[cfg(target_arch = "x86_64")]
fn detect() -> SimdLevel {
    if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma") {
        SimdLevel::Avx512
    } else if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        SimdLevel::Avx2Fma
    } else {
        SimdLevel::Portable
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> SimdLevel {
    SimdLevel::Portable
}

/// Defines `pub fn $name($args)` running `$body` (a loop over the slices calling the
/// `#[inline(always)]` element functions below) compiled three ways, picked by [`level`].
macro_rules! kernel {
    ($(#[$doc:meta])* $name:ident($($arg:ident: $ty:ty),*) portable $portable:block simd $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) $body
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) $body
                match level() {
                    // SAFETY: `level` returned these only where the CPU has the features.
                    SimdLevel::Avx512 => return unsafe { avx512($($arg),*) },
                    SimdLevel::Avx2Fma => return unsafe { avx2($($arg),*) },
                    SimdLevel::Portable => {}
                }
            }
            $portable
        }
    };
}

const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split so that k * LN2_HI is exact for |k| < 2^9 (Cody and Waite's reduction).
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// 1.5 * 2^23: adding it rounds an f32 of magnitude below 2^22 to an integer, which then sits
/// in the low mantissa bits.
const ROUNDER: f32 = 12_582_912.0;

/// e^x for x <= 88 (larger x is clamped), 0 below -87.3 (where e^x would be subnormal).
/// x = k ln 2 + r, |r| <= ln 2 / 2; e^r by its Taylor series to r^7 (relative error 5e-9).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let clamped = x.clamp(-87.5, 88.0);
    let shifted = clamped.mul_add(LOG2_E, ROUNDER);
    let k = shifted - ROUNDER;
    let r = k.mul_add(-LN2_LO, k.mul_add(-LN2_HI, clamped));
    let mut p: f32 = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(r, c);
    }
    // 2^k from the exponent bits; k sits in the low mantissa bits of `shifted`.
    let k_int = shifted.to_bits() as i32 - ROUNDER.to_bits() as i32;
    let scale = f32::from_bits(((k_int + 127) << 23) as u32);
    if x < -87.33 { 0.0 } else { p * scale }
}

/// ln x for positive normal x: x = m 2^k with m in [sqrt(1/2), sqrt(2)), ln m = 2 atanh(s),
/// s = (m - 1) / (m + 1), |s| <= 0.172, by its series to s^11 (relative error 2e-11).
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    const SQRT_HALF_BITS: i32 = 0x3f35_04f3;
    let bits = x.to_bits() as i32;
    let k = (bits - SQRT_HALF_BITS) >> 23;
    let m = f32::from_bits((bits - (k << 23)) as u32);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p: f32 = 2.0 / 11.0;
    for c in [2.0 / 9.0, 2.0 / 7.0, 2.0 / 5.0, 2.0 / 3.0, 2.0] {
        p = p.mul_add(s2, c);
    }
    let k = k as f32;
    k.mul_add(LN2_HI, s.mul_add(p, k * LN2_LO))
}

// scripts/fit_erf.py: erf's Taylor series below 0.75; erfcx(x) = e^(x^2) (1 - erf x) as a
// polynomial in t = 1 / (1 + x / 2) on [0.75, 4], fitted for erf's absolute error (1.4e-10).
const ERF_TAYLOR: [f32; 9] = [
    std::f32::consts::FRAC_2_SQRT_PI,
    -0.376_126_4,
    0.112_837_92,
    -0.026_866_171,
    5.223_977_6e-3,
    -8.548_327e-4,
    1.205_533_3e-4,
    -1.492_565e-5,
    1.646_211_4e-6,
];
const ERFCX_IN_T: [f32; 7] = [
    3.222_324e-3,
    0.245_094,
    0.460_068_33,
    -0.210_078_67,
    0.824_551_1,
    -0.359_638_07,
    0.036_694_07,
];

#[inline(always)]
fn horner<const N: usize>(coefficients: &[f32; N], x: f32) -> f32 {
    let mut acc = coefficients[N - 1];
    for &c in coefficients[..N - 1].iter().rev() {
        acc = acc.mul_add(x, c);
    }
    acc
}

/// erf x, absolute error below 2.5e-7; exactly +-1 beyond |x| = 4.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs().min(4.0);
    let small = a * horner(&ERF_TAYLOR, a * a);
    let t = 1.0 / 0.5f32.mul_add(a, 1.0);
    let large = 1.0 - exp(-a * a) * horner(&ERFCX_IN_T, t);
    (if a < 0.75 { small } else { large }).copysign(x)
}

/// GELU(x) = x Phi(x) and its slope Phi(x) + x phi(x).
#[inline(always)]
fn gelu_value_and_slope(x: f32) -> (f32, f32) {
    use std::f32::consts::{FRAC_1_SQRT_2, FRAC_2_SQRT_PI};
    let phi_cdf = 0.5 * (1.0 + erf(x * FRAC_1_SQRT_2));
    let density = exp(-0.5 * x * x) * (0.5 * FRAC_2_SQRT_PI * FRAC_1_SQRT_2);
    (x * phi_cdf, x.mul_add(density, phi_cdf))
}

/// Softplus with beta = 100 and torch's threshold (x where 100 x > 20), and its slope
/// sigmoid(100 x). Below 100 x = -15, ln(1 + e) is taken as e (error below e^2 / 100).
#[inline(always)]
fn softplus100_value_and_slope(x: f32) -> (f32, f32) {
    let z = 100.0 * x;
    let e = exp(z.min(20.0));
    let curved = if z < -15.0 { e } else { ln(1.0 + e) } * 0.01;
    let sigmoid = e / (1.0 + e);
    if z > 20.0 {
        (x, 1.0)
    } else {
        (curved, sigmoid)
    }
}

/// The scalar formulas of the portable path (libm).
pub mod portable {
    /// GELU(x) and GELU'(x) = Phi(x) + x phi(x), with libm's erf.
    #[inline]
    pub fn gelu_value_and_slope(x: f32) -> (f32, f32) {
        use std::f32::consts::{FRAC_1_SQRT_2, FRAC_2_SQRT_PI};
        let erf = libm::erff(x * FRAC_1_SQRT_2);
        // phi(x) = e^(-x^2 / 2) / sqrt(2 pi)
        let density = (-0.5 * x * x).exp() * (0.5 * FRAC_2_SQRT_PI * FRAC_1_SQRT_2);
        (0.5 * x * (1.0 + erf), 0.5 * (1.0 + erf) + x * density)
    }

    /// Softplus(100) and its derivative sigmoid(100 x) (1 where torch's threshold returns x).
    /// glibc's `log1pf` is slow, so log1p(e^z) is e^z where e^z < 3e-7 (error below e^2z)
    /// and ln(1 + e^z) elsewhere (absolute error ~6e-8 / 100).
    #[inline]
    pub fn softplus100_value_and_slope(x: f32) -> (f32, f32) {
        let z = 100.0 * x;
        if z > 20.0 {
            return (x, 1.0);
        }
        let e = z.exp();
        let value = if z < -15.0 {
            e / 100.0
        } else {
            (1.0 + e).ln() / 100.0
        };
        (value, e / (1.0 + e))
    }
}

/// Defines `$value(values)` (f in place) and `$with_slope(values, slopes)` (f in place, f'
/// beside it) from the element function of the SIMD path and of the portable one.
macro_rules! activation {
    ($name:literal: $value:ident, $with_slope:ident, $simd:path, $portable:path) => {
        kernel! {
            #[doc = concat!($name, " in place.")]
            $value(values: &mut [f32])
            portable {
                values.iter_mut().for_each(|v| *v = $portable(*v).0);
            }
            simd {
                values.iter_mut().for_each(|v| *v = $simd(*v).0);
            }
        }
        kernel! {
            #[doc = concat!($name, " in place, its slope at each input into `slopes` (same length).")]
            $with_slope(values: &mut [f32], slopes: &mut [f32])
            portable {
                for (v, s) in values.iter_mut().zip(slopes) {
                    (*v, *s) = $portable(*v);
                }
            }
            simd {
                for (v, s) in values.iter_mut().zip(slopes) {
                    (*v, *s) = $simd(*v);
                }
            }
        }
    };
}

activation!("GELU": gelu, gelu_with_slope, gelu_value_and_slope, portable::gelu_value_and_slope);
activation!(
    "Softplus(100)": softplus100,
    softplus100_with_slope,
    softplus100_value_and_slope,
    portable::softplus100_value_and_slope
);

kernel! {
    /// softmax(row + bias) in place (`bias` empty: no bias); an empty row stays empty.
    softmax_with_bias(row: &mut [f32], bias: &[f32])
    portable {
        softmax_body(row, bias, f32::exp);
    }
    simd {
        softmax_body(row, bias, exp);
    }
}

/// Independent accumulators per lane, so that the reductions vectorise (f32 addition is not
/// associative, so a single accumulator would stay scalar).
const LANES: usize = 16;

#[inline(always)]
fn softmax_body(row: &mut [f32], bias: &[f32], exp: impl Fn(f32) -> f32) {
    if !bias.is_empty() {
        row.iter_mut().zip(bias).for_each(|(r, b)| *r += *b);
    }
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let mut chunks = row.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (m, &x) in lanes.iter_mut().zip(chunk) {
            *m = m.max(x);
        }
    }
    let max = chunks
        .remainder()
        .iter()
        .chain(&lanes)
        .fold(f32::NEG_INFINITY, |m, &x| m.max(x));
    let mut sums = [0.0f32; LANES];
    let mut chunks = row.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for (s, x) in sums.iter_mut().zip(chunk) {
            *x = exp(*x - max);
            *s += *x;
        }
    }
    let mut sum: f32 = sums.iter().sum();
    for x in chunks.into_remainder() {
        *x = exp(*x - max);
        sum += *x;
    }
    let inverse = 1.0 / sum;
    row.iter_mut().for_each(|x| *x *= inverse);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(lo: f32, hi: f32, n: usize) -> Vec<f32> {
        (0..=n)
            .map(|i| lo + (hi - lo) * i as f32 / n as f32)
            .collect()
    }

    fn ulps(ours: f32, exact: f64) -> f64 {
        let e = exact as f32;
        (ours as f64 - exact).abs() / (f32::from_bits(e.to_bits() + 1) - e).abs() as f64
    }

    #[test]
    fn exp_and_ln_are_within_a_few_ulp_of_f64() {
        let worst_exp = grid(-87.0, 88.0, 400_000)
            .into_iter()
            .map(|x| ulps(exp(x), (x as f64).exp()))
            .fold(0.0, f64::max);
        assert!(worst_exp <= 2.0, "exp: {worst_exp} ulp");
        assert_eq!(exp(-88.0), 0.0);
        assert_eq!(exp(0.0), 1.0);
        let worst_ln = grid(-30.0, 30.0, 400_000)
            .into_iter()
            .map(|e| {
                let x = 2f32.powf(e) * 1.37;
                ulps(ln(x), (x as f64).ln())
            })
            .fold(0.0, f64::max);
        assert!(worst_ln <= 3.0, "ln: {worst_ln} ulp");
        assert_eq!(ln(1.0), 0.0);
    }

    #[test]
    fn erf_is_within_its_bound_of_libm_f64() {
        let worst = grid(-6.0, 6.0, 600_000)
            .into_iter()
            .map(|x| (erf(x) as f64 - libm::erf(x as f64)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 2.5e-7, "erf: max abs error {worst:e}");
        assert_eq!(erf(0.0), 0.0);
        assert_eq!(erf(5.0), 1.0);
        assert_eq!(erf(-5.0), -1.0);
    }

    /// Every level's kernels (the one this CPU runs and the portable one) agree with the f64
    /// formulas; the SIMD path also on a length that leaves a remainder after full vectors.
    #[test]
    fn kernels_match_the_exact_activations_and_slopes() {
        let xs = grid(-8.0, 8.0, 40_001);
        let phi = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let cdf = |x: f64| 0.5 * (1.0 + libm::erf(x / std::f64::consts::SQRT_2));
        let mut values = xs.clone();
        let mut slopes = vec![0.0; xs.len()];
        gelu_with_slope(&mut values, &mut slopes);
        let mut only = xs.clone();
        gelu(&mut only);
        for ((&x, (&v, &s)), &o) in xs.iter().zip(values.iter().zip(&slopes)).zip(&only) {
            let x64 = x as f64;
            assert!((v as f64 - x64 * cdf(x64)).abs() < 1e-6, "GELU({x}) = {v}");
            assert!(
                (s as f64 - cdf(x64) - x64 * phi(x64)).abs() < 1e-6,
                "GELU'({x}) = {s}"
            );
            assert_eq!(v, o, "GELU({x}) with and without the slope");
        }
        let xs = grid(-1.0, 1.0, 40_001);
        let mut values = xs.clone();
        let mut slopes = vec![0.0; xs.len()];
        softplus100_with_slope(&mut values, &mut slopes);
        let mut only = xs.clone();
        softplus100(&mut only);
        for ((&x, (&v, &s)), &o) in xs.iter().zip(values.iter().zip(&slopes)).zip(&only) {
            let z = 100.0 * x as f64;
            let exact = if z > 20.0 {
                x as f64
            } else {
                z.exp().ln_1p() / 100.0
            };
            let sigmoid = if z > 20.0 {
                1.0
            } else {
                1.0 / (1.0 + (-z).exp())
            };
            assert!((v as f64 - exact).abs() < 5e-8, "softplus100({x}) = {v}");
            assert!((s as f64 - sigmoid).abs() < 1e-6, "sigmoid(100 {x}) = {s}");
            assert_eq!(v, o, "softplus100({x}) with and without the slope");
        }
    }

    #[test]
    fn softmax_matches_f64_with_and_without_bias() {
        for len in [0, 1, 5, 16, 33, 200] {
            let row: Vec<f32> = (0..len)
                .map(|i| ((i * 37) % 23) as f32 * 0.7 - 8.0)
                .collect();
            let bias: Vec<f32> = (0..len).map(|i| -(i as f32) * 0.1).collect();
            for with_bias in [false, true] {
                let b: &[f32] = if with_bias { &bias } else { &[] };
                let mut ours = row.clone();
                softmax_with_bias(&mut ours, b);
                let z: Vec<f64> = (0..len)
                    .map(|i| row[i] as f64 + if with_bias { bias[i] as f64 } else { 0.0 })
                    .collect();
                let max = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let total: f64 = z.iter().map(|v| (v - max).exp()).sum();
                for (o, v) in ours.iter().zip(&z) {
                    assert!(
                        (*o as f64 - (v - max).exp() / total).abs() < 1e-7,
                        "len {len}"
                    );
                }
            }
        }
    }

    /// An element's result does not depend on where it sits in the slice (vector body or
    /// remainder), so batching never changes an activation.
    #[test]
    fn results_do_not_depend_on_the_position_in_the_slice() {
        let xs = grid(-0.3, 0.3, 1000);
        let whole = |f: fn(&mut [f32]), xs: &[f32]| {
            let mut v = xs.to_vec();
            f(&mut v);
            v
        };
        for f in [gelu as fn(&mut [f32]), softplus100] {
            let reference = whole(f, &xs);
            for start in [1, 7, 13] {
                for len in [1, 5, 17, 40] {
                    let part = whole(f, &xs[start..start + len]);
                    assert_eq!(part, reference[start..start + len], "at {start}, {len}");
                }
            }
            let singles: Vec<f32> = xs.iter().flat_map(|&x| whole(f, &[x])).collect();
            assert_eq!(singles, reference);
        }
    }

    #[test]
    fn simd_and_portable_elements_agree() {
        for x in grid(-8.0, 8.0, 20_001) {
            let (v, s) = gelu_value_and_slope(x);
            let (pv, ps) = portable::gelu_value_and_slope(x);
            assert!(
                (v - pv).abs() < 1e-6 && (s - ps).abs() < 1e-6,
                "GELU at {x}"
            );
        }
        for x in grid(-1.0, 1.0, 20_001) {
            let (v, s) = softplus100_value_and_slope(x);
            let (pv, ps) = portable::softplus100_value_and_slope(x);
            assert!(
                (v - pv).abs() < 5e-8 && (s - ps).abs() < 1e-6,
                "softplus at {x}"
            );
        }
    }
}
