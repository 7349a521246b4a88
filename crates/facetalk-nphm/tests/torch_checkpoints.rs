//! Original checkpoints (`torch.save` files in NPHM / DPHM's layout) read without Python.
//! The fixtures in tests/fixtures/nphm/torch were written by torch from the parity fixtures'
//! weights (scripts/make_synthetic_nphm_checkpoint.py), so a converted model must hold the same
//! tensors and give the original implementation's SDF.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_nphm::convert::{self, Settings};
use facetalk_nphm::{EvalOptions, HeadModel, Variant, load};
use facetalk_tensor::{HostTensor, TensorFile};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/nphm")
}

/// Every weight of the converted file equals the parity fixture's, bit for bit, and nothing
/// else (inputs, outputs) comes along.
fn assert_same_weights(converted: &TensorFile, fixture: &TensorFile) {
    let mut want: Vec<&String> = fixture
        .tensors
        .keys()
        .filter(|k| k.starts_with("id.") || k.starts_with("ex.") || *k == "mean_anchors")
        .collect();
    let mut got: Vec<&String> = converted.tensors.keys().collect();
    want.sort();
    got.sort();
    assert_eq!(got, want);
    for k in want {
        assert_eq!(converted.tensors[k], fixture.tensors[k], "{k}");
    }
}

fn max_error<const D: usize>(got: Tensor<D>, want: &HostTensor) -> f32 {
    let got = HostTensor::from_tensor(got);
    assert_eq!(got.shape, want.shape);
    got.data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}

/// The file is named as DPHM names its checkpoint; an archive whose root folder has those 21
/// characters is one that the zip reader rejects and the reader repacks (`facetalk_tensor::torch`).
#[test]
fn backward_checkpoint_loads_where_a_head_model_is_expected() {
    let dir = fixtures().join("torch/backward");
    let checkpoint = dir.join("checkpoint_epoch_6000.tar");
    assert!(facetalk_tensor::torch::is_torch_file(&checkpoint));
    let fixture = TensorFile::open(fixtures().join("backward_small.safetensors")).unwrap();
    let converted = convert::backward(
        &checkpoint,
        Some(&dir.join("configs.yaml")),
        &dir.join("anchors_39.npy"),
    )
    .unwrap();
    assert_same_weights(&converted.file, &fixture);

    // `load` finds configs.yaml and anchors_39.npy beside the checkpoint.
    let dev = Device::flex();
    let mut model = load(&checkpoint, &dev).unwrap();
    model.set_options(EvalOptions {
        chunk_points: 1 << 20,
        member_weight_threshold: 0.0,
        forward_eval_quirk: false,
        host: true,
    });
    let info = model.info().clone();
    assert_eq!(info.variant, Variant::Backward);
    assert_eq!(
        (info.neighbours, info.blend_std, info.n_hyper),
        (Some(8), Some(4.0), 2)
    );
    let input = |k: &str| fixture.tensors[k].clone();
    let id = model
        .identity(input("in.z_geo").to_tensor::<1>(&dev).unwrap())
        .unwrap();
    let ex = model
        .expression(&id, input("in.z_exp").to_tensor::<1>(&dev).unwrap())
        .unwrap();
    let x = input("in.x_posed").to_tensor::<2>(&dev).unwrap();
    let sdf = model.posed_sdf(x, &id, &ex).unwrap();
    let err = max_error(sdf, &fixture.tensors["out.sdf"]);
    assert!(err < 1e-5, "posed SDF off the original by {err:e}");

    // The latent tables come through row for row.
    let tables = TensorFile::open(dir.join("tables.safetensors")).unwrap();
    assert_eq!(
        converted.identity_codes.as_ref(),
        Some(&tables.tensors["identity"])
    );
    assert_eq!(
        converted.expression_codes.as_ref(),
        Some(&tables.tensors["expression"])
    );
}

#[test]
fn forward_checkpoints_convert_from_their_two_halves() {
    let dir = fixtures().join("torch/forward");
    let fixture = TensorFile::open(fixtures().join("forward_small.safetensors")).unwrap();
    let converted = convert::forward(
        &dir.join("identity.tar"),
        &dir.join("expression.tar"),
        &dir.join("anchors_39.npy"),
    )
    .unwrap();
    assert_same_weights(&converted.file, &fixture);
    let model = facetalk_nphm::loader::from_tensor_file(&converted.file, &Device::flex()).unwrap();
    assert_eq!(model.info().variant, Variant::Forward);
    let tables = TensorFile::open(dir.join("tables.safetensors")).unwrap();
    assert_eq!(
        converted.expression_codes.as_ref(),
        Some(&tables.tensors["expression"])
    );

    // One half where a whole model is expected: the error says how to combine them.
    let e = load(dir.join("identity.tar"), &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("identity.tar") && e.contains("convert-nphm forward"),
        "{e}"
    );
}

fn copy(from: &Path, to: &Path, bytes: Option<usize>) {
    let data = std::fs::read(from).unwrap();
    std::fs::write(to, &data[..bytes.unwrap_or(data.len())]).unwrap();
}

#[test]
fn broken_or_incomplete_checkpoints_fail_with_the_file_named() {
    let dir = fixtures().join("torch/backward");
    let tmp = tempfile::tempdir().unwrap();
    let lone = tmp.path().join("checkpoint.tar");
    copy(&dir.join("checkpoint_epoch_6000.tar"), &lone, None);
    let e = load(&lone, &Device::flex()).unwrap_err().to_string();
    assert!(
        e.contains("checkpoint.tar") && e.contains("anchors_39.npy"),
        "{e}"
    );

    // Truncated: the zip's directory is gone, then half the archive.
    copy(
        &dir.join("anchors_39.npy"),
        &tmp.path().join("anchors_39.npy"),
        None,
    );
    let size = std::fs::metadata(&lone).unwrap().len() as usize;
    for keep in [size - 100, size / 2, 64] {
        copy(&dir.join("checkpoint_epoch_6000.tar"), &lone, Some(keep));
        let e = load(&lone, &Device::flex()).unwrap_err().to_string();
        assert!(
            e.contains("checkpoint.tar") && e.contains("not a readable PyTorch checkpoint"),
            "{keep} bytes: {e}"
        );
    }

    // A checkpoint without the expected entry lists what it has.
    let e = convert::backward(
        &dir.join("../forward/identity.tar"),
        None,
        &dir.join("anchors_39.npy"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no `id_decoder`") && e.contains("decoder_state_dict"),
        "{e}"
    );
}

#[test]
fn settings_are_found_anywhere_in_the_yaml() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("configs.yaml");
    std::fs::write(
        &path,
        "training:\n  lr: 0.0005\ndecoder:\n  id:\n    num_neighbors: 12\n    blend_std: 2\n",
    )
    .unwrap();
    assert_eq!(
        convert::read_settings(&path).unwrap(),
        Settings {
            nneigh: Some(12),
            blend_std: Some(2.0),
            n_hyper: None
        }
    );
    std::fs::write(&path, "decoder:\n  nneigh: eight\n").unwrap();
    let e = convert::read_settings(&path).unwrap_err().to_string();
    assert!(e.contains("configs.yaml") && e.contains("nneigh"), "{e}");
    std::fs::write(&path, "decoder: [unclosed\n").unwrap();
    assert!(convert::read_settings(&path).is_err());
}
