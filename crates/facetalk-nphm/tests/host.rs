//! Fitting's SDF term on host slices against Burn's tape: the backward NPHM's posed SDF
//! against the original's outputs and, with its gradient w.r.t. the codes, against the tape;
//! the parametric head's (forward mode) against the tape.

use std::path::PathBuf;

use burn::prelude::*;
use facetalk_nphm::loader::random;
use facetalk_nphm::{
    Architecture, EvalOptions, HeadModel, HostPosedSdf, IdentityState, NphmModel, ParametricHead,
    PosedSdfGradient, PosedSdfWithGradient, load,
};
use facetalk_tensor::{SeededRng, TensorFile};
use facetalk_test_support::max_abs_diff;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/nphm/backward_small.safetensors")
}

fn host_path(model: &NphmModel, id: &IdentityState) -> HostPosedSdf {
    model
        .host_posed_sdf(id)
        .unwrap()
        .expect("a backward model on the CPU has a host path")
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// The small backward fixture's model, its tensors and its identity, on the CPU.
fn small_fixture() -> (NphmModel, TensorFile, IdentityState) {
    let dev = Device::flex();
    let model = load(fixture(), &dev).unwrap();
    let io = TensorFile::open(fixture()).unwrap();
    let id = model
        .identity(io.tensors["in.z_geo"].to_tensor::<1>(&dev).unwrap())
        .unwrap();
    (model, io, id)
}

#[test]
fn host_posed_sdf_matches_original() {
    let (model, io, id) = small_fixture();
    let x = &io.tensors["in.x_posed"].data;
    let frame = vec![0u32; x.len() / 3];
    let out = host_path(&model, &id).evaluate(x, &frame, &io.tensors["in.z_exp"].data, None);
    let err = max_abs_diff(&out.sdf, &io.tensors["out.sdf"].data);
    eprintln!("host posed sdf: max abs error {err:.2e}");
    assert!(err <= 1e-5, "{err}");
    assert!(out.codes.is_empty(), "no gradient was asked for");
}

/// The deformation and the canonical SDF alone (meshing evaluates them apart, with the
/// facial smoothing between): the original's offsets, hyper coordinates and SDF.
#[test]
fn host_deformation_and_canonical_sdf_match_original() {
    let (model, io, id) = small_fixture();
    let host = host_path(&model, &id);
    let x = &io.tensors["in.x_posed"].data;
    let p = x.len() / 3;
    let out = host.deform(x, &vec![0; p], &io.tensors["in.z_exp"].data);
    let width = out.len() / p;
    let column = |r: std::ops::Range<usize>| -> Vec<f32> {
        out.chunks_exact(width)
            .flat_map(|row| row[r.clone()].to_vec())
            .collect()
    };
    let offsets = max_abs_diff(&column(0..3), &io.tensors["out.offsets_backward"].data);
    let hyper = max_abs_diff(&column(3..width), &io.tensors["out.hyper_coords"].data);
    let queries = &io.tensors["out.queries_canonical"].data;
    let sdf = max_abs_diff(&host.canonical_sdf(queries), &io.tensors["out.sdf"].data);
    eprintln!("offsets {offsets:.2e}, hyper {hyper:.2e}, canonical sdf {sdf:.2e}");
    assert!(offsets <= 1e-5 && hyper <= 1e-5 && sdf <= 1e-5);
}

/// The tape's SDF and dL/dcodes for L = sum of sdf^2 / 2, point p in frame `frame[p]` of
/// `codes` [frames, d].
fn tape_gradient(
    model: &impl HeadModel,
    id: &IdentityState,
    points: &[f32],
    frame: &[u32],
    codes: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let dev = id.code.device();
    let d = model.info().expression_dim;
    let p = frame.len();
    let theta = Tensor::<2>::from_data(TensorData::new(codes.to_vec(), [codes.len() / d, d]), &dev)
        .require_grad();
    let frame_ids = Tensor::<1, Int>::from_data(
        TensorData::new(frame.iter().map(|&f| f as i64).collect::<Vec<_>>(), [p]),
        &dev,
    );
    let x = Tensor::<2>::from_data(TensorData::new(points.to_vec(), [p, 3]), &dev);
    let sdf = model
        .posed_sdf_frames(x, frame_ids, id, theta.clone())
        .unwrap();
    let grads = (sdf.clone() * sdf.clone()).sum().div_scalar(2.0).backward();
    (values(sdf), values(theta.grad(&grads).unwrap()))
}

/// SDF and dL/dcodes for L = sum of sdf^2 / 2 over points of `frames` frames, host against the
/// tape: returns the largest gradient error relative to the largest gradient.
fn gradient_against_tape(
    model: &NphmModel,
    id_code: Vec<f32>,
    points: &[f32],
    frames: usize,
) -> f32 {
    let dev = Device::flex().autodiff();
    let info = model.info().clone();
    let id = model
        .identity(Tensor::from_data(
            TensorData::new(id_code, [info.identity_dim]),
            &dev,
        ))
        .unwrap();
    let id = IdentityState {
        code: id.code.detach(),
        anchors: id.anchors.detach(),
    };
    let d = info.expression_dim;
    let mut rng = SeededRng::new(7);
    let codes = rng.normal_vec(frames * d, 0.3);
    let p = points.len() / 3;
    let frame: Vec<u32> = (0..p).map(|i| (i * frames / p) as u32).collect();

    let (tape_sdf, tape_grad) = tape_gradient(model, &id, points, &frame, &codes);

    let out = host_path(model, &id).evaluate(points, &frame, &codes, Some(&|v: f32| v));
    let sdf_err = max_abs_diff(&out.sdf, &tape_sdf);
    assert!(sdf_err <= 1e-5, "sdf: max abs error {sdf_err}");
    let scale = tape_grad.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    assert!(scale > 0.0, "the gradient reaches the codes");
    max_abs_diff(&out.codes, &tape_grad) / scale
}

#[test]
fn host_code_gradient_matches_the_tape() {
    let dev = Device::flex().autodiff();
    let model = load(fixture(), &dev).unwrap().valid();
    let io = TensorFile::open(fixture()).unwrap();
    let err = gradient_against_tape(
        &model,
        io.tensors["in.z_geo"].data.clone(),
        &io.tensors["in.x_posed"].data,
        3,
    );
    eprintln!("small model: gradient error {err:.2e} of the largest");
    assert!(err <= 1e-4, "{err}");
}

/// The full-size architecture (39 anchors, 8 neighbours, hidden 512 / 200) on points in the
/// head's box, in more than one chunk.
#[test]
fn host_code_gradient_matches_the_tape_at_full_size() {
    let dev = Device::flex().autodiff();
    let model = random(&Architecture::dphm_backward(), 3, &dev).valid();
    let mut rng = SeededRng::new(5);
    let id_code = rng.normal_vec(model.info().identity_dim, 0.1);
    let (lo, hi) = ([-0.55f64, -0.50, -0.95], [0.55f64, 0.75, 0.40]);
    let points: Vec<f32> = (0..2500 * 3)
        .map(|i| (lo[i % 3] + (hi[i % 3] - lo[i % 3]) * rng.uniform()) as f32)
        .collect();
    let err = gradient_against_tape(&model, id_code, &points, 4);
    eprintln!("full size: gradient error {err:.2e} of the largest");
    assert!(err <= 1e-4, "{err}");
}

/// SDF and gradient (L1 slope, as fitting's) equal on 1 and 3 threads.
fn same_on_one_and_three_threads(
    host: &dyn PosedSdfWithGradient,
    points: &[f32],
    frame: &[u32],
    codes: &[f32],
) {
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| host.evaluate(points, frame, codes, Some(&|v: f32| v.signum())))
    };
    let one = run(1);
    assert_eq!(one, run(3));
    assert_eq!(one.codes.len(), codes.len());
}

