//! `facetalk features` end to end, through the binary.

mod common;

use std::path::Path;

use common::{facetalk, root};
use facetalk_tensor::TensorFile;

fn features(out: &Path) -> (Vec<usize>, TensorFile) {
    let f = TensorFile::open(out).expect("output is a safetensors file");
    let shape = f.tensors["features"].shape.clone();
    (shape, f)
}

fn example() -> String {
    root()
        .join("tests/fixtures/audio/speech-5s.wav")
        .display()
        .to_string()
}

#[test]
fn bundled_demo_encodes_the_example_at_24_fps() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.safetensors");
    let o = facetalk(&["features", &example(), "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (shape, file) = features(&out);
    // 79,882 samples = 4.993 s -> round(4.993 * 24) = 120 frames of the demo's 64 channels.
    assert_eq!(shape, [120, 64]);
    assert_eq!(file.metadata["fps"], "24");
    assert_eq!(file.metadata["frames"], "120");
    assert!(file.tensors["features"].data.iter().all(|v| v.is_finite()));
}

#[test]
fn frame_count_options() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.safetensors");
    let model = root().join("tests/fixtures/wav2vec2/tiny");
    let model = model.to_str().unwrap();
    let example = example();
    for (flag, frames) in [
        (vec!["--frames", "77"], 77),
        (vec!["--native"], 249),
        (vec!["--fps", "30"], 150),
    ] {
        let mut args = vec![
            "features",
            &example,
            "--wav2vec2",
            model,
            "-o",
            out.to_str().unwrap(),
        ];
        args.extend(flag.iter().copied());
        let o = facetalk(&args);
        assert!(
            o.status.success(),
            "{flag:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(features(&out).0, [frames, 32], "{flag:?}");
    }
}

#[test]
fn bad_input_names_the_file_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("not-audio.wav");
    std::fs::write(&bad, "plain text").unwrap();
    let out = dir.path().join("f.safetensors");
    let o = facetalk(&[
        "features",
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("not-audio.wav") && stderr.contains("not a readable WAV"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no output, no temp file"
    );
}

#[test]
fn bad_model_folder_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.safetensors");
    let o = facetalk(&[
        "features",
        &example(),
        "--wav2vec2",
        dir.path().to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("config.json"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn window_flags_and_the_config_file_reach_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let model = root().join("tests/fixtures/wav2vec2/tiny_randomized");
    let example = example();
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "features",
            &example,
            "--wav2vec2",
            model.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = facetalk(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        features(&out).1.tensors["features"].clone()
    };
    // 5 s of speech is one 20 s window by default; 1 s windows see less context.
    let single = run("single.safetensors", &[]);
    let windowed = run(
        "windowed.safetensors",
        &["--window-s", "1", "--overlap-s", "0.25"],
    );
    assert_eq!(windowed.shape, single.shape);
    let rms = |a: &[f32], b: &[f32]| {
        (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>() / a.len() as f32).sqrt()
    };
    let err = rms(&windowed.data, &single.data);
    let shift = 32 * 12; // half a second
    let unrelated = rms(
        &single.data[shift..],
        &single.data[..single.data.len() - shift],
    );
    assert!(err > 0.0 && err < 0.5 * unrelated, "{err} vs {unrelated}");
    // The same settings from a config file; a flag overrides the file.
    let config = dir.path().join("audio.toml");
    std::fs::write(
        &config,
        "fps = 30.0\n[window]\nwindow_s = 1.0\noverlap_s = 0.25\n",
    )
    .unwrap();
    let from_file = run("file.safetensors", &["--config", config.to_str().unwrap()]);
    let from_flags = run(
        "flags.safetensors",
        &["--fps", "30", "--window-s", "1", "--overlap-s", "0.25"],
    );
    assert_eq!(from_file.shape, [150, 32]);
    assert_eq!(from_file, from_flags);
    let overridden = run(
        "overridden.safetensors",
        &["--config", config.to_str().unwrap(), "--fps", "24"],
    );
    assert_eq!(overridden, windowed);
    // An overlap as long as the window is refused.
    let o = facetalk(&[
        "features",
        &example,
        "--window-s",
        "1",
        "--overlap-s",
        "1",
        "-o",
        dir.path().join("bad.safetensors").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("overlap"));
}
