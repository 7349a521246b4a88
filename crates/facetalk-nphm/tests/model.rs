//! Gradients, full-size parameter counts, and loader errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_nphm::loader::random;
use facetalk_nphm::{Architecture, HeadModel, NphmError, load};
use facetalk_tensor::{HostTensor, TensorError, TensorFile, write_safetensors};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/nphm")
        .join(name)
}

fn first_rows(io: &TensorFile, key: &str, rows: usize, dev: &Device) -> Tensor<2> {
    let t = &io.tensors[key];
    let cols = t.shape[1];
    Tensor::from_data(
        TensorData::new(t.data[..rows * cols].to_vec(), [rows, cols]),
        dev,
    )
}

/// Autodiff gradient of mean posed SDF w.r.t. the expression code against central differences.
#[test]
fn expression_gradient_matches_finite_differences() {
    let dev = Device::flex().autodiff();
    let model = load(fixture("backward_small.safetensors"), &dev).unwrap();
    let io = TensorFile::open(fixture("backward_small.safetensors")).unwrap();
    let points = first_rows(&io, "in.x_posed", 512, &dev);
    let z_id = io.tensors["in.z_geo"].to_tensor::<1>(&dev).unwrap();
    let z_ex = io.tensors["in.z_exp"].data.clone();
    let id = model.identity(z_id).unwrap();
    let mean_sdf = |code: Tensor<1>| -> Tensor<1> {
        let ex = model.expression(&id, code).unwrap();
        model.posed_sdf(points.clone(), &id, &ex).unwrap().mean()
    };
    let code =
        Tensor::<1>::from_data(TensorData::new(z_ex.clone(), [z_ex.len()]), &dev).require_grad();
    let grads = mean_sdf(code.clone()).backward();
    let autodiff: Vec<f32> = code.grad(&grads).unwrap().into_data().try_to_vec().unwrap();

    let h = 5e-4f32;
    let value = |v: Vec<f32>| -> f64 {
        let n = v.len();
        mean_sdf(Tensor::from_data(TensorData::new(v, [n]), &dev)).into_scalar::<f32>() as f64
    };
    let numeric: Vec<f64> = (0..z_ex.len())
        .map(|i| {
            let (mut plus, mut minus) = (z_ex.clone(), z_ex.clone());
            plus[i] += h;
            minus[i] -= h;
            (value(plus) - value(minus)) / (2.0 * h as f64)
        })
        .collect();
    let diff: f64 = autodiff
        .iter()
        .zip(&numeric)
        .map(|(a, n)| (*a as f64 - n).powi(2))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = numeric.iter().map(|n| n * n).sum::<f64>().sqrt();
    eprintln!(
        "relative gradient error {:.2e} (|grad| = {norm:.3e})",
        diff / norm
    );
    assert!(norm > 1e-4, "the gradient must not vanish");
    assert!(diff / norm <= 1e-2, "relative error {}", diff / norm);
}

#[test]
fn identity_gradient_reaches_the_anchors_and_the_ensemble() {
    let dev = Device::flex().autodiff();
    for name in ["forward_small.safetensors", "backward_small.safetensors"] {
        let model = load(fixture(name), &dev).unwrap();
        let io = TensorFile::open(fixture(name)).unwrap();
        let key = if name.starts_with("forward") {
            "in.z_id"
        } else {
            "in.z_geo"
        };
        let code = io.tensors[key].to_tensor::<1>(&dev).unwrap().require_grad();
        let id = model.identity(code.clone()).unwrap();
        let d = 3 + model.info().n_hyper;
        let q = Tensor::<2>::from_data(TensorData::new(vec![0.05; 64 * d], [64, d]), &dev);
        let grads = model.canonical_sdf(q, &id).unwrap().sum().backward();
        let g: Vec<f32> = code.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let glob = model.info().lat_glob;
        assert!(
            g[..glob].iter().any(|v| v.abs() > 0.0),
            "{name}: z_glob gets a gradient"
        );
        assert!(
            g[glob..].iter().any(|v| v.abs() > 0.0),
            "{name}: local codes get a gradient"
        );
    }
}

