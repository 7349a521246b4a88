//! `facetalk train`, `sample` and `animate` through the binary.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{facetalk, ok, root};
use facetalk_tensor::{HostTensor, SeededRng, TensorFile, write_safetensors};

fn speech() -> String {
    root()
        .join("tests/fixtures/audio/speech-5s.wav")
        .display()
        .to_string()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Two sequences with precomputed features, one with audio (encoded by the demo encoder).
fn dataset(dir: &Path) -> PathBuf {
    let mut rng = SeededRng::new(1);
    let mut manifest = String::new();
    for (i, frames) in [(0, 60usize), (1, 50)] {
        let codes = dir.join(format!("seq{i}.codes.safetensors"));
        let features = dir.join(format!("seq{i}.features.safetensors"));
        let meta = BTreeMap::from([("model".to_string(), "test head".to_string())]);
        write_safetensors(
            &codes,
            &[(
                "expression",
                &HostTensor::new(vec![frames, 4], rng.normal_vec(frames * 4, 0.3)),
            )],
            meta,
        )
        .unwrap();
        write_safetensors(
            &features,
            &[(
                "features",
                &HostTensor::new(vec![frames, 64], rng.normal_vec(frames * 64, 1.0)),
            )],
            BTreeMap::new(),
        )
        .unwrap();
        manifest += &format!(
            "[[sequence]]\ncodes = \"seq{i}.codes.safetensors\"\nfeatures = \"seq{i}.features.safetensors\"\n"
        );
    }
    // tests/fixtures/audio/speech-5s.wav is 5 s: 120 frames at 24 fps.
    write_safetensors(
        dir.join("speech.codes.safetensors"),
        &[(
            "expression",
            &HostTensor::new(vec![120, 4], rng.normal_vec(480, 0.3)),
        )],
        BTreeMap::new(),
    )
    .unwrap();
    manifest += &format!(
        "[[sequence]]\ncodes = \"speech.codes.safetensors\"\naudio = \"{}\"\nvalidation = true\n",
        speech()
    );
    let path = dir.join("data.toml");
    std::fs::write(&path, manifest).unwrap();
    path
}

fn config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(
        &path,
        "[model]\nexpression_dim = 4\naudio_dim = 64\nd_model = 16\nn_layers = 1\nn_heads = 2\n\
         d_ff = 32\n[training]\nclip_frames = 24\nbatch_size = 4\nsteps = 20\n\
         checkpoint_every = 10\nlog_every = 5\n",
    )
    .unwrap();
    path
}

