//! The landmark term on the parametric head: a blink and sealed lips, which the scan points
//! alone leave unfitted, are recovered from detected landmarks.

use burn::prelude::*;
use facetalk_fitting::{FitConfig, Frame, LandmarkTargets, fit_sequence};
use facetalk_nphm::parametric::{BLINK_LEFT, JAW_OPEN, LANDMARKS, LIP_PRESS, MM};
use facetalk_nphm::{HeadModel, ParametricHead};
use facetalk_synth::capture::{CaptureConfig, canonical_mesh, detect_landmarks, posed_mesh, scan};

/// Six frames: the jaw a little open, the lips pressed shut in frames 1-3, the left eye
/// (mostly) closed in frames 2-3.
fn truth() -> Vec<Vec<f32>> {
    (0..6)
        .map(|f| {
            let mut c = vec![0.0f32; 8];
            c[JAW_OPEN] = 0.2;
            c[LIP_PRESS] = if (1..=3).contains(&f) { 0.9 } else { 0.0 };
            c[BLINK_LEFT] = if (2..=3).contains(&f) { 0.8 } else { 0.0 };
            c
        })
        .collect()
}

#[test]
fn landmarks_recover_a_blink_and_sealed_lips() {
    let plain = Device::flex();
    let head = ParametricHead::new(&plain);
    let id_code = || Tensor::<1>::zeros([10], &plain);
    let identity = head.identity(id_code()).unwrap();
    let capture = CaptureConfig {
        points: 3000,
        resolution: 64,
        ..CaptureConfig::default()
    };
    let canonical = canonical_mesh(&head, &identity, capture.resolution, &plain).unwrap();
    let truth = truth();
    let frames: Vec<Frame> = truth
        .iter()
        .enumerate()
        .map(|(f, code)| {
            let mesh = posed_mesh(&head, &identity, &canonical, code, &plain).unwrap();
            Frame {
                number: f as u64,
                path: format!("frame_{f}").into(),
                points: scan(&mesh, &capture, f as u64)
                    .iter()
                    .map(|p| [p[0], p[1], p[2]])
                    .collect(),
            }
        })
        .collect();
    let targets = LandmarkTargets {
        model_index: (0..LANDMARKS.len()).collect(),
        points: truth
            .iter()
            .enumerate()
            .map(|(f, code)| {
                detect_landmarks(&head, &identity, code, &capture, 100 + f as u64, &plain)
            })
            .collect(),
    };

    let device = plain.clone().autodiff();
    let model = ParametricHead::new(&device);
    let id = model.identity(id_code().to_device(&device)).unwrap();
    let config = |lambda_landmarks| FitConfig {
        points_per_frame: 500,
        lambda_landmarks,
        ..FitConfig::default()
    };
    let fit = |lambda: f64| {
        fit_sequence(
            &model,
            &id,
            &frames,
            Some(&targets),
            &config(lambda),
            &device,
            None,
            |_, _, _, _| {},
        )
        .unwrap()
    };
    // What the points barely see, measured on the posed landmarks: the lip gap and the left
    // eye's lid aperture over frames 1-4 (mm, largest error against the truth).
    let distance =
        |a: [f32; 3], b: [f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt() / MM;
    let shape = |code: &[f32]| {
        let l = head.landmarks(
            &identity,
            Tensor::from_data(TensorData::new(code.to_vec(), [8]), &plain),
        );
        (distance(l[0], l[1]), distance(l[4], l[5]))
    };
    let errors = |codes: &[Vec<f32>]| {
        let (gap, lid) = (1..=4).fold((0.0f32, 0.0f32), |(g, a), f| {
            let ((gf, af), (gt, at)) = (shape(&codes[f]), shape(&truth[f]));
            (g.max((gf - gt).abs()), a.max((af - at).abs()))
        });
        (gap, lid)
    };
    let with = errors(&fit(30.0));
    let without = errors(&fit(0.0));
    println!(
        "largest error (lip gap, lid aperture; mm): with landmarks {with:?}, points only {without:?}"
    );
    // Measured: with landmarks 0.32 / 0.28 mm; points only 3.9 / 8.0 mm.
    assert!(
        without.1 > 4.0,
        "points alone were expected to miss the blink: {without:?}"
    );
    assert!(with.0 < 0.6 && with.1 < 1.0, "{with:?}");
}