#[test]
fn full_size_models_have_the_documented_parameter_counts() {
    let dev = Device::flex();
    let count = |a: Architecture| {
        let m = random(&a, 0, &dev);
        let info = m.info();
        assert_eq!((info.identity_dim, info.expression_dim), (1344, 200));
        (info.identity_params, info.expression_params)
    };
    assert_eq!(
        count(Architecture::nphm_forward(256)),
        (3_014_149, 1_361_880)
    );
    assert_eq!(count(Architecture::nphm_forward(128)).0, 2_941_573);
    assert_eq!(count(Architecture::dphm_backward()), (3_404_749, 1_603_781));
}

/// A copy of a fixture with its tensors edited.
fn edited(dir: &Path, name: &str, edit: impl FnOnce(&mut BTreeMap<String, HostTensor>)) -> PathBuf {
    let file = TensorFile::open(fixture(name)).unwrap();
    let mut tensors: BTreeMap<String, HostTensor> = file.tensors.into_iter().collect();
    edit(&mut tensors);
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let path = dir.join(name);
    let meta: BTreeMap<String, String> = file.metadata.into_iter().collect();
    write_safetensors(&path, &named, meta).unwrap();
    path
}

#[test]
fn bad_files_name_the_key_with_expected_and_found_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let dev = Device::flex();
    let broken = edited(dir.path(), "backward_small.safetensors", |t| {
        t.remove("id.deepSDFensemble.layers.5.layers.4.bias");
        t.insert(
            "ex.defDeepSDF.lin4.weight".into(),
            HostTensor::new(vec![64, 63], vec![0.0; 64 * 63]),
        );
        t.insert(
            "ex.defDeepSDF.lin9.weight".into(),
            HostTensor::new(vec![1], vec![0.0]),
        );
    });
    let e = load(&broken, &dev).unwrap_err();
    let NphmError::Tensor(TensorError::Weights { problems, .. }) = &e else {
        panic!("{e}")
    };
    assert_eq!(problems.len(), 3, "{problems:#?}");
    let text = e.to_string();
    for needle in [
        "id.deepSDFensemble.layers.5.layers.4.bias: missing (expected shape [32])",
        "ex.defDeepSDF.lin4.weight: expected shape [64, 64], found [64, 63]",
        "ex.defDeepSDF.lin9.weight: unexpected",
    ] {
        assert!(text.contains(needle), "missing `{needle}` in\n{text}");
    }

    let no_id = edited(dir.path(), "forward_small.safetensors", |t| {
        t.retain(|k, _| !k.starts_with("id.ensembled"))
    });
    let e = load(&no_id, &dev).unwrap_err().to_string();
    assert!(
        e.contains("forward_small.safetensors") && e.contains("no identity network"),
        "{e}"
    );

    let no_anchors = edited(dir.path(), "forward_small.safetensors", |t| {
        t.remove("mean_anchors");
    });
    let e = load(&no_anchors, &dev).unwrap_err().to_string();
    assert!(e.contains("mean_anchors"), "{e}");
}

