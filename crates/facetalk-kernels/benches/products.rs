//! Host linear layers in f32 (the gemm crate) and bf16 ([`facetalk_kernels::bf16`]) at wav2vec
//! 2.0 base's shapes, measured in the same run.
//!
//!   cargo bench -p facetalk-core --bench products [-- --repeats 5 --threads 1]
//!
//! GFLOP/s per layer shape and the bf16 / f32 speed ratio. Without AVX512-BF16 the bf16 rows run
//! the rounded operands through the f32 gemm (no faster).

use facetalk_bench_support::{bench_arg, cpu_description, median_seconds};
use facetalk_kernels::bf16::{Precision, hardware_bf16};
use facetalk_kernels::host::{HostLinear, Parallelism};
use facetalk_tensor::SeededRng;

fn main() {
    let repeats = bench_arg("--repeats", 5usize);
    let threads = bench_arg("--threads", 1usize);
    println!("{}", cpu_description());
    println!("{threads} thread(s); bf16 kernel: {}", hardware_bf16());
    let parallelism = if threads == 1 {
        Parallelism::None
    } else {
        Parallelism::Rayon(threads)
    };
    let mut rng = SeededRng::new(1);
    // (what, rows, inputs, outputs): 10 s of audio, 499 frames.
    let shapes = [
        ("query/key/value 768 -> 2304", 499, 768, 2304),
        ("feed-forward in 768 -> 3072", 499, 768, 3072),
        ("feed-forward out 3072 -> 768", 499, 3072, 768),
        ("conv layer 2, 3 x 512 -> 512", 15_999, 1536, 512),
        ("conv layer 6, 2 x 512 -> 512", 999, 1024, 512),
        // The paper-size denoiser: 4 s of audio, the guided and the null pass (192 rows).
        ("denoiser query/key/value 256 -> 768", 192, 256, 768),
        ("denoiser feed-forward in 256 -> 1024", 192, 256, 1024),
        ("denoiser feed-forward out 1024 -> 256", 192, 1024, 256),
    ];
    for (what, rows, inputs, outputs) in shapes {
        let weight = rng.normal_vec(inputs * outputs, 0.03);
        let x = rng.normal_vec(rows * inputs, 1.0);
        let mut out = vec![0.0; rows * outputs];
        let flop = 2.0 * (rows * inputs * outputs) as f64;
        let mut seconds = Vec::new();
        for precision in [Precision::F32, Precision::Bf16] {
            let layer =
                HostLinear::new(inputs, outputs, weight.clone(), None).with_precision(precision);
            seconds.push(median_seconds(repeats, || {
                layer.forward(&x, &mut out, parallelism)
            }));
        }
        println!(
            "{what}, {rows} rows: f32 {:6.1} GFLOP/s, bf16 {:6.1} GFLOP/s, {:.2}x",
            flop / seconds[0] / 1e9,
            flop / seconds[1] / 1e9,
            seconds[0] / seconds[1]
        );
    }
}
