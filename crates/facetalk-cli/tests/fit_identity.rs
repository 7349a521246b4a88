//! `facetalk fit-identity` on captures of a synthetic subject (noisy scans of the parametric
//! head with speech expressions): the code `--id` reads, near the subject's true identity, and
//! a report whose distances are those of a close fit.

mod common;

use common::{facetalk, ok};

const CONFIG: &str = r#"
iterations = 150
points = 512
learning_rate = 0.03
late_after = 110
"#;

fn read_f32(path: &str) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn fits_a_synthetic_subject_from_two_expressive_scans() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(p("corpus.toml"), common::ONE_SENTENCE_CORPUS).unwrap();
    std::fs::write(p("fit.toml"), CONFIG).unwrap();
    ok(&facetalk(&[
        "synth",
        &p("corpus.toml"),
        "-o",
        &p("data"),
        "--subjects",
        "1",
        "--seed",
        "4",
        "--resolution",
        "96",
        "--points",
        "4000",
    ]));
    let seq = p("data/subject_000/seq_000");
    let err = ok(&facetalk(&[
        "fit-identity",
        &format!("{seq}/frame_00000.ply"),
        &format!("{seq}/frame_00020.ply"),
        "--nphm",
        &p("data/head.safetensors"),
        "--expression",
        "--config",
        &p("fit.toml"),
        "--resolution",
        "96",
        "-o",
        &p("me.bin"),
    ]));
    assert!(err.contains("fitted"), "{err}");
    let fitted = read_f32(&p("me.bin"));
    let truth = read_f32(&p("data/subject_000/identity.bin"));
    assert_eq!(fitted.len(), 10);
    // Head size, jaw width and chin: the parameters that move most of the surface.
    for i in 0..5 {
        assert!(
            (fitted[i] - truth[i]).abs() < 0.1,
            "{fitted:?} vs {truth:?}"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("me.json")).unwrap()).unwrap();
    let scans = report["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 2);
    for s in scans {
        // The capture's noise is about 0.3 mm; the scan's distance to the mesh is to vertices
        // 3 mm apart at this resolution. The head's distance to the scan counts the back of
        // the head, which the cameras do not see.
        let sdf = s["mean_abs_sdf_mm"].as_f64().unwrap();
        let chamfer = &s["chamfer_mm"];
        assert!(sdf < 0.6, "{s}");
        assert!(chamfer["scan_to_head"].as_f64().unwrap() < 2.0, "{s}");
        assert!(
            chamfer["head_to_scan"].as_f64().unwrap() > chamfer["scan_to_head"].as_f64().unwrap(),
            "{s}"
        );
    }
    let expressions = facetalk_tensor::TensorFile::open(p("me.expressions.safetensors")).unwrap();
    let expressions = expressions.tensor("expression").unwrap();
    assert_eq!(expressions.shape, [2, 8]);
    let first: Vec<u8> = expressions.data[..8]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(p("first.bin"), first).unwrap();
    // The code drives the usual commands.
    let points = dir.path().join("points.npy");
    facetalk_tensor::write_npy(
        &points,
        &facetalk_tensor::HostTensor::new(vec![1, 3], vec![0.0, 0.0, 0.0]),
    )
    .unwrap();
    ok(&facetalk(&[
        "query",
        "--nphm",
        &p("data/head.safetensors"),
        "--id",
        &p("me.bin"),
        "--expression",
        &p("first.bin"),
        "--points",
        points.to_str().unwrap(),
        "-o",
        &p("q.safetensors"),
    ]));
}
