//! `facetalk align` on the held-out clips (a voice and sentences the bundled encoder never
//! heard): the phonemes espeak-ng gives the text, placed within a few tens of ms of espeak-ng's
//! own timings, in the format `synth` writes. Needs espeak-ng (as `synth` does).

mod common;

use common::{facetalk, ok, root};
use facetalk_eval::{BoundaryErrors, boundary_errors_ms};
use facetalk_tensor::TensorFile;

#[test]
fn aligned_phonemes_start_where_espeak_spoke_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut errors = Vec::new();
    for clip in ["clip1", "clip2"] {
        let held_out = root().join("examples/heldout");
        let truth = TensorFile::open(held_out.join(format!("{clip}.truth.safetensors"))).unwrap();
        let (text, voice) = (&truth.metadata["text"], &truth.metadata["voice"]);
        let out = dir.path().join(format!("{clip}.tsv"));
        let wav = held_out.join(format!("{clip}.wav"));
        let timings = held_out.join(format!("{clip}.phonemes.tsv"));
        let run = facetalk(&[
            "align",
            wav.to_str().unwrap(),
            "--text",
            text,
            "--voice",
            voice,
            "--compare",
            timings.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]);
        ok(&run);
        assert!(String::from_utf8_lossy(&run.stdout).contains("start error median"));
        let aligned = facetalk_synth::read_phonemes(&out).unwrap();
        let true_rows = facetalk_synth::read_phonemes(&timings).unwrap();
        errors.extend(boundary_errors_ms(&aligned, &true_rows).unwrap());
    }
    let e = BoundaryErrors::of(&errors);
    eprintln!("{e:?}");
    // Measured: median 10 ms, 90th percentile 43 ms over the 85 phonemes (10 ms grid).
    assert!(e.phonemes >= 80, "{e:?}");
    assert!(e.median_ms <= 20.0 && e.p90_ms <= 70.0, "{e:?}");
}

#[test]
fn text_that_does_not_fit_the_audio_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.tsv");
    let wav = root().join("examples/heldout/clip1.wav");
    let long = "word ".repeat(400);
    let run = facetalk(&[
        "align",
        wav.to_str().unwrap(),
        "--text",
        &long,
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("clip1.wav") && err.contains("frames"), "{err}");
    assert!(!out.exists());
}
