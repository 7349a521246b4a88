//! `facetalk query` and `facetalk info` through the binary, on the NPHM fixtures.

mod common;

use std::path::Path;

use common::{facetalk, fixture};
use facetalk_tensor::{TensorFile, write_npy};
use facetalk_test_support::max_diff;

fn write_bin(path: &Path, v: &[f32]) {
    std::fs::write(
        path,
        v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>(),
    )
    .unwrap();
}

#[test]
fn query_reproduces_the_backward_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let model = fixture("backward_small.safetensors");
    let io = TensorFile::open(&model).unwrap();
    let (id, ex, pts, out) = (
        dir.path().join("id.bin"),
        dir.path().join("ex.npy"),
        dir.path().join("points.npy"),
        dir.path().join("q.safetensors"),
    );
    write_bin(&id, &io.tensors["in.z_geo"].data);
    write_npy(&ex, &io.tensors["in.z_exp"]).unwrap();
    write_npy(&pts, &io.tensors["in.x_posed"]).unwrap();
    let path = |p: &Path| p.to_str().unwrap().to_string();
    let query = |out: &Path| {
        facetalk(&[
            "query",
            "--nphm",
            &path(&model),
            "--id",
            &path(&id),
            "--expression",
            &path(&ex),
            "--points",
            &path(&pts),
            "-o",
            &path(out),
        ])
    };
    let o = query(&out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = TensorFile::open(&out).unwrap();
    for (key, want) in [
        ("sdf", "out.sdf"),
        ("offsets", "out.offsets_backward"),
        ("hyper", "out.hyper_coords"),
        ("anchors", "out.anchors"),
    ] {
        let d = max_diff(&got.tensors[key], &io.tensors[want]);
        assert!(d <= 1e-5, "{key}: {d}");
    }

    // A code of the wrong length names the file and both lengths.
    write_bin(&id, &io.tensors["in.z_geo"].data[..100]);
    let o = query(&dir.path().join("never.safetensors"));
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("id.bin") && stderr.contains("100") && stderr.contains("168"),
        "{stderr}"
    );
    assert!(!dir.path().join("never.safetensors").exists());
}

#[test]
fn info_describes_both_variants() {
    for (name, variant) in [
        ("forward_small.safetensors", "forward"),
        ("backward_small.safetensors", "backward"),
    ] {
        let o = facetalk(&["info", fixture(name).to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains(&format!("NPHM {variant} head model")),
            "{text}"
        );
        assert!(
            text.contains("identity code      168 = 8 global + 40 x 4 local"),
            "{text}"
        );
        assert!(text.contains("expression code    16"), "{text}");
    }
}

/// The original checkpoints (tests/fixtures/nphm/torch, written by torch) through the binary:
/// `convert-nphm` gives the fixture's model and code rows, `info` lists a checkpoint, and a
/// backward checkpoint answers `query --nphm` as the converted file does.
#[test]
fn torch_checkpoints_convert_describe_and_query() {
    let dir = tempfile::tempdir().unwrap();
    let torch = fixture("torch/backward");
    let checkpoint = torch.join("checkpoint_epoch_6000.tar");
    let out = dir.path().join("nphm.safetensors");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let convert = |extra: &[&str], out: &Path| {
        let (checkpoint, anchors, out) = (s(&checkpoint), s(&torch.join("anchors_39.npy")), s(out));
        let mut args = vec!["convert-nphm", "backward", "--checkpoint", &checkpoint];
        args.extend(["--anchors", &anchors, "-o", &out]);
        args.extend(extra);
        facetalk(&args)
    };
    let codes_dir = s(dir.path());
    let o = convert(
        &[
            "--export-identity",
            "2",
            "--export-expression",
            "4",
            "--codes-dir",
            &codes_dir,
        ],
        &out,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let converted = TensorFile::open(&out).unwrap();
    let reference = TensorFile::open(fixture("backward_small.safetensors")).unwrap();
    assert_eq!(
        converted.tensors["id.mlp_pos.4.weight"],
        reference.tensors["id.mlp_pos.4.weight"]
    );
    let tables = TensorFile::open(torch.join("tables.safetensors")).unwrap();
    let row = TensorFile::open(dir.path().join("identity_2.safetensors")).unwrap();
    assert_eq!(
        row.tensors["identity"].data,
        tables.tensors["identity"].data[2 * 168..3 * 168]
    );
    assert!(dir.path().join("expression_4.safetensors").exists());

    // A row past the table is refused before anything is written.
    let o = convert(
        &["--export-identity", "5"],
        &dir.path().join("never.safetensors"),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("row 5"), "{stderr}");
    assert!(!dir.path().join("never.safetensors").exists());

    let o = facetalk(&["info", &s(&checkpoint)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for want in [
        "PyTorch checkpoint",
        "epoch",
        "= 6000",
        "id_decoder",
        "NPHM backward head model",
    ] {
        assert!(text.contains(want), "{want}: {text}");
    }
    let o = facetalk(&["info", &s(&fixture("torch/forward/identity.tar"))]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && text.contains("decoder_state_dict")
            && text.contains("convert-nphm forward"),
        "{text}"
    );

    // The checkpoint itself as --nphm: the same SDF as the converted file.
    let (id, ex, pts) = (
        dir.path().join("id.bin"),
        dir.path().join("ex.npy"),
        dir.path().join("points.npy"),
    );
    write_bin(&id, &reference.tensors["in.z_geo"].data);
    write_npy(&ex, &reference.tensors["in.z_exp"]).unwrap();
    write_npy(&pts, &reference.tensors["in.x_posed"]).unwrap();
    let mut sdf = Vec::new();
    for (model, name) in [(&checkpoint, "a"), (&out, "b")] {
        let q = dir.path().join(format!("{name}.safetensors"));
        let o = facetalk(&[
            "query",
            "--nphm",
            &s(model),
            "--id",
            &s(&id),
            "--expression",
            &s(&ex),
            "--points",
            &s(&pts),
            "--exact",
            "-o",
            &s(&q),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        sdf.push(TensorFile::open(&q).unwrap().tensors["sdf"].clone());
    }
    assert_eq!(sdf[0], sdf[1]);
    assert!(max_diff(&sdf[0], &reference.tensors["out.sdf"]) <= 1e-5);
}
