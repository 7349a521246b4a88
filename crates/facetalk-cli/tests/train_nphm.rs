//! `facetalk train-nphm` at a tiny size on a `synth` dataset: a model every `--nphm` reads, the
//! subjects' identity codes that `--id` reads, the codes of every frame, and a rerun that
//! resumes from the checkpoint; then the whole pipeline on such a model (fit, train, sample,
//! mesh).

mod common;

use std::path::Path;

use common::{facetalk, ok, root};
use facetalk_tensor::TensorFile;

const CONFIG: &str = r#"
[model]
lat_glob = 8
lat_loc = 4
pos_mlp_dim = 16
id_hidden = 16
id_layers = 3
expression_dim = 6
compressed_dim = 4
ex_hidden = 16
ex_layers = 3
neighbours = 4

[training]
identity_steps = 4
expression_steps = 4
subjects_per_step = 2
surface_points = 32
near_points = 32
space_points = 8
frames_per_step = 3
posed_points = 24
posed_space_points = 4
surface_pool = 256
checkpoint_every = 3
"#;

/// Two synthetic subjects in `dir/data` (scans of `points` points), and the commands that train
/// the tiny NPHM on them into `dir/nphm` (a rerun resumes).
fn synth(dir: &Path, points: &str) {
    let p = |name: &str| dir.join(name).to_str().unwrap().to_string();
    std::fs::write(p("corpus.toml"), common::ONE_SENTENCE_CORPUS).unwrap();
    std::fs::write(p("nphm.toml"), CONFIG).unwrap();
    ok(&facetalk(&[
        "synth",
        &p("corpus.toml"),
        "-o",
        &p("data"),
        "--subjects",
        "2",
        "--resolution",
        "16",
        "--points",
        points,
    ]));
}

fn train_nphm(dir: &Path) -> String {
    let p = |name: &str| dir.join(name).to_str().unwrap().to_string();
    ok(&facetalk(&[
        "train-nphm",
        &p("data"),
        "--config",
        &p("nphm.toml"),
        "-o",
        &p("nphm"),
    ]))
}

