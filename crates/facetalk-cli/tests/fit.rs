//! `facetalk fit` through the binary: dataset sharding, outputs, errors.

mod common;

use common::{facetalk, fixture};
use facetalk_tensor::{HostTensor, TensorFile, write_npy};

/// The fixture's identity code and a three-iteration fitting config, written into `dir`.
fn identity_and_short_schedule(
    dir: &std::path::Path,
    io: &TensorFile,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let id = common::identity_file(dir, io);
    let config = dir.join("fit.toml");
    std::fs::write(&config, "iterations = 3\npoints_per_frame = 50\n").unwrap();
    (id, config)
}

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
    let (id, config) = identity_and_short_schedule(dir.path(), &io);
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

#[test]
fn a_transform_fits_scans_in_their_own_units_as_if_given_in_nphm_units() {
    // Scans in metres, rotated and shifted: p_nphm = 4 R p_scan + t. With --transform the fit
    // sees the same points as a fit of the NPHM-unit scans, so it finds the same codes.
    let dir = tempfile::tempdir().unwrap();
    let io = TensorFile::open(fixture("backward_small.safetensors")).unwrap();
    let pts = &io.tensors["in.x_posed"].data;
    let (scale, t) = (4.0f32, [0.01f32, -0.02, 0.03]);
    let rotation = [[0.0f32, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    let (nphm, scans) = (dir.path().join("nphm"), dir.path().join("scans"));
    for f in 0..3 {
        let frame: Vec<f32> = pts[f * 450..(f + 1) * 450].to_vec();
        // p_scan = R^T (p_nphm - t) / 4
        let scan: Vec<f32> = frame
            .chunks_exact(3)
            .flat_map(|p| {
                let d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
                (0..3).map(move |j| (0..3).map(|i| rotation[i][j] * d[i]).sum::<f32>() / scale)
            })
            .collect();
        for (folder, points) in [(&nphm, frame), (&scans, scan)] {
            std::fs::create_dir_all(folder).unwrap();
            let name = folder.join(format!("frame_{f}.npy"));
            write_npy(name, &HostTensor::new(vec![150, 3], points)).unwrap();
        }
    }
    let transform = dir.path().join("transform.toml");
    std::fs::write(
        &transform,
        "scale = 4.0\nrotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\n\
         translation = [0.01, -0.02, 0.03]\n",
    )
    .unwrap();
    let (id, config) = identity_and_short_schedule(dir.path(), &io);
    let model = fixture("backward_small.safetensors");
    let fit = |data: &std::path::Path, name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "fit",
            data.to_str().unwrap(),
            "--nphm",
            model.to_str().unwrap(),
            "--id",
            id.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = facetalk(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        TensorFile::open(&out).unwrap().tensors["expression"].clone()
    };
    let reference = fit(&nphm, "nphm.safetensors", &[]);
    let transformed = fit(
        &scans,
        "transformed.safetensors",
        &["--transform", transform.to_str().unwrap()],
    );
    let untransformed = fit(&scans, "untransformed.safetensors", &[]);
    let diff = |a: &HostTensor, b: &HostTensor| {
        a.data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(
        reference.data.iter().any(|v| v.abs() > 1e-3),
        "the fit moved"
    );
    assert!(
        diff(&reference, &transformed) < 1e-4,
        "{}",
        diff(&reference, &transformed)
    );
    assert!(
        diff(&reference, &untransformed) > 1e-3,
        "the transform matters"
    );
}