#[test]
fn fast_softplus_matches_the_reference_formula_and_its_gradient_on_the_tape() {
    use facetalk_nphm::deep_sdf::softplus100;
    // [-0.4, 0.4]: both thresholds and the smooth part.
    let xs: Vec<f64> = (-40_000..=40_000).map(|i| i as f64 * 1e-5).collect();
    let reference = |x: f64| {
        if 100.0 * x > 20.0 {
            x
        } else {
            (100.0 * x).exp().ln_1p() / 100.0
        }
    };
    let x32: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
    let data = || TensorData::new(x32.clone(), [xs.len()]);
    let plain: Vec<f32> = softplus100(Tensor::<1>::from_data(data(), &Device::flex()))
        .into_data()
        .try_to_vec()
        .unwrap();
    let max = xs
        .iter()
        .zip(&plain)
        .map(|(&x, &y)| (y as f64 - reference(x)).abs())
        .fold(0.0f64, f64::max);
    // A few f32 ulps of the output (|x| <= 0.4 has an ulp of 3e-8).
    assert!(max < 1e-7, "max abs error {max:e}");

    // Recorded for autodiff, the same values bit for bit; the gradient is sigmoid(100 x).
    let x = Tensor::<1>::from_data(data(), &Device::flex().autodiff()).require_grad();
    let y = softplus100(x.clone());
    let grad: Vec<f32> = x
        .grad(&y.clone().sum().backward())
        .unwrap()
        .into_data()
        .try_to_vec()
        .unwrap();
    let y: Vec<f32> = y.into_data().try_to_vec().unwrap();
    assert_eq!(y, plain);
    let slope = xs
        .iter()
        .zip(&grad)
        .map(|(&x, &g)| (g as f64 - 1.0 / (1.0 + (-100.0 * x).exp())).abs())
        .fold(0.0f64, f64::max);
    assert!(slope < 1e-6, "taped gradient: max abs error {slope:e}");
}

#[test]
fn factored_mlp_equals_the_plain_one() {
    use facetalk_nphm::deep_sdf::DeepSdf;
    let dev = Device::flex();
    let mut params = facetalk_tensor::ParamSource::random(9, &dev);
    // A legacy-skip member MLP: input [coords (3), latent (12)] -> 32 -> 17 -> [h, inp] -> 32 -> 1.
    let mlp = DeepSdf {
        layers: vec![
            params.linear("l0", 15, 32),
            params.linear("l1", 32, 17),
            params.linear("l2", 32, 32),
            params.linear("l3", 32, 1),
        ],
        skip: Some(2),
    };
    let mut rng = facetalk_tensor::SeededRng::new(4);
    let coords =
        Tensor::<2>::from_data(TensorData::new(rng.normal_vec(50 * 3, 0.1), [50, 3]), &dev);
    let latent = Tensor::<2>::from_data(TensorData::new(rng.normal_vec(12, 0.3), [1, 12]), &dev);
    let plain = mlp.forward(Tensor::cat(
        vec![coords.clone(), latent.clone().expand([50, 12])],
        1,
    ));
    let factored = mlp.forward_factored(coords, &mlp.latent_constants(latent, true));
    let (a, b) = (
        HostTensor::from_tensor(plain),
        HostTensor::from_tensor(factored),
    );
    let max = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 1e-5, "max abs difference {max:e}");
}

#[test]
fn several_frames_in_one_call_equal_one_frame_at_a_time() {
    let dev = Device::flex();
    let model = load(fixture("backward_small.safetensors"), &dev).unwrap();
    let io = TensorFile::open(fixture("backward_small.safetensors")).unwrap();
    let id = model
        .identity(io.tensors["in.z_geo"].to_tensor(&dev).unwrap())
        .unwrap();
    let z = io.tensors["in.z_exp"].to_tensor::<1>(&dev).unwrap();
    let codes = Tensor::stack::<2>(vec![z.clone(), z.clone() * -0.5], 0);
    let points = first_rows(&io, "in.x_posed", 300, &dev);
    let frame: Vec<i64> = (0..300).map(|i| (i % 2) as i64).collect();
    let frame = Tensor::<1, Int>::from_data(TensorData::new(frame, [300]), &dev);
    let batched = HostTensor::from_tensor(
        model
            .posed_sdf_frames(points.clone(), frame, &id, codes)
            .unwrap(),
    );
    for (f, code) in [(0usize, z.clone()), (1, z * -0.5)] {
        let ex = model.expression(&id, code).unwrap();
        let single = HostTensor::from_tensor(model.posed_sdf(points.clone(), &id, &ex).unwrap());
        for i in (f..300).step_by(2) {
            assert!((batched.data[i] - single.data[i]).abs() < 1e-6, "point {i}");
        }
    }
}