#[test]
fn trains_a_loadable_nphm_with_identity_codes_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    synth(dir.path(), "16");
    let train = || train_nphm(dir.path());
    train();
    let log = std::fs::read_to_string(p("nphm/loss.csv")).unwrap();
    let stages: Vec<&str> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(
        stages,
        ["identity"; 4]
            .iter()
            .chain(&["expression"; 4])
            .copied()
            .collect::<Vec<_>>(),
        "{log}"
    );

    let info = facetalk(&["info", &p("nphm/nphm.safetensors")]);
    ok(&info);
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.contains("backward") && info.contains("24 (8 symmetric pairs)"),
        "{info}"
    );
    let identity = std::fs::read(p("nphm/identities/subject_001.bin")).unwrap();
    // 8 + 25 * 4 identity values.
    assert_eq!(identity.len(), 4 * 108);
    let truth = |s: usize| {
        TensorFile::open(p(&format!("data/subject_{s:03}/seq_000/truth.safetensors")))
            .unwrap()
            .tensor("expression")
            .unwrap()
            .shape[0]
    };
    let codes = |s: usize| {
        TensorFile::open(p(&format!(
            "nphm/sequences/subject_{s:03}_seq_000.safetensors"
        )))
        .unwrap()
    };
    let expression = codes(1).tensor("expression").unwrap().clone();
    assert_eq!(expression.shape, [truth(1), 6]);
    assert_eq!(codes(0).tensor("expression").unwrap().shape, [truth(0), 6]);
    assert_eq!(codes(1).metadata["identity"], "identities/subject_001.bin");

    // A subject's code and a frame's code drive the model through the usual flags.
    let frame = dir.path().join("frame.bin");
    let bytes: Vec<u8> = expression.data[..6]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(&frame, bytes).unwrap();
    let points = dir.path().join("points.npy");
    facetalk_tensor::write_npy(
        &points,
        &facetalk_tensor::HostTensor::new(vec![2, 3], vec![0.0, 0.0, 0.0, 0.0, 0.0, 2.0]),
    )
    .unwrap();
    ok(&facetalk(&[
        "query",
        "--nphm",
        &p("nphm/nphm.safetensors"),
        "--id",
        &p("nphm/identities/subject_001.bin"),
        "--expression",
        frame.to_str().unwrap(),
        "--points",
        points.to_str().unwrap(),
        "-o",
        &p("query.safetensors"),
    ]));
    let sdf = TensorFile::open(p("query.safetensors")).unwrap();
    assert_eq!(sdf.tensor("sdf").unwrap().shape, [2]);

    // Its frames meshed as a point cache, glTF morph targets and per-frame OBJ: a backward
    // model tracked by correspondence keeps one topology, and the three agree.
    let mesh = |format: &str, out: &str| {
        ok(&facetalk(&[
            "mesh",
            &p("nphm/sequences/subject_001_seq_000.safetensors"),
            "--nphm",
            &p("nphm/nphm.safetensors"),
            "--id",
            &p("nphm/identities/subject_001.bin"),
            "--resolution",
            "24",
            "--format",
            format,
            "-o",
            &p(out),
        ]))
    };
    mesh("pc2", "pc2");
    mesh("gltf", "gltf");
    mesh("obj", "obj");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("pc2/mesh.json")).unwrap()).unwrap();
    assert_eq!(run["frames"], truth(1));
    let c = &run["correspondence"];
    assert!(c["vertices"].as_u64().unwrap() > 0, "{run}");
    let cache =
        facetalk_mesh::sequence::read_point_cache(&dir.path().join("pc2/animation.pc2")).unwrap();
    let (topology, morphed) =
        facetalk_mesh::read_glb(&dir.path().join("gltf/animation.glb")).unwrap();
    assert_eq!(cache.len(), truth(1));
    assert_eq!(morphed.len(), truth(1));
    assert_eq!(
        topology.positions.len(),
        c["vertices"].as_u64().unwrap() as usize
    );
    for (f, (a, b)) in cache.iter().zip(&morphed).enumerate() {
        let obj = facetalk_mesh::Mesh::read_obj(dir.path().join(format!("obj/frame_{f:05}.obj")))
            .unwrap();
        assert_eq!(obj.faces, topology.faces, "frame {f}: one topology");
        for ((p, q), r) in a.iter().zip(b).zip(&obj.positions) {
            for k in 0..3 {
                // The glTF stores morph targets as differences, OBJ prints 6 decimals.
                assert!(
                    (p[k] - q[k]).abs() < 1e-5 && (p[k] - r[k]).abs() < 2e-6,
                    "frame {f}"
                );
            }
        }
    }
    // Two runs share the template, so their lips compare vertex by vertex.
    ok(&facetalk(&[
        "evaluate",
        &p("obj"),
        "--truth",
        &p("pc2"),
        "--nphm",
        &p("nphm/nphm.safetensors"),
        "-o",
        &p("metrics.json"),
    ]));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("metrics.json")).unwrap()).unwrap();
    let lve = metrics["truth"]["lip_vertex_error_mm"].as_f64().unwrap();
    assert!(lve < 1e-3, "{metrics}");

    let rerun = train();
    assert!(rerun.contains("resumed"), "{rerun}");
    assert_eq!(std::fs::read_to_string(p("nphm/loss.csv")).unwrap(), log);
}

