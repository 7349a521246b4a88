//! Cost of the full-size head models on this CPU (random weights, real mean anchors).
//!
//!   cargo bench -p facetalk-nphm --bench nphm [-- --points 25000 --repeats 3 --chunk 4096]
//!
//! Per-query times and achieved GFLOP/s (FLOPs of the original's computation: all 40 members for the forward identity net) for
//! the forward identity net (every member, and with negligible members skipped), the forward
//! deformation net, and the full backward model (on host slices, and through Burn ops); the
//! backward model's parts that correspondence tracking evaluates (deformation with and without
//! its Jacobian, canonical SDF with and without its gradient); plus the kNN search alone and a
//! dense matmul of the same width as a ceiling. `scripts/bench_nphm_torch.py` times the same in PyTorch.

use burn::prelude::*;
use burn::tensor::Distribution;
use facetalk_bench_support::{bench_arg, median_seconds};
use facetalk_nphm::ensemble::nearest_anchors;
use facetalk_nphm::loader::random;
use facetalk_nphm::{Architecture, EvalOptions, HeadModel, NphmModel};
use facetalk_tensor::{SeededRng, TensorFile};

fn report(what: &str, seconds: f64, points: usize, flop_per_point: f64) {
    println!(
        "{what:<46} {:8.2} us/point  {:7.0} points/s  {:6.1} GFLOP/s",
        seconds / points as f64 * 1e6,
        points as f64 / seconds,
        flop_per_point * points as f64 / seconds / 1e9
    );
}

/// A full-size model with the real NPHM mean anchors (from the fixtures), so the blend weights
/// have their real sparsity.
fn model(arch: Architecture, dev: &Device) -> NphmModel {
    let anchors = TensorFile::open(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/nphm/forward_small.safetensors"
    ))
    .expect("fixture")
    .tensors["mean_anchors"]
        .data
        .clone();
    let mut m = random(&arch, 1, dev);
    match &mut m {
        NphmModel::Forward(f) => f.anchor_mlp.mean_anchors = anchors,
        NphmModel::Backward(b) => b.anchor_mlp.mean_anchors = anchors,
        // `random` builds NPHMs only; the parametric head has no anchor network.
        NphmModel::Parametric(_) => {}
    }
    m.set_options(EvalOptions {
        chunk_points: bench_arg("--chunk", EvalOptions::default().chunk_points),
        ..EvalOptions::default()
    });
    m
}