#[test]
fn trains_resumes_and_samples() {
    let dir = tempfile::tempdir().unwrap();
    let (data, cfg, run) = (
        dataset(dir.path()),
        config(dir.path()),
        dir.path().join("run"),
    );
    let train_into = |run: &Path, steps: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--data",
            s(&data),
            "--config",
            s(&cfg),
            "-o",
            s(run),
            "--steps",
            steps,
        ];
        args.extend(extra);
        facetalk(&args)
    };
    let train = |steps: &str| train_into(&run, steps, &[]);
    ok(&train("20"));
    for f in [
        "checkpoint.safetensors",
        "model.safetensors",
        "loss.csv",
        "config.toml",
    ] {
        assert!(run.join(f).exists(), "{f}");
    }
    let cached: Vec<_> = std::fs::read_dir(run.join("features")).unwrap().collect();
    assert_eq!(cached.len(), 1, "the audio entry's features are cached");
    let log = ok(&train("30"));
    assert!(log.contains("resumed"), "{log}");
    let csv = std::fs::read_to_string(run.join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 30 / 5, "{csv}");
    let checkpoint = TensorFile::open(run.join("checkpoint.safetensors")).unwrap();
    assert_eq!(checkpoint.metadata["step"], "30");
    assert_eq!(checkpoint.metadata["head_model"], "test head");
    // Other settings into the run folder: refused before any training, naming them.
    let other = dir.path().join("other.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&other, text.replace("batch_size = 4", "batch_size = 2")).unwrap();
    let refused = facetalk(&[
        "train",
        "--data",
        s(&data),
        "--config",
        s(&other),
        "-o",
        s(&run),
    ]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(err.contains("another run (different settings)"), "{err}");

    // --seed stands for training.seed: the model of a config that says `seed = 7`, not the
    // default seed's.
    let model_of = |run: &Path| std::fs::read(run.join("model.safetensors")).unwrap();
    let (by_flag, by_config) = (dir.path().join("seed-flag"), dir.path().join("seed-config"));
    ok(&train_into(&by_flag, "2", &["--seed", "7"]));
    let seeded = dir.path().join("seeded.toml");
    std::fs::write(
        &seeded,
        text.replace("[training]\n", "[training]\nseed = 7\n"),
    )
    .unwrap();
    ok(&facetalk(&[
        "train",
        "--data",
        s(&data),
        "--config",
        s(&seeded),
        "-o",
        s(&by_config),
        "--steps",
        "2",
    ]));
    assert_eq!(model_of(&by_flag), model_of(&by_config));
    let unseeded = dir.path().join("seed-default");
    ok(&train_into(&unseeded, "2", &[]));
    assert_ne!(model_of(&by_flag), model_of(&unseeded));

    // Features in bf16: another run for the folder; in a fresh one, cached features near f32's.
    let train_bf16 = |run: &Path| train_into(run, "1", &["--precision", "bf16"]);
    let refused = train_bf16(&run);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(err.contains("different wav2vec2 precision"), "{err}");
    let run_bf16 = dir.path().join("run-bf16");
    ok(&train_bf16(&run_bf16));
    let only_features = |run: &Path| {
        let entry = std::fs::read_dir(run.join("features"))
            .unwrap()
            .next()
            .unwrap();
        TensorFile::open(entry.unwrap().path()).unwrap().tensors["features"].clone()
    };
    let (f32_features, bf16_features) = (only_features(&run), only_features(&run_bf16));
    assert_eq!(f32_features.shape, bf16_features.shape);
    let off = bf16_features.relative_rms(&f32_features);
    assert!(
        off > 0.0 && off < 0.03,
        "bf16 features {off} off f32 (relative RMS)"
    );

    // Sampling: K samples, reproducible with --seed, any length (here 120 frames).
    let out = dir.path().join("codes.safetensors");
    let model = run.join("model.safetensors");
    let sample = |seed: &str| {
        ok(&facetalk(&[
            "sample",
            &speech(),
            "--model",
            s(&model),
            "-o",
            s(&out),
            "--samples",
            "2",
            "--sampler",
            "dpm",
            "--steps",
            "10",
            "--guidance",
            "2",
            "--seed",
            seed,
        ]));
        ["codes.0.safetensors", "codes.1.safetensors"]
            .map(|f| TensorFile::open(dir.path().join(f)).unwrap())
    };
    let [a0, a1] = sample("3");
    assert_eq!(a0.tensors["expression"].shape, [120, 4]);
    assert_eq!(a0.metadata["model"], "test head");
    assert_eq!(a0.metadata["sampler"], "dpm");
    assert_eq!(a0.metadata["seed"], "3");
    assert_ne!(a0.tensors["expression"], a1.tensors["expression"]);
    let [b0, _] = sample("3");
    assert_eq!(a0.tensors["expression"], b0.tensors["expression"]);

    // The model records the encoder it was trained on by its weights: the same weights in a
    // folder are accepted, another encoder is refused before any work.
    let recorded = TensorFile::open(&model).unwrap().metadata["audio_encoder_sha256"].clone();
    assert_eq!(recorded.len(), 64, "{recorded}");
    let with_encoder = |encoder: &Path, out: &Path| {
        facetalk(&[
            "sample",
            &speech(),
            "--model",
            s(&model),
            "--wav2vec2",
            s(encoder),
            "-o",
            s(out),
        ])
    };
    let same = dir.path().join("same.safetensors");
    ok(&with_encoder(&root().join("assets/demo/wav2vec2"), &same));
    let other = dir.path().join("other-encoder.safetensors");
    let o = with_encoder(&root().join("tests/fixtures/wav2vec2/tiny"), &other);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("trained on the features of")
            && err.contains("--wav2vec2"),
        "{err}"
    );
    assert!(!other.exists());

    // Precomputed features of the wrong width: a clear error, nothing written.
    let bad = dir.path().join("bad.features.safetensors");
    write_safetensors(
        &bad,
        &[("features", &HostTensor::new(vec![10, 7], vec![0.0; 70]))],
        BTreeMap::new(),
    )
    .unwrap();
    let o = facetalk(&[
        "sample",
        "--features",
        s(&bad),
        "--model",
        s(&model),
        "-o",
        s(&dir.path().join("x.safetensors")),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("[10, 7]") && err.contains("[frames, 64]"),
        "{err}"
    );
    assert!(!dir.path().join("x.safetensors").exists());

    // A diffusion model for 4-d codes cannot drive the demo head model (8 parameters).
    let o = facetalk(&[
        "animate",
        &speech(),
        "--id",
        s(&root().join("assets/demo/identity.bin")),
        "--model",
        s(&model),
        "-o",
        s(&dir.path().join("anim")),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("4-d expression codes") && err.contains("expects 8"),
        "{err}"
    );
}

/// A 16-bit mono WAV of a rising tone.
fn write_tone(path: &Path, seconds: f64) {
    let rate = 16_000u32;
    let n = (seconds * rate as f64) as u32;
    let mut bytes = Vec::new();
    bytes.extend_from_slice(b"RIFF");
    bytes.extend_from_slice(&(36 + 2 * n).to_le_bytes());
    bytes.extend_from_slice(b"WAVEfmt ");
    bytes.extend_from_slice(&16u32.to_le_bytes());
    bytes.extend_from_slice(&1u16.to_le_bytes());
    bytes.extend_from_slice(&1u16.to_le_bytes());
    bytes.extend_from_slice(&rate.to_le_bytes());
    bytes.extend_from_slice(&(2 * rate).to_le_bytes());
    bytes.extend_from_slice(&2u16.to_le_bytes());
    bytes.extend_from_slice(&16u16.to_le_bytes());
    bytes.extend_from_slice(b"data");
    bytes.extend_from_slice(&(2 * n).to_le_bytes());
    for i in 0..n {
        let t = i as f64 / rate as f64;
        let v = (0.4 * (std::f64::consts::TAU * (200.0 + 300.0 * t) * t).sin() * 32767.0) as i16;
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn animate_runs_end_to_end_on_the_bundled_demo_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    write_tone(&wav, 1.0);
    let out = dir.path().join("anim");
    let id = root().join("assets/demo/identity.bin");
    let animate = |extra: &[&str]| {
        let mut args = vec![
            "animate",
            s(&wav),
            "--id",
            s(&id),
            "-o",
            s(&out),
            "--resolution",
            "40",
        ];
        args.extend(extra);
        facetalk(&args)
    };
    let run = || ok(&animate(&[]));
    run();
    let codes = TensorFile::open(out.join("codes.safetensors")).unwrap();
    assert_eq!(codes.tensors["expression"].shape, [24, 8]);
    let read = |f: usize| {
        let (models, _) = tobj::load_obj(
            out.join(format!("frame_{f:05}.obj")),
            &tobj::LoadOptions::default(),
        )
        .unwrap();
        models.into_iter().next().unwrap().mesh
    };
    let (first, last) = (read(0), read(23));
    assert!(!first.indices.is_empty());
    // The parametric demo head keeps one topology and moves its vertices with the codes.
    assert_eq!(first.indices, last.indices);
    assert_ne!(first.positions, last.positions);
    assert!(out.join("frame_00023.obj").exists() && !out.join("frame_00024.obj").exists());

    // The run report: inputs with hashes, frames, stages, real-time factor.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["frames"], 24);
    assert_eq!(report["audio_seconds"], 1.0);
    assert_eq!(
        report["inputs"]["audio"]["sha256"].as_str().unwrap().len(),
        64
    );
    assert!(
        report["inputs"]["head_model"]["sha256"].is_null(),
        "bundled"
    );
    for stage in ["features", "sample", "mesh", "write", "total"] {
        assert!(report["seconds"][stage].as_f64().unwrap() >= 0.0, "{stage}");
    }
    let rtf = report["real_time_factor"].as_f64().unwrap();
    assert!((rtf - report["seconds"]["total"].as_f64().unwrap()).abs() < 1e-9);
    assert_eq!(report["meshing"][0]["meshed"], 24);
    assert_eq!(report["resumed"], false);
    assert_eq!(report["precision"], "f32");
    assert!(report["peak_memory_mb"].as_f64().unwrap() > 10.0);
    let info = facetalk(&["info", s(&out.join("report.json"))]);
    let printed = String::from_utf8_lossy(&info.stdout);
    assert!(
        printed.contains("24 frames at 24.0 fps") && printed.contains("real-time factor"),
        "{printed}"
    );

    // Resume: a removed frame is rewritten from the kept codes, the others are left alone.
    std::fs::remove_file(out.join("frame_00010.obj")).unwrap();
    let before = std::fs::metadata(out.join("frame_00011.obj"))
        .unwrap()
        .modified()
        .unwrap();
    run();
    assert!(out.join("frame_00010.obj").exists());
    assert_eq!(
        std::fs::metadata(out.join("frame_00011.obj"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
    assert_eq!(
        TensorFile::open(out.join("codes.safetensors"))
            .unwrap()
            .tensors,
        codes.tensors
    );

    // Another seed into the same folder: refused before any work, naming what differs; with
    // --overwrite the folder is the new run's.
    let again = |extra: &[&str]| {
        let mut args = vec!["--seed", "7"];
        args.extend(extra);
        animate(&args)
    };
    let refused = again(&[]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(err.contains("another run (different sampler)"), "{err}");
    // Products in another precision are another run as well.
    let refused = animate(&["--precision", "bf16"]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("another run (different") && err.contains("precision"),
        "{err}"
    );
    ok(&again(&["--overwrite"]));
    let reseeded = TensorFile::open(out.join("codes.safetensors")).unwrap();
    assert_ne!(reseeded.tensors, codes.tensors);
    assert!(out.join("frame_00023.obj").exists());
}

#[test]
fn animate_samples_are_the_sample_commands_draws() {
    // `animate --samples K` writes sample_k/ folders; `sample --samples K` with the same seed
    // draws the same K sequences into OUT.k.safetensors.
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    write_tone(&wav, 1.0);
    let out = dir.path().join("anim");
    let id = root().join("assets/demo/identity.bin");
    ok(&facetalk(&[
        "animate",
        s(&wav),
        "--id",
        s(&id),
        "-o",
        s(&out),
        "--resolution",
        "24",
        "--samples",
        "2",
        "--seed",
        "3",
    ]));
    let codes = dir.path().join("codes.safetensors");
    let model = root().join("assets/demo/diffusion.safetensors");
    ok(&facetalk(&[
        "sample",
        s(&wav),
        "--model",
        s(&model),
        "--samples",
        "2",
        "--seed",
        "3",
        "-o",
        s(&codes),
    ]));
    let read = |p: PathBuf| TensorFile::open(p).unwrap().tensors["expression"].clone();
    let animated: Vec<HostTensor> = (0..2)
        .map(|k| read(out.join(format!("sample_{k}/codes.safetensors"))))
        .collect();
    for (k, a) in animated.iter().enumerate() {
        assert_eq!(a.shape, [24, 8]);
        assert!(out.join(format!("sample_{k}/frame_00023.obj")).exists());
        assert_eq!(
            *a,
            read(dir.path().join(format!("codes.{k}.safetensors"))),
            "sample {k}"
        );
    }
    assert_ne!(animated[0], animated[1], "two draws differ");
    assert!(!out.join("codes.safetensors").exists());
}

#[test]
fn bad_flags_fail_before_any_work_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    write_tone(&wav, 0.5);
    let missing_model = dir.path().join("none.safetensors");
    for (flag, value, says) in [
        ("--guidance", "nan", "--guidance must be a finite number"),
        ("--guidance", "inf", "--guidance must be a finite number"),
        ("--steps", "0", "--steps must be at least 1"),
        ("--samples", "0", "--samples must be at least 1"),
        ("--eta", "-1", "--eta must be"),
    ] {
        let out = dir.path().join("codes.safetensors");
        let setting = format!("{flag}={value}");
        let o = facetalk(&[
            "sample",
            s(&wav),
            "--model",
            s(&missing_model),
            &setting,
            "-o",
            s(&out),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says),
            "{flag} {value}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(!out.exists());
    }
    let anim = dir.path().join("anim");
    let o = facetalk(&[
        "animate",
        s(&wav),
        "--id",
        s(&root().join("assets/demo/identity.bin")),
        "--resolution",
        "1",
        "-o",
        s(&anim),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("resolution 1"), "{err}");
    assert!(!anim.exists(), "nothing created before the check");
    // An OS error is said once.
    let o = facetalk(&["info", s(&missing_model)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}
