//! `facetalk query` and `facetalk info` through the binary, on the NPHM fixtures.

mod common;

use std::path::Path;

use common::{facetalk, fixture};
use facetalk_core::{HostTensor, TensorFile, write_npy};

fn write_bin(path: &Path, v: &[f32]) {
    std::fs::write(
        path,
        v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>(),
    )
    .unwrap();
}

fn max_diff(a: &HostTensor, b: &HostTensor) -> f32 {
    assert_eq!(a.shape, b.shape);
    a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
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
