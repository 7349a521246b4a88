//! `facetalk synth` and `fit` on its output: the dataset layout, the frame-count rule, scans,
//! truth files, resume, and fitting that recovers the jaw from the scans.

mod common;

use std::path::Path;

use common::{facetalk, ok};
use facetalk_tensor::TensorFile;

const CORPUS: &str = r#"
generated = 0
sentences = ["Bob may pay a bee by the map."]
voices = ["en-us+m3"]
rates = [165]
pitches = [50]
per_subject = 1
"#;

fn ply_vertices(path: &Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(400)]).into_owned();
    let line = header
        .lines()
        .find(|l| l.starts_with("element vertex"))
        .unwrap();
    assert!(header.contains("property float nx"), "scans carry normals");
    line.rsplit(' ').next().unwrap().parse().unwrap()
}

#[test]
fn synth_writes_a_dataset_that_fit_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("corpus.toml");
    std::fs::write(&spec, CORPUS).unwrap();
    let data = dir.path().join("data");
    let args = [
        "synth",
        spec.to_str().unwrap(),
        "-o",
        data.to_str().unwrap(),
        "--subjects",
        "1",
        "--resolution",
        "64",
        "--seed",
        "3",
    ];
    let run = facetalk(&args);
    ok(&run);

    let seq = data.join("subject_000/seq_000");
    let wav = hound::WavReader::open(seq.join("audio.wav")).unwrap();
    let seconds = wav.duration() as f64 / wav.spec().sample_rate as f64;
    let frames = (seconds * 24.0).round() as usize;
    assert!((1.2..4.0).contains(&seconds), "{seconds} s");
    let truth = TensorFile::open(seq.join("truth.safetensors")).unwrap();
    assert_eq!(truth.tensors["expression"].shape, [frames, 8]);
    assert_eq!(truth.tensors["identity"].shape, [10]);
    assert_eq!(truth.metadata["fps"], "24");
    let id = std::fs::read(data.join("subject_000/identity.bin")).unwrap();
    let id: Vec<f32> = id
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(id, truth.tensors["identity"].data);
    let scans: Vec<_> = std::fs::read_dir(&seq)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "ply"))
        .collect();
    assert_eq!(scans.len(), frames);
    assert_eq!(ply_vertices(&seq.join("frame_00000.ply")), 6000);
    let landmarks = TensorFile::open(seq.join("landmarks.safetensors")).unwrap();
    assert_eq!(landmarks.tensors["landmarks"].shape, [frames, 8, 3]);
    assert!(landmarks.metadata["names"].starts_with("upper_lip,lower_lip,"));
    let phonemes = std::fs::read_to_string(seq.join("phonemes.tsv")).unwrap();
    let bilabials = phonemes
        .lines()
        .filter(|l| matches!(l.split('\t').nth(1), Some("b" | "m" | "p")))
        .count();
    assert!(bilabials >= 4, "{phonemes}");

    // A rerun keeps the finished sequence.
    let before = std::fs::metadata(seq.join("truth.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    ok(&facetalk(&args));
    let after = std::fs::metadata(seq.join("truth.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);

    // The same seed gives the same dataset, byte for byte.
    let again = dir.path().join("again");
    let mut args2 = args;
    args2[3] = again.to_str().unwrap();
    ok(&facetalk(&args2));
    for file in ["audio.wav", "frame_00007.ply", "phonemes.tsv"] {
        let a = std::fs::read(seq.join(file)).unwrap();
        let b = std::fs::read(again.join("subject_000/seq_000").join(file)).unwrap();
        assert!(a == b, "{file} differs between two runs with one seed");
    }
    // safetensors headers list metadata in hash order: compare the contents.
    let other = TensorFile::open(again.join("subject_000/seq_000/truth.safetensors")).unwrap();
    assert_eq!(other.tensors, truth.tensors);
    assert_eq!(other.metadata, truth.metadata);

    // Another seed into the same dataset folder: refused before any work.
    let mut reseeded = args;
    reseeded[9] = "4";
    let refused = facetalk(&reseeded);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(err.contains("another run (different seed)"), "{err}");

    let info = facetalk(&["info", data.join("head.safetensors").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&info.stdout).contains("jaw_open"));

    // Fitting with the default schedule (points and landmarks) recovers the jaw.
    let codes = dir.path().join("codes");
    let fit = |extra: &[&str]| {
        let (subject, head, id) = (
            data.join("subject_000"),
            data.join("head.safetensors"),
            data.join("subject_000/identity.bin"),
        );
        let mut args = vec![
            "fit",
            subject.to_str().unwrap(),
            "--nphm",
            head.to_str().unwrap(),
        ];
        args.extend(["--id", id.to_str().unwrap(), "-o", codes.to_str().unwrap()]);
        args.extend(extra);
        facetalk(&args)
    };
    ok(&fit(&[]));
    let fitted = TensorFile::open(codes.join("seq_000.safetensors")).unwrap();
    // A rerun with other settings is refused for the fitted sequence, not silently skipped.
    let other = dir.path().join("fitting.toml");
    std::fs::write(&other, "lambda_reg = 0.0\n").unwrap();
    let refused = fit(&["--config", other.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("another run (different fitting settings)"),
        "{err}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(codes.join("seq_000.truth.json")).unwrap()).unwrap();
    println!("error against the truth: {report}");
    let (t, f) = (
        &truth.tensors["expression"].data,
        &fitted.tensors["expression"].data,
    );
    let jaw_mae: f32 = (0..frames)
        .map(|i| (t[8 * i] - f[8 * i]).abs())
        .sum::<f32>()
        / frames as f32;
    let jaw_max = (0..frames).map(|i| t[8 * i]).fold(0.0f32, f32::max);
    println!("jaw_open: mean absolute error {jaw_mae:.4} (truth peaks at {jaw_max:.2})");
    assert!(jaw_max > 0.5, "the sentence opens the jaw");
    assert!(jaw_mae < 0.06, "jaw_open error {jaw_mae}");
    // Blinks stay fitted (measured 0.025; a lid model that folded back open past blink 1 once
    // let them run off to 1.2).
    for k in [5, 6] {
        let e = report["mean_absolute_error"][k].as_f64().unwrap();
        assert!(e < 0.1, "{} error {e}", report["parameters"][k]);
    }
    let reported = report["mean_absolute_error"][0].as_f64().unwrap() as f32;
    assert!((reported - jaw_mae).abs() < 1e-5, "{reported} vs {jaw_mae}");
    assert_eq!(report["parameters"][0], "jaw_open");

    // Lip sync of the fitted codes against the truth, measured on meshes.
    let mesh = |codes: &Path, out: &Path| {
        ok(&facetalk(&[
            "mesh",
            codes.to_str().unwrap(),
            "--nphm",
            data.join("head.safetensors").to_str().unwrap(),
            "--id",
            data.join("subject_000/identity.bin").to_str().unwrap(),
            "--resolution",
            "96",
            "--format",
            "pc2",
            "-o",
            out.to_str().unwrap(),
        ]));
    };
    let (truth_meshes, fitted_meshes) = (dir.path().join("truth"), dir.path().join("fitted"));
    mesh(&seq.join("truth.safetensors"), &truth_meshes);
    mesh(&codes.join("seq_000.safetensors"), &fitted_meshes);
    let metrics = dir.path().join("metrics.json");
    ok(&facetalk(&[
        "evaluate",
        fitted_meshes.to_str().unwrap(),
        "--truth",
        truth_meshes.to_str().unwrap(),
        "--phonemes",
        seq.join("phonemes.tsv").to_str().unwrap(),
        "-o",
        metrics.to_str().unwrap(),
    ]));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
    println!(
        "evaluate: correlation {}, LVE {} mm, closure {} (truth {})",
        m["truth"]["correlation"],
        m["truth"]["lip_vertex_error_mm"],
        m["bilabial_closure"]["fraction"],
        m["bilabial_closure"]["truth_fraction"]
    );
    assert_eq!(m["frames"], frames);
    assert_eq!(m["mouth_opening_mm"].as_array().unwrap().len(), frames);
    let truth_opening: Vec<f64> = m["truth"]["mouth_opening_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        truth_opening.iter().cloned().fold(0.0, f64::max) > 8.0,
        "the truth opens"
    );
    assert!(
        m["bilabial_closure"]["truth_fraction"].as_f64().unwrap() >= 0.75,
        "the truth closes"
    );
    // The landmark term seals the lips where the truth does (without it: 0 of 4).
    assert!(
        m["bilabial_closure"]["fraction"].as_f64().unwrap() >= 0.75,
        "the fitted codes close"
    );
    assert!(m["truth"]["correlation"].as_f64().unwrap() > 0.8);
    assert!(m["truth"]["lip_vertex_error_mm"].as_f64().unwrap() < 5.0);
}

#[test]
fn an_unknown_voice_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("corpus.toml");
    std::fs::write(&spec, CORPUS.replace("en-us+m3", "en-zz")).unwrap();
    let run = facetalk(&[
        "synth",
        spec.to_str().unwrap(),
        "-o",
        dir.path().join("d").to_str().unwrap(),
        "--resolution",
        "32",
    ]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("no voice `en-zz`"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn scan_noise_and_outliers_out_of_range_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("corpus.toml");
    std::fs::write(&spec, CORPUS).unwrap();
    for (flag, says) in [
        ("--noise-mm=-1", "--noise-mm"),
        ("--outliers=1.5", "--outliers must be a fraction"),
    ] {
        let run = facetalk(&[
            "synth",
            spec.to_str().unwrap(),
            "-o",
            dir.path().join("d").to_str().unwrap(),
            flag,
        ]);
        assert!(!run.status.success());
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(err.contains(says), "{err}");
    }
}
