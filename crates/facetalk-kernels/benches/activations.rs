//! The vectorised activations against the scalar libm formulas they replace, one thread.
//!
//!   cargo bench -p facetalk-core --bench activations [-- --elements 4000000 --repeats 5]
//!
//! Nanoseconds per element for GELU (wav2vec 2.0, the denoiser's feed-forward) and Softplus(100)
//! (every NPHM MLP), value only (inference) and value with slope (the autodiff tape), and the
//! ratio scalar / vectorised measured in the same run.

use facetalk_bench_support::{bench_arg, cpu_description, median_seconds};
use facetalk_kernels::simd_math::{self, portable};

fn main() {
    let n = bench_arg("--elements", 4_000_000usize);
    let repeats = bench_arg("--repeats", 5usize);
    println!("{}", cpu_description());
    println!(
        "SIMD level: {:?}, {n} elements, one thread",
        simd_math::level()
    );
    let input = |scale: f32| -> Vec<f32> {
        (0..n)
            .map(|i| scale * (((i * 7919) % 20011) as f32 / 20011.0 - 0.5))
            .collect()
    };
    type Kernels = (
        fn(f32) -> (f32, f32),
        fn(&mut [f32]),
        fn(&mut [f32], &mut [f32]),
    );
    let cases: [(&str, f32, Kernels); 2] = [
        (
            "GELU",
            12.0,
            (
                portable::gelu_value_and_slope,
                simd_math::gelu,
                simd_math::gelu_with_slope,
            ),
        ),
        (
            "Softplus(100)",
            0.6,
            (
                portable::softplus100_value_and_slope,
                simd_math::softplus100,
                simd_math::softplus100_with_slope,
            ),
        ),
    ];
    for (name, scale, (scalar, value, value_and_slope)) in cases {
        let x = input(scale);
        let mut v = x.clone();
        let mut s = vec![0.0f32; n];
        let mut time = |f: &mut dyn FnMut(&mut [f32], &mut [f32])| {
            median_seconds(repeats, || {
                v.copy_from_slice(&x);
                f(&mut v, &mut s);
            }) * 1e9
                / n as f64
        };
        let scalar_value = time(&mut |v, _| v.iter_mut().for_each(|e| *e = scalar(*e).0));
        let simd_value = time(&mut |v, _| value(v));
        let scalar_both = time(&mut |v, s| {
            for (e, d) in v.iter_mut().zip(s) {
                (*e, *d) = scalar(*e);
            }
        });
        let simd_both = time(&mut |v, s| value_and_slope(v, s));
        println!(
            "{name:<14} value: scalar {scalar_value:6.2} ns, vectorised {simd_value:6.2} ns \
             ({:4.1}x) | value and slope: scalar {scalar_both:6.2} ns, vectorised \
             {simd_both:6.2} ns ({:4.1}x)",
            scalar_value / simd_value,
            scalar_both / simd_both
        );
    }
}
