//! The bundled demo on held-out speech (examples/heldout/: voices and sentences outside its
//! training corpus): the mouth opening follows the true motion and the lips close at some
//! bilabials; seeds give different blinks and the same seed repeats exactly. The bounds are the
//! measured level of today's bundle (docs/demo.md), below the targets it is meant to reach
//! (correlation 0.7, closure 80 %).

mod common;

/// Correlation of the mouth opening with the truth on clip1 (measured 0.349 at 64^3).
const CORRELATION: f64 = 0.30;
/// Bilabials of clip1 at which the lips close (measured 6 of 11).
const CLOSURE: f64 = 0.35;
/// Largest difference of a blink parameter between seeds 1 and 2 on clip2 (measured 0.232).
const BLINK_DIFFERENCE: f32 = 0.15;

use std::path::Path;

use common::{facetalk, ok, root};
use facetalk_core::TensorFile;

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
    // The blinks (columns 5 and 6 of the parametric head's codes) differ between the seeds.
    let largest = a
        .data
        .chunks_exact(8)
        .zip(b.data.chunks_exact(8))
        .flat_map(|(x, y)| [(x[5] - y[5]).abs(), (x[6] - y[6]).abs()])
        .fold(0.0f32, f32::max);
    eprintln!("largest blink difference between seeds 1 and 2: {largest:.3}");
    assert!(
        largest > BLINK_DIFFERENCE,
        "two seeds' blinks differ by at most {largest}"
    );
}
