//! The bundled demo on held-out speech (examples/heldout/: an accent and sentences outside its
//! training corpus): the mouth opening follows the true motion and the lips close at most
//! bilabials; seeds give different blinks and the same seed repeats exactly. The bounds sit below
//! what today's bundle measures on these two clips: two clips are one draw, where docs/demo.md
//! measures the targets (correlation 0.7, closure 80 %) over 24 clips a held-out set.

mod common;

/// Correlation of the mouth opening with the truth, the mean of clip1 and clip2 (measured
/// 0.651 and 0.747 at 64^3: 0.699).
const CORRELATION: f64 = 0.60;
/// Bilabials of clip1 and clip2 at which the lips close (measured 10 of 11 and 9 of 10: 90 %).
const CLOSURE: f64 = 0.70;
/// The truth's mouth opening against the articulation rule's jaw for the phoneme timings alone
/// (measured 0.949 and 0.978), and how far the animation's correlation with those timings may
/// stray from its correlation with the truth meshes, the mean of both clips (measured 0.692
/// against 0.699): timings score a recording without truth meshes as the meshes would.
const TRUTH_FOLLOWS_TIMINGS: f64 = 0.9;
const TIMINGS_AS_TRUTH: f64 = 0.05;
/// How much more the blinks than the mouth differ between seeds 1 to 4, each relative to its own
/// motion (`relative_diversity`), the mean of clip1 and clip2 (measured 0.783 / 0.336 and
/// 0.507 / 0.324: 1.9).
const BLINKS_OVER_MOUTH: f32 = 1.4;

use std::path::Path;

use common::{facetalk, ok, root};
use facetalk_eval::relative_diversity;
use facetalk_nphm::parametric::{BLINK_LEFT, BROW_RAISE, JAW_OPEN};
use facetalk_tensor::TensorFile;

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

/// `evaluate` of the mesh sequence `meshes` with `extra` flags, as JSON.
fn evaluate(meshes: &Path, extra: &[&str], out: &Path) -> serde_json::Value {
    let mut args = vec!["evaluate", s(meshes)];
    args.extend(extra);
    args.extend(["-o", s(out)]);
    ok(&facetalk(&args));
    serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap()
}

/// `animate` of a held-out clip at 64^3, measured against its truth: (mouth-opening
/// correlation, lips closed, bilabials, correlation with the phoneme timings alone).
fn lip_sync(clip: &str, dir: &Path) -> (f64, u64, u64, f64) {
    let clip = root().join("examples/heldout").join(clip);
    let anim = dir.join("anim");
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
    let truth = dir.join("truth");
    mesh(
        Path::new(&format!("{}.truth.safetensors", clip.display())),
        &truth,
    );
    let phonemes = format!("{}.phonemes.tsv", clip.display());
    let m = evaluate(
        &anim,
        &["--phonemes", &phonemes, "--truth", s(&truth)],
        &dir.join("metrics.json"),
    );
    let t = evaluate(&truth, &["--phonemes", &phonemes], &dir.join("truth.json"));
    let truth_timings = t["timings"]["correlation"].as_f64().unwrap();
    assert!(
        truth_timings >= TRUTH_FOLLOWS_TIMINGS,
        "the truth against its timings: {truth_timings}"
    );
    let closure = &m["bilabial_closure"];
    let truth_closure = closure["truth_fraction"].as_f64().unwrap();
    assert!(
        truth_closure >= 0.99,
        "the truth closes at every bilabial: {truth_closure}"
    );
    (
        m["truth"]["correlation"].as_f64().unwrap(),
        closure["closed"].as_u64().unwrap(),
        closure["bilabials"].as_u64().unwrap(),
        m["timings"]["correlation"].as_f64().unwrap(),
    )
}

#[test]
fn bundled_demo_lip_syncs_held_out_speech() {
    let dir = tempfile::tempdir().unwrap();
    let (mut correlation, mut closed, mut bilabials, mut timings) = (0.0, 0, 0, 0.0);
    for clip in ["clip1", "clip2"] {
        let out = dir.path().join(clip);
        let (c, k, b, t) = lip_sync(clip, &out);
        eprintln!(
            "{clip}: correlation {c:.3} ({t:.3} with the timings), lips closed at {k} of {b} \
             bilabials"
        );
        correlation += c / 2.0;
        timings += t / 2.0;
        closed += k;
        bilabials += b;
    }
    let closure = closed as f64 / bilabials as f64;
    assert!(
        correlation >= CORRELATION,
        "mean correlation {correlation:.3}"
    );
    assert!(closure >= CLOSURE, "closure {closed} / {bilabials}");
    assert!(
        (timings - correlation).abs() <= TIMINGS_AS_TRUTH,
        "correlation {correlation:.3} with the truth, {timings:.3} with the timings"
    );
}

#[test]
fn seeds_give_different_samples_and_repeat_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let sample = |clip: &str, seed: u64| {
        let out = dir.path().join(format!("{clip}-{seed}.safetensors"));
        let wav = root().join(format!("examples/heldout/{clip}.wav"));
        let model = root().join("assets/demo/diffusion.safetensors");
        ok(&facetalk(&[
            "sample",
            s(&wav),
            "--model",
            s(&model),
            "--seed",
            &seed.to_string(),
            "-o",
            s(&out),
        ]));
        TensorFile::open(&out).unwrap().tensors["expression"].clone()
    };
    assert_eq!(
        sample("clip2", 1),
        sample("clip2", 1),
        "the same seed gives the same codes"
    );
    // The mouth follows the audio, so it agrees between the seeds far more than the blinks
    // (columns 5 and 6 of the parametric head's codes) do, each measured against its own motion.
    // Four seeds and two clips: a single pair of one clip varies too much to bound.
    let mut ratio = 0.0;
    for clip in ["clip1", "clip2"] {
        let samples: Vec<_> = (1..=4).map(|seed| sample(clip, seed)).collect();
        assert!(samples.iter().all(|x| x.shape == samples[0].shape));
        let blinks = relative_diversity(&samples, BLINK_LEFT..BROW_RAISE).unwrap();
        let mouth = relative_diversity(&samples, JAW_OPEN..BLINK_LEFT).unwrap();
        eprintln!("{clip}, relative diversity of seeds 1-4: blinks {blinks:.3}, mouth {mouth:.3}");
        ratio += blinks / mouth / 2.0;
    }
    assert!(
        ratio > BLINKS_OVER_MOUTH,
        "blinks differ {ratio:.2} times as much as the mouth between seeds: they barely differ"
    );
}

#[test]
fn sample_without_a_model_samples_with_the_bundled_one() {
    let dir = tempfile::tempdir().unwrap();
    let wav = root().join("examples/heldout/clip1.wav");
    let model = root().join("assets/demo/diffusion.safetensors");
    let run = |extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut args = vec!["sample", s(&wav), "--steps", "5", "-o", s(&out)];
        args.extend(extra);
        ok(&facetalk(&args));
        TensorFile::open(&out).unwrap().tensors["expression"].clone()
    };
    let given = run(&["--model", s(&model)], "given.safetensors");
    assert_eq!(run(&[], "bundled.safetensors"), given);
}