/// The paper's pipeline end to end on a learned model, at a tiny size: train an NPHM, fit its
/// expression codes to a capture (Sec. 5), train the diffusion model on codes with their speech,
/// sample codes for new speech, and mesh them.
#[test]
fn a_learned_nphm_is_fitted_sampled_and_meshed() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    synth(dir.path(), "300");
    train_nphm(dir.path());
    let (model, id) = (
        p("nphm/nphm.safetensors"),
        p("nphm/identities/subject_001.bin"),
    );

    // Fit: more iterations bring the posed surface closer to the scans.
    let fit = |iterations: usize, out: &str| {
        let config = p(&format!("fit{iterations}.toml"));
        std::fs::write(
            &config,
            format!(
                "iterations = {iterations}\nlate_after = {iterations}\npoints_per_frame = 200\n\
                 lambda_landmarks = 0.0\n"
            ),
        )
        .unwrap();
        ok(&facetalk(&[
            "fit",
            &p("data/subject_001/seq_000"),
            "--nphm",
            &model,
            "--id",
            &id,
            "--config",
            &config,
            "-o",
            &p(out),
        ]));
        let report: serde_json::Value = serde_json::from_slice(
            &std::fs::read(p(&out.replace(".safetensors", ".report.json"))).unwrap(),
        )
        .unwrap();
        let frames = report.as_array().unwrap();
        frames
            .iter()
            .map(|f| f["mean_abs_sdf"].as_f64().unwrap())
            .sum::<f64>()
            / frames.len() as f64
    };
    let (start, fitted) = (fit(1, "fit1.safetensors"), fit(100, "fit100.safetensors"));
    eprintln!("fit: mean |SDF| at the scans {start:.2e} after 1 iteration, {fitted:.2e} after 100");
    assert!(fitted < 0.9 * start, "mean |SDF| {start} -> {fitted}");

    // Diffusion on latent codes (the fitted sequence and the trained ones) with their speech.
    let mut manifest = String::new();
    for (codes, audio) in [
        (
            p("fit100.safetensors"),
            p("data/subject_001/seq_000/audio.wav"),
        ),
        (
            p("nphm/sequences/subject_000_seq_000.safetensors"),
            p("data/subject_000/seq_000/audio.wav"),
        ),
    ] {
        manifest += &format!("[[sequence]]\ncodes = \"{codes}\"\naudio = \"{audio}\"\n");
    }
    manifest += &format!(
        "[[sequence]]\ncodes = \"{}\"\naudio = \"{}\"\nvalidation = true\n",
        p("nphm/sequences/subject_001_seq_000.safetensors"),
        p("data/subject_001/seq_000/audio.wav")
    );
    std::fs::write(p("data.toml"), manifest).unwrap();
    std::fs::write(
        p("diffusion.toml"),
        "[model]\nexpression_dim = 6\naudio_dim = 64\nd_model = 16\nn_layers = 1\nn_heads = 2\n\
         d_ff = 32\n[training]\nclip_frames = 12\nbatch_size = 4\nsteps = 60\n\
         checkpoint_every = 10\nlog_every = 5\n",
    )
    .unwrap();
    ok(&facetalk(&[
        "train",
        "--data",
        &p("data.toml"),
        "--config",
        &p("diffusion.toml"),
        "-o",
        &p("run"),
    ]));
    let losses: Vec<f64> = std::fs::read_to_string(p("run/loss.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    eprintln!("diffusion loss {losses:?}");
    // Logged every 5 steps of a batch of 4 clips: noisy, so thirds are compared.
    let third = losses.len() / 3;
    let mean = |l: &[f64]| l.iter().sum::<f64>() / l.len() as f64;
    assert!(
        third > 0 && mean(&losses[losses.len() - third..]) < 0.95 * mean(&losses[..third]),
        "{losses:?}"
    );

    // Sample codes for new speech and mesh them: one topology, every frame.
    let speech = root().join("tests/fixtures/audio/speech-5s.wav");
    ok(&facetalk(&[
        "sample",
        speech.to_str().unwrap(),
        "--model",
        &p("run/model.safetensors"),
        "--steps",
        "5",
        "-o",
        &p("sampled.safetensors"),
    ]));
    let sampled = TensorFile::open(p("sampled.safetensors")).unwrap();
    let codes = sampled.tensor("expression").unwrap();
    assert_eq!(codes.shape, [120, 6], "5 s at 24 fps");
    assert!(codes.data.iter().all(|v| v.is_finite()));
    ok(&facetalk(&[
        "mesh",
        &p("sampled.safetensors"),
        "--nphm",
        &model,
        "--id",
        &id,
        "--resolution",
        "24",
        "--format",
        "pc2",
        "-o",
        &p("meshes"),
    ]));
    let cache = facetalk_mesh::sequence::read_point_cache(&dir.path().join("meshes/animation.pc2"))
        .unwrap();
    assert_eq!(cache.len(), 120);
    assert!(cache.iter().flatten().flatten().all(|v| v.is_finite()));
}