#[test]
fn host_results_do_not_depend_on_the_number_of_threads() {
    let dev = Device::flex();
    let model = random(&Architecture::dphm_backward(), 3, &dev);
    let mut rng = SeededRng::new(9);
    let info = model.info().clone();
    let id = model
        .identity(Tensor::from_data(
            TensorData::new(rng.normal_vec(info.identity_dim, 0.1), [info.identity_dim]),
            &dev,
        ))
        .unwrap();
    let host = host_path(&model, &id);
    let points: Vec<f32> = (0..5000 * 3).map(|_| rng.uniform() as f32 - 0.5).collect();
    let frame: Vec<u32> = (0..5000).map(|i| (i / 1000) as u32).collect();
    let codes = rng.normal_vec(5 * info.expression_dim, 0.3);
    same_on_one_and_three_threads(&host, &points, &frame, &codes);
}

#[test]
fn the_tape_is_used_where_asked_or_where_there_is_no_host_path() {
    let dev = Device::flex();
    let mut model = load(fixture(), &dev).unwrap();
    let io = TensorFile::open(fixture()).unwrap();
    let id = model
        .identity(io.tensors["in.z_geo"].to_tensor::<1>(&dev).unwrap())
        .unwrap();
    model.set_options(EvalOptions {
        host: false,
        ..EvalOptions::default()
    });
    assert!(model.host_posed_sdf(&id).unwrap().is_none());
    let forward_fixture = fixture().with_file_name("forward_small.safetensors");
    let forward = load(&forward_fixture, &dev).unwrap();
    let info = forward.info().clone();
    let id = forward
        .identity(Tensor::zeros([info.identity_dim], &dev))
        .unwrap();
    assert!(forward.host_posed_sdf(&id).unwrap().is_none());
}

