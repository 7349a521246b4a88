//! Cost of fitting with the full-size backward head model and the paper's schedule.
//!
//!   cargo bench --workspace --bench fit [-- --iterations 3 --points 5000 --ops host,burn]
//!
//! Times a few iterations of one 10-frame window (5000 points per frame, the paper's numbers)
//! on a random-weight full-size backward model, and extrapolates to the paper's 500 iterations
//! and its window stride (8 new frames per window): seconds per frame. GFLOP/s counts the
//! forward pass and the backward pass to the codes (about the same again; no weight gradients).
//! `--ops`: the posed SDF on host slices (`host`, what fitting runs on the CPU) and / or through
//! Burn's tape (`burn`), in that order.

use std::time::Instant;

use burn::prelude::*;
use facetalk_bench_support::bench_arg;
use facetalk_fitting::{FitConfig, Frame, fit_sequence};
use facetalk_nphm::loader::random;
use facetalk_nphm::{Architecture, EvalOptions, HeadModel};
use facetalk_tensor::SeededRng;

fn main() {
    facetalk_bench_support::bench_allocator();
    let iterations = bench_arg("--iterations", 3);
    let points = bench_arg("--points", 5000);
    let ops = bench_arg("--ops", "host".to_string());
    let device = Device::flex().autodiff();
    let mut model = random(&Architecture::dphm_backward(), 1, &device).valid();
    let info = model.info().clone();
    let mut rng = SeededRng::new(2);
    let identity = model
        .identity(Tensor::from_data(
            TensorData::new(rng.normal_vec(info.identity_dim, 0.1), [info.identity_dim]),
            &device,
        ))
        .unwrap();
    // Points in the NPHM box: the cost does not depend on where they are.
    let (lo, hi) = ([-0.55f64, -0.50, -0.95], [0.55f64, 0.75, 0.40]);
    let config = FitConfig {
        iterations,
        points_per_frame: points,
        ..FitConfig::default()
    };
    let frames: Vec<Frame> = (0..config.window)
        .map(|f| Frame {
            number: f as u64,
            path: format!("frame_{f}").into(),
            points: (0..points)
                .map(|_| std::array::from_fn(|a| (lo[a] + (hi[a] - lo[a]) * rng.uniform()) as f32))
                .collect(),
        })
        .collect();
    for op in ops.split(',') {
        model.set_options(EvalOptions {
            chunk_points: bench_arg("--chunk", EvalOptions::default().chunk_points),
            host: match op {
                "host" => true,
                "burn" => false,
                other => panic!("--ops takes host and / or burn, not {other:?}"),
            },
            ..EvalOptions::default()
        });
        let started = Instant::now();
        fit_sequence(
            &model,
            &identity,
            &frames,
            None,
            &config,
            &device,
            None,
            |_, _, _, _| {},
        )
        .unwrap();
        let per_iteration = started.elapsed().as_secs_f64() / iterations as f64;
        let stride = config.window - config.overlap;
        let per_frame = per_iteration * FitConfig::paper().iterations as f64 / stride as f64;
        let macs = (info.identity_macs + info.expression_macs) as f64;
        let flop = 2.0 * 2.0 * macs * (points * config.window) as f64;
        println!(
            "full-size backward model ({op}), window of {} frames x {points} points: \
             {per_iteration:.2} s per iteration, {:.1} GFLOP/s; paper schedule (500 iterations, \
             {stride} new frames per window): {per_frame:.0} s per frame ({:.1} h per minute of \
             24 fps video)",
            config.window,
            flop / per_iteration / 1e9,
            per_frame * 24.0 * 60.0 / 3600.0
        );
    }
}