fn main() {
    facetalk_bench_support::bench_allocator();
    let points = bench_arg("--points", 25_000);
    let repeats = bench_arg("--repeats", 3);
    let dev = Device::flex();
    let mut rng = SeededRng::new(3);
    // Uniform in the NPHM mesh-extraction box: the points a grid evaluation queries.
    let (lo, hi) = ([-0.55f64, -0.50, -0.95], [0.55f64, 0.75, 0.40]);
    let xyz: Vec<f32> = (0..points * 3)
        .map(|i| (lo[i % 3] + (hi[i % 3] - lo[i % 3]) * rng.uniform()) as f32)
        .collect();
    let x = Tensor::<2>::from_data(TensorData::new(xyz.clone(), [points, 3]), &dev);
    let sync = |t: Tensor<1>| {
        let _ = t.slice(0..1).into_data();
    };

    let n = 512;
    let a = Tensor::<2>::random([points, n], Distribution::Default, &dev);
    let b = Tensor::<2>::random([n, n], Distribution::Default, &dev);
    let s = median_seconds(repeats, || {
        let _ = a.clone().matmul(b.clone()).slice([0..1, 0..1]).into_data();
    });
    report(
        &format!("dense matmul [{points}, {n}] x [{n}, {n}]"),
        s,
        points,
        2.0 * (n * n) as f64,
    );

    let fwd = model(Architecture::nphm_forward(256), &dev);
    let info = fwd.info().clone();
    let id_code = Tensor::<1>::from_data(
        TensorData::new(rng.normal_vec(info.identity_dim, 0.02), [info.identity_dim]),
        &dev,
    );
    let ex_code = Tensor::<1>::from_data(
        TensorData::new(
            rng.normal_vec(info.expression_dim, 0.1),
            [info.expression_dim],
        ),
        &dev,
    );
    let id = fwd.identity(id_code.clone()).unwrap();
    let id_flop = 2.0 * info.identity_macs as f64;
    for (label, threshold) in [
        ("forward identity, every member", 0.0f32),
        (
            "forward identity, negligible members skipped",
            EvalOptions::default().member_weight_threshold,
        ),
    ] {
        let mut m = model(Architecture::nphm_forward(256), &dev);
        m.set_options(EvalOptions {
            member_weight_threshold: threshold,
            chunk_points: bench_arg("--chunk", EvalOptions::default().chunk_points),
            ..EvalOptions::default()
        });
        let s = median_seconds(repeats, || sync(m.canonical_sdf(x.clone(), &id).unwrap()));
        report(label, s, points, id_flop);
    }
    let ex = fwd.expression(&id, ex_code.clone()).unwrap();
    let s = median_seconds(repeats, || {
        let d = fwd.deform(x.clone(), &ex).unwrap();
        let _ = d.offsets.slice([0..1, 0..1]).into_data();
    });
    report(
        "forward deformation",
        s,
        points,
        2.0 * info.expression_macs as f64,
    );

    let bwd = model(Architecture::dphm_backward(), &dev);
    let binfo = bwd.info().clone();
    let id = bwd.identity(id_code).unwrap();
    let ex = bwd.expression(&id, ex_code).unwrap();
    let s = median_seconds(repeats, || {
        sync(bwd.posed_sdf(x.clone(), &id, &ex).unwrap())
    });
    let flop = 2.0 * (binfo.identity_macs + binfo.expression_macs) as f64;
    report(
        "backward posed SDF (deformation + kNN identity)",
        s,
        points,
        flop,
    );
    // The same through Burn ops (the path autodiff and other devices take).
    let mut burn_ops = bwd.valid();
    burn_ops.set_options(EvalOptions {
        host: false,
        ..bwd.options()
    });
    let s = median_seconds(repeats, || {
        sync(burn_ops.posed_sdf(x.clone(), &id, &ex).unwrap())
    });
    report("  the same through Burn ops", s, points, flop);
    // What correspondence tracking evaluates (facetalk-mesh `correspondence`), on host slices:
    // the deformation alone and with its Jacobian w.r.t. the points, the canonical SDF alone
    // and with its gradient. A tracked frame's cost is its counts of each times these.
    let host = bwd
        .host_posed_sdf(&id)
        .unwrap()
        .expect("a host path on the CPU");
    let code: Vec<f32> = rng.normal_vec(binfo.expression_dim, 0.1);
    let frame = vec![0u32; points];
    let deformed = host.deform(&xyz, &frame, &code);
    let deform_flop = 2.0 * binfo.expression_macs as f64;
    let s = median_seconds(repeats, || {
        std::hint::black_box(host.deform(&xyz, &frame, &code));
    });
    report("host deformation", s, points, deform_flop);
    let s = median_seconds(repeats, || {
        std::hint::black_box(host.deform_with_jacobian(&xyz, &code));
    });
    let outputs = 3 + binfo.n_hyper;
    // Forward plus one backward pass (about twice the forward's products) per output.
    report(
        "  with its Jacobian (one backward pass per output)",
        s,
        points,
        deform_flop * (1 + 2 * outputs) as f64,
    );
    let id_flop = 2.0 * binfo.identity_macs as f64;
    let s = median_seconds(repeats, || {
        std::hint::black_box(host.canonical_sdf(&deformed));
    });
    report("host canonical SDF (kNN identity)", s, points, id_flop);
    let s = median_seconds(repeats, || {
        std::hint::black_box(host.canonical_sdf_with_gradient(&deformed));
    });
    report(
        "  with its gradient w.r.t. the query",
        s,
        points,
        3.0 * id_flop,
    );
    let anchors: Vec<f32> = id.anchors.clone().into_data().try_to_vec().unwrap();
    let s = median_seconds(repeats, || {
        std::hint::black_box(nearest_anchors(&xyz, &anchors, 8));
    });
    report("  of which: kNN of 39 anchors", s, points, 0.0);
}