/// A parametric head's identity, `frames` expressions in the parameters' ranges and `points`
/// around the face (lips, jaw, lids, brows: every part an expression moves), point p in frame
/// p * frames / points.
fn parametric_window(
    head: &ParametricHead,
    device: &Device,
    frames: usize,
    points: usize,
) -> (IdentityState, Vec<f32>, Vec<f32>, Vec<u32>) {
    let info = head.info().clone();
    let mut rng = SeededRng::new(11);
    let id_code: Vec<f32> = (0..info.identity_dim)
        .map(|_| 2.0 * rng.uniform() as f32 - 1.0)
        .collect();
    let id = head
        .identity(Tensor::from_data(
            TensorData::new(id_code, [info.identity_dim]),
            device,
        ))
        .unwrap();
    let d = info.expression_dim;
    let codes: Vec<f32> = (0..frames * d)
        .map(|i| {
            let u = rng.uniform() as f32;
            if i % d == d - 1 { 2.0 * u - 1.0 } else { u }
        })
        .collect();
    let (lo, hi) = ([-0.3f64, -0.45, -0.1], [0.3f64, 0.3, 0.35]);
    let xyz: Vec<f32> = (0..points * 3)
        .map(|i| (lo[i % 3] + (hi[i % 3] - lo[i % 3]) * rng.uniform()) as f32)
        .collect();
    let frame = (0..points).map(|i| (i * frames / points) as u32).collect();
    (id, codes, xyz, frame)
}

#[test]
fn parametric_head_code_gradient_matches_the_tape() {
    let dev = Device::flex().autodiff();
    let head = ParametricHead::new(&dev);
    let (frames, p) = (4, 3000);
    let (id, codes, points, frame) = parametric_window(&head, &dev, frames, p);
    let d = head.info().expression_dim;

    let (tape_sdf, tape_grad) = tape_gradient(&head, &id, &points, &frame, &codes);

    let host = head
        .host_sdf_term(&id)
        .unwrap()
        .expect("the parametric head on the CPU has a host SDF term");
    let out = host.evaluate(&points, &frame, &codes, Some(&|v: f32| v));
    let sdf_err = max_abs_diff(&out.sdf, &tape_sdf);
    assert!(sdf_err <= 1e-5, "sdf: max abs error {sdf_err}");
    // The values are the per-point path's, bit for bit.
    let plain = host.evaluate(&points, &frame, &codes, None);
    assert_eq!(
        plain,
        PosedSdfGradient {
            sdf: out.sdf.clone(),
            codes: vec![]
        }
    );
    let scale = tape_grad.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    let err = max_abs_diff(&out.codes, &tape_grad) / scale;
    eprintln!("parametric head: sdf error {sdf_err:.2e}, gradient error {err:.2e} of the largest");
    // Every parameter is reached (each moves some of these points).
    for k in 0..d {
        assert!(
            (0..frames).any(|f| out.codes[f * d + k] != 0.0),
            "parameter {k}"
        );
    }
    assert!(err <= 1e-4, "{err}");
}

