//! Parity of both head models with the original PyTorch classes (tests/fixtures/nphm).

use std::path::PathBuf;

use burn::prelude::*;
use facetalk_nphm::{EvalOptions, HeadModel, NphmModel, Variant, load};
use facetalk_tensor::{HostTensor, TensorFile};

const TOL: f32 = 1e-5;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/nphm")
        .join(name)
}

fn open(name: &str, options: EvalOptions) -> (NphmModel, TensorFile, Device) {
    let dev = Device::flex();
    let mut model = load(fixture(name), &dev).expect("fixture loads");
    model.set_options(options);
    (model, TensorFile::open(fixture(name)).unwrap(), dev)
}

fn input<const D: usize>(io: &TensorFile, key: &str, dev: &Device) -> Tensor<D> {
    io.tensors[key].to_tensor::<D>(dev).expect("rank")
}

fn assert_close<const D: usize>(
    what: &str,
    got: Tensor<D>,
    io: &TensorFile,
    key: &str,
    tol: f32,
) -> f32 {
    let got = HostTensor::from_tensor(got);
    let want = &io.tensors[key];
    assert_eq!(got.shape, want.shape, "{what}: shape");
    let max = got
        .data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!("{what}: max abs error {max:.2e}");
    assert!(max <= tol, "{what}: max abs error {max:e} > {tol:e}");
    max
}

/// Exact evaluation: no member skipped, one chunk (the quirk is defined per chunk).
fn exact() -> EvalOptions {
    EvalOptions {
        chunk_points: 1 << 20,
        member_weight_threshold: 0.0,
        forward_eval_quirk: false,
        host: true,
    }
}

#[test]
fn forward_model_matches_original() {
    let (model, io, dev) = open("forward_small.safetensors", exact());
    assert_eq!(model.info().variant, Variant::Forward);
    assert_eq!(
        (model.info().identity_dim, model.info().expression_dim),
        (168, 16)
    );
    let id = model.identity(input(&io, "in.z_id", &dev)).unwrap();
    assert_close("anchors", id.anchors.clone(), &io, "out.anchors", TOL);
    let x = input::<2>(&io, "in.x_canonical", &dev);
    let sdf = model.canonical_sdf(x.clone(), &id).unwrap();
    assert_close("sdf", sdf, &io, "out.sdf", TOL);
    let ex = model.expression(&id, input(&io, "in.z_ex", &dev)).unwrap();
    let d = model.deform(x.clone(), &ex).unwrap();
    assert!(d.hyper.is_none());
    assert_close(
        "offsets",
        d.offsets.clone(),
        &io,
        "out.offsets_forward",
        TOL,
    );
    assert_close("posed points", x + d.offsets, &io, "out.x_posed", TOL);
}

#[test]
fn forward_eval_quirk_is_opt_in() {
    let (model, io, dev) = open(
        "forward_small.safetensors",
        EvalOptions {
            forward_eval_quirk: true,
            ..exact()
        },
    );
    let id = model.identity(input(&io, "in.z_id", &dev)).unwrap();
    let sdf = model
        .canonical_sdf(input(&io, "in.x_canonical", &dev), &id)
        .unwrap();
    assert_close("sdf with eval quirk", sdf, &io, "out.sdf_eval_quirk", TOL);
}

#[test]
fn skipping_negligible_members_keeps_parity() {
    let (model, io, dev) = open("forward_small.safetensors", EvalOptions::default());
    assert!(model.options().member_weight_threshold > 0.0);
    let id = model.identity(input(&io, "in.z_id", &dev)).unwrap();
    // Default options also split the points into chunks; the result must not change.
    let small_chunks = EvalOptions {
        chunk_points: 300,
        ..EvalOptions::default()
    };
    let (chunked_model, _, _) = open("forward_small.safetensors", small_chunks);
    for m in [&model, &chunked_model] {
        let sdf = m
            .canonical_sdf(input(&io, "in.x_canonical", &dev), &id)
            .unwrap();
        assert_close("sdf, negligible members skipped", sdf, &io, "out.sdf", TOL);
    }
}

#[test]
fn backward_model_matches_original() {
    let (model, io, dev) = open("backward_small.safetensors", exact());
    let info = model.info().clone();
    assert_eq!(info.variant, Variant::Backward);
    assert_eq!(
        (info.n_hyper, info.neighbours, info.blend_std),
        (2, Some(8), Some(4.0))
    );
    let id = model.identity(input(&io, "in.z_geo", &dev)).unwrap();
    assert_close("anchors", id.anchors.clone(), &io, "out.anchors", TOL);
    let x = input::<2>(&io, "in.x_posed", &dev);
    let ex = model.expression(&id, input(&io, "in.z_exp", &dev)).unwrap();
    let d = model.deform(x.clone(), &ex).unwrap();
    assert_close(
        "offsets",
        d.offsets.clone(),
        &io,
        "out.offsets_backward",
        TOL,
    );
    let hyper = d.hyper.expect("backward models have hyper coordinates");
    assert_close(
        "hyper coordinates",
        hyper.clone(),
        &io,
        "out.hyper_coords",
        TOL,
    );
    let canonical = Tensor::cat(vec![x.clone() + d.offsets, hyper], 1);
    assert_close(
        "canonical queries",
        canonical.clone(),
        &io,
        "out.queries_canonical",
        TOL,
    );
    let sdf = model.canonical_sdf(canonical, &id).unwrap();
    assert_close("canonical sdf", sdf, &io, "out.sdf", TOL);
    let posed = model.posed_sdf(x, &id, &ex).unwrap();
    assert_close("posed sdf", posed, &io, "out.sdf", TOL);
}

#[test]
fn backward_model_in_chunks_matches_original() {
    let mut options = exact();
    options.chunk_points = 500;
    let (model, io, dev) = open("backward_small.safetensors", options);
    let id = model.identity(input(&io, "in.z_geo", &dev)).unwrap();
    let ex = model.expression(&id, input(&io, "in.z_exp", &dev)).unwrap();
    let posed = model
        .posed_sdf(input(&io, "in.x_posed", &dev), &id, &ex)
        .unwrap();
    assert_close("posed sdf in chunks of 500", posed, &io, "out.sdf", TOL);
}

#[test]
fn forward_model_has_no_posed_sdf_and_codes_are_checked() {
    let (model, io, dev) = open("forward_small.safetensors", exact());
    let id = model.identity(input(&io, "in.z_id", &dev)).unwrap();
    let ex = model.expression(&id, input(&io, "in.z_ex", &dev)).unwrap();
    let e = model
        .posed_sdf(input(&io, "in.x_canonical", &dev), &id, &ex)
        .unwrap_err();
    assert!(e.to_string().contains("forward"), "{e}");
    let e = model
        .identity(Tensor::zeros([167], &dev))
        .unwrap_err()
        .to_string();
    assert!(e.contains("167") && e.contains("168"), "{e}");
    let e = model
        .expression(&id, Tensor::zeros([200], &dev))
        .unwrap_err()
        .to_string();
    assert!(e.contains("200") && e.contains("16"), "{e}");
    let e = model
        .canonical_sdf(Tensor::zeros([4, 5], &dev), &id)
        .unwrap_err()
        .to_string();
    assert!(e.contains("[4, 5]"), "{e}");
}
