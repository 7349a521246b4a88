//! `facetalk train-encoder` at a tiny size: phoneme-timed speech from `synth`, a wav2vec 2.0
//! folder that `features --wav2vec2` reads, and a rerun that resumes from the checkpoint.

mod common;

use std::path::Path;

use common::{facetalk, ok};
use facetalk_tensor::TensorFile;

const CORPUS: &str = r#"
generated = 0
sentences = ["Bob may pay a bee by the map.", "A warm bowl of soup."]
voices = ["en-us+m3", "en+f2"]
per_subject = 2
"#;

const CONFIG: &str = r#"
[model]
hidden_size = 16
num_hidden_layers = 1
num_attention_heads = 2
intermediate_size = 32
conv_dim = [16, 16, 16, 16, 16, 16, 16]
num_conv_pos_embeddings = 16
num_conv_pos_embedding_groups = 4

[training]
steps = 6
# Past the first run's --steps 3: dropped there, kept by the run that resumes to 6.
warm_restarts = [4]
batch_size = 2
clip_s = 0.5
warmup_steps = 2
checkpoint_every = 3
"#;

#[test]
fn trains_a_loadable_encoder_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(p("corpus.toml"), CORPUS).unwrap();
    std::fs::write(p("encoder.toml"), CONFIG).unwrap();
    ok(&facetalk(&[
        "synth",
        &p("corpus.toml"),
        "-o",
        &p("data"),
        "--subjects",
        "1",
        "--resolution",
        "16",
        "--points",
        "16",
    ]));
    let train = |steps: &str| {
        ok(&facetalk(&[
            "train-encoder",
            &p("data"),
            "--config",
            &p("encoder.toml"),
            "-o",
            &p("enc"),
            "--steps",
            steps,
            "--validate",
            &p("data"),
        ]))
    };
    train("3");
    let log = std::fs::read_to_string(p("enc/loss.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 3, "{log}");
    let err = train("6");
    assert!(err.contains("resumed"), "{err}");
    let log = std::fs::read_to_string(p("enc/loss.csv")).unwrap();
    let steps: Vec<&str> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, ["1", "2", "3", "4", "5", "6"]);
    // Held-out frame accuracy at each checkpoint, the resumed run's appended.
    let validation = std::fs::read_to_string(p("enc/validation.csv")).unwrap();
    let rows: Vec<Vec<&str>> = validation.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows[0], ["step", "accuracy", "frames"]);
    assert_eq!(rows.len(), 3, "{validation}");
    for (row, step) in rows[1..].iter().zip(["3", "6"]) {
        assert_eq!(row[0], step);
        let accuracy: f64 = row[1].parse().unwrap();
        assert!((0.0..=1.0).contains(&accuracy), "{validation}");
        assert!(row[2].parse::<usize>().unwrap() > 50, "{validation}");
    }
    // Another architecture into the same folder: refused, naming what differs.
    std::fs::write(
        p("other.toml"),
        CONFIG.replace("checkpoint_every = 3", "checkpoint_every = 2"),
    )
    .unwrap();
    let refused = facetalk(&[
        "train-encoder",
        &p("data"),
        "--config",
        &p("other.toml"),
        "-o",
        &p("enc"),
    ]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("another run (different settings)"),
        "{stderr}"
    );
    // --seed stands for training.seed: one step gives the model of a config that says so, and
    // not the default seed's.
    std::fs::write(
        p("seeded.toml"),
        CONFIG.replace("[training]\n", "[training]\nseed = 5\n"),
    )
    .unwrap();
    let data = p("data");
    let one_step = |config: &str, out: &str, extra: &[&str]| {
        let mut args = vec!["train-encoder", &data, "--config", config, "-o", out];
        args.extend_from_slice(&["--steps", "1"]);
        args.extend_from_slice(extra);
        ok(&facetalk(&args));
        std::fs::read(Path::new(out).join("model.safetensors")).unwrap()
    };
    let by_flag = one_step(&p("encoder.toml"), &p("seed-flag"), &["--seed", "5"]);
    assert_eq!(by_flag, one_step(&p("seeded.toml"), &p("seed-config"), &[]));
    assert_ne!(
        by_flag,
        one_step(&p("encoder.toml"), &p("seed-default"), &[])
    );
    let vocab: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p("enc/vocab.json")).unwrap()).unwrap();
    assert!(
        vocab.get("b").is_some() && vocab.get("m").is_some(),
        "{vocab}"
    );
    // config.json tells `transformers` what the folder holds.
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p("enc/config.json")).unwrap()).unwrap();
    assert_eq!(config["vocab_size"], vocab.as_object().unwrap().len());
    assert_eq!(config["architectures"][0], "Wav2Vec2ForCTC");
    assert_eq!(config["model_type"], "wav2vec2");

    let wav = dir.path().join("data/subject_000/seq_000/audio.wav");
    ok(&facetalk(&[
        "features",
        wav.to_str().unwrap(),
        "--wav2vec2",
        &p("enc"),
        "-o",
        &p("f.safetensors"),
    ]));
    let f = TensorFile::open(p("f.safetensors")).unwrap();
    assert_eq!(f.tensors["features"].shape[1], 16);

    // No utterances: one line naming the folder.
    std::fs::create_dir(p("empty")).unwrap();
    let o = facetalk(&[
        "train-encoder",
        &p("empty"),
        "--config",
        &p("encoder.toml"),
        "-o",
        &p("enc2"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no utterances"),
        "{err}"
    );
}