#[test]
fn parametric_head_results_do_not_depend_on_the_number_of_threads() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let (id, codes, points, frame) = parametric_window(&head, &dev, 5, 5000);
    let host = head.host_sdf_term(&id).unwrap().unwrap();
    same_on_one_and_three_threads(host.as_ref(), &points, &frame, &codes);
    let mut tape_head = head.clone();
    tape_head.options.host = false;
    assert!(tape_head.host_sdf_term(&id).unwrap().is_none());
}

/// Central differences of `f` [P, width] at `x` [P, 3] along each axis: [P, width x 3], row k
/// of a point's block d f_k / dx.
fn central_differences(f: impl Fn(&[f32]) -> Vec<f32>, x: &[f32], width: usize) -> Vec<f32> {
    let (h, n) = (2e-4f32, x.len() / 3);
    let mut jacobian = vec![0.0f32; n * width * 3];
    for axis in 0..3 {
        let shifted = |s: f32| -> Vec<f32> {
            let mut y = x.to_vec();
            y.iter_mut().skip(axis).step_by(3).for_each(|v| *v += s);
            f(&y)
        };
        let (plus, minus) = (shifted(h), shifted(-h));
        for p in 0..n {
            for k in 0..width {
                jacobian[p * width * 3 + k * 3 + axis] =
                    (plus[p * width + k] - minus[p * width + k]) / (2.0 * h);
            }
        }
    }
    jacobian
}

/// Correspondence tracking's derivatives w.r.t. the points: the deformation's Jacobian and the
/// canonical SDF's gradient, against central differences on the fixture.
#[test]
fn host_point_derivatives_match_central_differences() {
    let (model, io, id) = small_fixture();
    let host = host_path(&model, &id);
    let x: Vec<f32> = io.tensors["in.x_posed"].data[..3 * 64].to_vec();
    let code = &io.tensors["in.z_exp"].data;
    let code = &code[..host.expression_dim()];
    let d_pos = 3 + host.n_hyper();
    let (out, jacobian) = host.deform_with_jacobian(&x, code);
    let frame = vec![0u32; x.len() / 3];
    assert_eq!(out, host.deform(&x, &frame, code), "the same forward pass");
    let deform = |y: &[f32]| host.deform(y, &frame, code);
    let numeric = central_differences(deform, &x, d_pos);
    let scale = numeric.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let err = max_abs_diff(&jacobian, &numeric);
    eprintln!("deformation Jacobian: max abs error {err:.2e} of {scale:.2e}");
    assert!(err <= 2e-2 * scale, "{err} of {scale}");

    // Canonical queries: the deformed points, moved along the three spatial axes only.
    let (sdf, gradient) = host.canonical_sdf_with_gradient(&out);
    assert_eq!(sdf, host.canonical_sdf(&out));
    let spatial = |q: &[f32]| -> Vec<f32> {
        let full: Vec<f32> = q
            .chunks_exact(3)
            .zip(out.chunks_exact(d_pos))
            .flat_map(|(xyz, o)| xyz.iter().chain(&o[3..]).copied().collect::<Vec<_>>())
            .collect();
        host.canonical_sdf(&full)
    };
    let xyz: Vec<f32> = out
        .chunks_exact(d_pos)
        .flat_map(|o| o[..3].to_vec())
        .collect();
    let numeric = central_differences(spatial, &xyz, 1);
    let analytic: Vec<f32> = gradient
        .chunks_exact(d_pos)
        .flat_map(|g| g[..3].to_vec())
        .collect();
    // The kNN blend is smooth only between switches of the neighbour set (and of the widest
    // neighbour, which sets its width): a difference across one is off (13 of the 64 points
    // with a step of 1e-3, 3 with 2e-4), so most points, not all, must agree.
    let scale = numeric.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let agree = analytic
        .chunks_exact(3)
        .zip(numeric.chunks_exact(3))
        .filter(|(a, n)| max_abs_diff(a, n) <= 1e-3 * scale)
        .count();
    let points = analytic.len() / 3;
    eprintln!("canonical SDF gradient: {agree} of {points} points within 1e-3 of {scale:.2e}");
    assert!(agree * 10 >= points * 8, "{agree} of {points}");
}
