//! The bundled NPHM demo (assets/demo-nphm/: a learned backward NPHM, diffusion in its latent
//! expression space, a held-out subject's fitted identity) on held-out speech: one topology
//! for every frame (a point cache), and a mouth that follows the phoneme timings. The bound sits
//! below what today's bundle measures on these two clips; docs/demo.md ("The NPHM demo")
//! measures it over more clips beside the parametric demo.

mod common;

use std::path::Path;

use common::{facetalk, ok, root};

/// Correlation of the mouth opening with the articulation rule's for the phoneme timings, the
/// mean of clip1 and clip2 at 64^3 (measured 0.492 and 0.649: 0.570).
const TIMING_CORRELATION: f64 = 0.45;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn the_nphm_demo_animates_held_out_speech_with_one_topology() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = root().join("assets/demo-nphm");
    let nphm = bundle.join("nphm.safetensors");
    let mut correlations = Vec::new();
    for clip in ["clip1", "clip2"] {
        let clip = root().join("examples/heldout").join(clip);
        let out = dir.path().join(clip.file_name().unwrap());
        ok(&facetalk(&[
            "animate",
            &format!("{}.wav", clip.display()),
            "--id",
            s(&bundle.join("identity.bin")),
            "--nphm",
            s(&nphm),
            "--model",
            s(&bundle.join("diffusion.safetensors")),
            "--resolution",
            "64",
            "--format",
            "pc2",
            "-o",
            s(&out),
        ]));
        assert!(
            out.join("animation.pc2").exists() && out.join("topology.obj").exists(),
            "one topology for the learned head's frames"
        );
        let metrics = out.join("metrics.json");
        ok(&facetalk(&[
            "evaluate",
            s(&out),
            "--nphm",
            s(&nphm),
            "--phonemes",
            &format!("{}.phonemes.tsv", clip.display()),
            "-o",
            s(&metrics),
        ]));
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
        correlations.push(m["timings"]["correlation"].as_f64().unwrap());
    }
    let mean = correlations.iter().sum::<f64>() / correlations.len() as f64;
    assert!(
        mean >= TIMING_CORRELATION,
        "correlation with the timings {correlations:?}"
    );

    // A second seed of clip1: the diversity on the vertices of the mouth and the upper face
    // (the learned code names no regions).
    let clip1 = dir.path().join("clip1");
    let seed1 = dir.path().join("clip1-seed1");
    ok(&facetalk(&[
        "animate",
        s(&root().join("examples/heldout/clip1.wav")),
        "--id",
        s(&bundle.join("identity.bin")),
        "--nphm",
        s(&nphm),
        "--model",
        s(&bundle.join("diffusion.safetensors")),
        "--seed",
        "1",
        "--resolution",
        "64",
        "--format",
        "pc2",
        "-o",
        s(&seed1),
    ]));
    let metrics = dir.path().join("diversity.json");
    ok(&facetalk(&[
        "evaluate",
        s(&clip1),
        "--nphm",
        s(&nphm),
        "--sample-meshes",
        s(&clip1),
        s(&seed1),
        "-o",
        s(&metrics),
    ]));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
    for key in ["mouth_relative", "upper_face_relative"] {
        let d = m["diversity"][key].as_f64().unwrap();
        assert!(d > 0.05 && d < 2.0, "{key}: {d}");
    }
}
