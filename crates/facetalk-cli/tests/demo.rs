//! The bundled demo on held-out speech (examples/heldout/: voices and sentences outside its
//! training corpus): the mouth opening follows the true motion and the lips close at some
//! bilabials; seeds give different blinks and the same seed repeats exactly. The bounds are the
//! measured level of today's bundle (docs/demo.md), below the targets it is meant to reach
//! (correlation 0.7, closure 80 %).

mod common;

/// Correlation of the mouth opening with the truth on clip1 (measured 0.584 at 64^3).
const CORRELATION: f64 = 0.50;
/// Bilabials of clip1 at which the lips close (measured 8 of 11; 7 passes).
const CLOSURE: f64 = 0.60;
/// How much more the blinks than the mouth differ between seeds 1 and 2 on clip2, each relative
/// to its own motion (`relative_diversity`; measured 1.06 / 0.53 = 2.0).
const BLINKS_OVER_MOUTH: f32 = 1.4;

use std::path::Path;

use common::{facetalk, ok, root};
use facetalk_core::TensorFile;
use facetalk_diffusion::relative_diversity;
use facetalk_nphm::parametric::{BLINK_LEFT, BROW_RAISE, JAW_OPEN};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `facetalk mesh` of `codes` with the bundled head and identity at 64^3 as a point cache.
fn mesh(codes: &Path, out: &Path) {
    ok(&facetalk(&[
        "mesh",
        s(codes),
        "--nphm",
        s(&root().join("assets/demo/nphm.safetensors")),
        "--id",
        s(&root().join("assets/demo/identity.bin")),
        "--resolution",
        "64",
        "--format",
        "pc2",
        "-o",
        s(out),
    ]));
}

#[test]
fn bundled_demo_lip_syncs_held_out_speech() {
    let dir = tempfile::tempdir().unwrap();
    let clip = root().join("examples/heldout/clip1");
    let anim = dir.path().join("anim");
    ok(&facetalk(&[
        "animate",
        &format!("{}.wav", clip.display()),
        "--id",
        s(&root().join("assets/demo/identity.bin")),
        "--resolution",
        "64",
        "--format",
        "pc2",
        "-o",
        s(&anim),
    ]));
    let truth = dir.path().join("truth");
    mesh(
        Path::new(&format!("{}.truth.safetensors", clip.display())),
        &truth,
    );
    let metrics = dir.path().join("metrics.json");
    ok(&facetalk(&[
        "evaluate",
        s(&anim),
        "--phonemes",
        &format!("{}.phonemes.tsv", clip.display()),
        "--truth",
        s(&truth),
        "-o",
        s(&metrics),
    ]));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
    let correlation = m["truth"]["correlation"].as_f64().unwrap();
    let closure = m["bilabial_closure"]["fraction"].as_f64().unwrap();
    let truth_closure = m["bilabial_closure"]["truth_fraction"].as_f64().unwrap();
    eprintln!("correlation {correlation:.3}, closure {closure:.2} (truth {truth_closure:.2})");
    assert!(
        truth_closure >= 0.99,
        "the truth closes at every bilabial: {truth_closure}"
    );
    assert!(correlation >= CORRELATION, "correlation {correlation:.3}");
    assert!(closure >= CLOSURE, "closure {closure:.2}");
}

#[test]
fn seeds_give_different_samples_and_repeat_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let wav = root().join("examples/heldout/clip2.wav");
    let sample = |seed: &str, name: &str| {
        let out = dir.path().join(name);
        let model = root().join("assets/demo/diffusion.safetensors");
        ok(&facetalk(&[
            "sample",
            s(&wav),
            "--model",
            s(&model),
            "--seed",
            seed,
            "-o",
            s(&out),
        ]));
        TensorFile::open(&out).unwrap().tensors["expression"].clone()
    };
    let (a, again, b) = (sample("1", "a"), sample("1", "again"), sample("2", "b"));
    assert_eq!(a, again, "the same seed gives the same codes");
    assert_eq!(a.shape, b.shape);
    // The mouth follows the audio, so it agrees between the seeds far more than the blinks
    // (columns 5 and 6 of the parametric head's codes) do, each measured against its own motion.
    let pair = [a, b];
    let blinks = relative_diversity(&pair, BLINK_LEFT..BROW_RAISE).unwrap();
    let mouth = relative_diversity(&pair, JAW_OPEN..BLINK_LEFT).unwrap();
    eprintln!("relative diversity of seeds 1 and 2: blinks {blinks:.3}, mouth {mouth:.3}");
    assert!(
        blinks > BLINKS_OVER_MOUTH * mouth,
        "blinks {blinks:.3} vs mouth {mouth:.3}: the seeds' blinks barely differ"
    );
}
