//! `facetalk fit` through the binary: dataset sharding, outputs, errors.

mod common;

use std::collections::BTreeMap;

use common::{facetalk, fixture};
use facetalk_core::{HostTensor, TensorFile, write_npy, write_safetensors};

#[test]
fn fits_a_sharded_dataset_and_reports_each_frame() {
    let dir = tempfile::tempdir().unwrap();
    let io = TensorFile::open(fixture("backward_small.safetensors")).unwrap();
    let pts = &io.tensors["in.x_posed"].data;
    let data = dir.path().join("data");
    for (s, name) in ["seq_a", "seq_b"].iter().enumerate() {
        let seq = data.join(name);
        std::fs::create_dir_all(&seq).unwrap();
        for f in 0..3 {
            let off = (s * 3 + f) * 150 * 3;
            write_npy(
                seq.join(format!("frame_{f}.npy")),
                &HostTensor::new(vec![150, 3], pts[off..off + 450].to_vec()),
            )
            .unwrap();
        }
    }
    let id = dir.path().join("id.safetensors");
    write_safetensors(
        &id,
        &[("identity", &io.tensors["in.z_geo"])],
        BTreeMap::new(),
    )
    .unwrap();
    let config = dir.path().join("fit.toml");
    std::fs::write(&config, "iterations = 3\npoints_per_frame = 50\n").unwrap();
    let out = dir.path().join("codes");
    let run = |shard: &str| {
        facetalk(&[
            "fit",
            data.to_str().unwrap(),
            "--nphm",
            fixture("backward_small.safetensors").to_str().unwrap(),
            "--id",
            id.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--shard",
            shard,
            "-o",
            out.to_str().unwrap(),
        ])
    };
    let o = run("1/2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("seq_b.safetensors").exists() && !out.join("seq_a.safetensors").exists());
    let codes = TensorFile::open(out.join("seq_b.safetensors")).unwrap();
    assert_eq!(codes.tensors["expression"].shape, [3, 16]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("seq_b.report.json")).unwrap()).unwrap();
    assert_eq!(report.as_array().unwrap().len(), 3);
    assert!(report[0]["mean_abs_sdf"].as_f64().unwrap().is_finite());
    assert!(run("0/2").status.success());
    assert!(out.join("seq_a.safetensors").exists());

    // A forward model has no posed SDF to fit against.
    let o = facetalk(&[
        "fit",
        data.join("seq_a").to_str().unwrap(),
        "--nphm",
        fixture("forward_small.safetensors").to_str().unwrap(),
        "--id",
        id.to_str().unwrap(),
        "-o",
        dir.path().join("x.safetensors").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("forward"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn an_empty_folder_is_an_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = dir.path().join("x.safetensors");
    let run = facetalk(&[
        "fit",
        empty.to_str().unwrap(),
        "--nphm",
        fixture("backward_small.safetensors").to_str().unwrap(),
        "--id",
        fixture("backward_small.safetensors").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("no point clouds"), "{err}");
    assert!(!out.exists(), "no output, not even an empty folder");
}
