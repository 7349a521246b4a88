//! A recorded voice (examples/recorded: CMU ARCTIC a0009, speaker SLT, held out from
//! everything), against reference phone timings that do not come from this project (the HTS
//! labels shipped with it): `align` places the phonemes near them, and the bundled demo's mouth
//! follows them. Needs espeak-ng (for `align`).

mod common;

use common::{facetalk, ok, root};
use facetalk_eval::{BoundaryErrors, matched_errors_ms};

const TEXT: &str = "He turned sharply, and faced Gregson across the table.";

fn recording() -> (String, String) {
    let dir = root().join("examples/recorded");
    let s = |name: &str| dir.join(name).to_str().unwrap().to_string();
    (s("arctic_a0009.wav"), s("arctic_a0009.phonemes.tsv"))
}

#[test]
fn aligned_phonemes_of_a_recorded_voice_start_near_the_reference() {
    let (wav, reference) = recording();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("aligned.tsv");
    ok(&facetalk(&[
        "align",
        &wav,
        "--text",
        TEXT,
        "--voice",
        "en-us",
        "-o",
        out.to_str().unwrap(),
    ]));
    let aligned = facetalk_synth::read_phonemes(&out).unwrap();
    let truth = facetalk_synth::read_phonemes(reference.as_ref()).unwrap();
    let e = BoundaryErrors::of(&matched_errors_ms(&aligned, &truth));
    eprintln!("{e:?}");
    // Measured with the bundled encoder: 30 phonemes matched, median 35 ms, 90th percentile
    // 95 ms (10, 28 ms on held-out espeak-ng voices, docs/audio.md).
    assert!(e.phonemes >= 25, "{e:?}");
    assert!(e.median_ms <= 50.0 && e.p90_ms <= 130.0, "{e:?}");
}

#[test]
fn the_bundled_demo_follows_a_recorded_voice() {
    let (wav, reference) = recording();
    let dir = tempfile::tempdir().unwrap();
    let anim = dir.path().join("anim");
    let id = root().join("assets/demo/identity.bin");
    ok(&facetalk(&[
        "animate",
        &wav,
        "--id",
        id.to_str().unwrap(),
        "--resolution",
        "64",
        "-o",
        anim.to_str().unwrap(),
    ]));
    let metrics = dir.path().join("metrics.json");
    ok(&facetalk(&[
        "evaluate",
        anim.to_str().unwrap(),
        "--phonemes",
        &reference,
        "-o",
        metrics.to_str().unwrap(),
    ]));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&metrics).unwrap()).unwrap();
    let correlation = m["timings"]["correlation"].as_f64().unwrap();
    eprintln!("correlation with the reference timings {correlation:.3}");
    // Measured: 0.384 (docs/demo.md, "Recorded speech"); the held-out espeak-ng clips give
    // 0.6-0.7 against their timings.
    assert!(correlation >= 0.3, "{correlation}");
}
