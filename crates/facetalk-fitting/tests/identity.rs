//! Identity fits to scans of subjects whose truth is known: the parametric head's named
//! identity recovered from one neutral scan, and from expressive scans with their expressions;
//! a learned NPHM's code found again from a scan of a subject it was trained on.

use burn::prelude::*;
use facetalk_fitting::{IdentityFitConfig, fit_identity};
use facetalk_nphm::train::truth::{self, SubjectTruth};
use facetalk_nphm::train::{NphmSizes, NphmTrainer, NphmTrainingConfig, TrainingSubject};
use facetalk_nphm::{HeadModel, ParametricHead};

fn held_out_identity() -> Vec<f32> {
    vec![0.6, -0.4, 0.3, -0.7, 0.5, 0.2, -0.3, 0.4, -0.5, 0.6]
}

fn scan(identity: &[f32], points: usize, seed: u64) -> SubjectTruth {
    SubjectTruth::new(identity, &[[0.0; 3]; 24], points, seed)
}

fn mean_abs(v: impl Iterator<Item = f32>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for x in v {
        sum += x.abs() as f64;
        n += 1;
    }
    sum / n as f64
}

/// Mean |d| in mm (1 mm = 0.004 units).
fn mm(v: f64) -> f64 {
    v / 0.004
}

#[test]
fn a_neutral_scan_gives_back_the_parametric_identity() {
    let truth = held_out_identity();
    let head = ParametricHead::new(&Device::flex());
    let config = IdentityFitConfig {
        iterations: 150,
        points: 512,
        late_after: 100,
        learning_rate: 0.03,
        ..IdentityFitConfig::default()
    };
    let surface = scan(&truth, 4000, 1).surface;
    let fit = fit_identity(
        &head,
        &[surface],
        false,
        &config,
        &Device::flex().autodiff(),
        |_, _, _| {},
    )
    .unwrap();
    // Both ways within 0.05 mm: the scan from the fitted head, the fitted head from the truth.
    let fitted = scan(&fit.identity, 2000, 3);
    let t = scan(&truth, 1, 0);
    let back = mean_abs(
        fitted
            .surface
            .iter()
            .map(|&p| truth::canonical_sdf(&t.geometry, p)),
    );
    assert!(
        mm(fit.mean_abs_sdf[0]) < 0.05,
        "{} mm",
        mm(fit.mean_abs_sdf[0])
    );
    assert!(mm(back) < 0.05, "{} mm", mm(back));
    // The parameters that move much of the surface come back; the nose, lips, eyes and ears
    // cover too little of it for a mean over the scan to pin them down.
    for i in 0..6 {
        assert!(
            (fit.identity[i] - truth[i]).abs() < 0.02,
            "{:?} vs {truth:?}",
            fit.identity
        );
    }
    assert!(fit.losses.last() < fit.losses.first());
}

#[test]
fn expressive_scans_give_back_identity_and_expressions() {
    let truth = held_out_identity();
    let head = ParametricHead::new(&Device::flex());
    let t = scan(&truth, 3000, 2);
    let expressions = [
        [0.7f32, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.3],
        [0.1, 0.5, 0.0, 0.4, 0.0, 0.9, 0.9, 0.0],
    ];
    let scans: Vec<Vec<[f32; 3]>> = expressions
        .iter()
        .map(|e| t.surface.iter().map(|&c| t.posed(c, e)).collect())
        .collect();
    let config = IdentityFitConfig {
        iterations: 250,
        points: 512,
        late_after: 180,
        learning_rate: 0.03,
        ..IdentityFitConfig::default()
    };
    let fit = fit_identity(
        &head,
        &scans,
        true,
        &config,
        &Device::flex().autodiff(),
        |_, _, _| {},
    )
    .unwrap();
    for m in &fit.mean_abs_sdf {
        assert!(mm(*m) < 0.1, "{} mm", mm(*m));
    }
    // The fitted heads lie on the true posed surfaces.
    let fitted = scan(&fit.identity, 2000, 3);
    for (e_fit, e_true) in fit.expressions.iter().zip(&expressions) {
        let back = mean_abs(
            fitted
                .surface
                .iter()
                .map(|&c| t.correspondence(fitted.posed(c, e_fit), e_true).1),
        );
        assert!(mm(back) < 0.1, "{} mm", mm(back));
    }
    // Jaw and brows come back; the lids cover too little of the head to be pinned down.
    let e = &fit.expressions;
    assert!(
        (e[0][0] - 0.7).abs() < 0.05 && (e[0][7] - 0.3).abs() < 0.05,
        "{e:?}"
    );
    assert!(e[1][0].abs() - 0.1 < 0.05, "{e:?}");
    for i in 0..6 {
        assert!(
            (fit.identity[i] - truth[i]).abs() < 0.05,
            "{:?} vs {truth:?}",
            fit.identity
        );
    }
}

#[test]
fn a_learned_nphm_finds_a_trained_subject_again() {
    let subjects: Vec<TrainingSubject> = (0..2)
        .map(|s| TrainingSubject {
            identity: (0..10)
                .map(|i| ((s * 5 + i * 3) % 7) as f32 / 7.0 - 0.4)
                .collect(),
            expressions: vec![vec![0.0; 8]],
        })
        .collect();
    let sizes = NphmSizes {
        lat_glob: 8,
        lat_loc: 4,
        pos_mlp_dim: 16,
        id_hidden: 32,
        id_layers: 3,
        expression_dim: 4,
        compressed_dim: 4,
        ex_hidden: 16,
        ex_layers: 3,
        n_hyper: 2,
        neighbours: 4,
        blend_std: 4.0,
    };
    let training = NphmTrainingConfig {
        identity_steps: 300,
        expression_steps: 0,
        subjects_per_step: 2,
        surface_points: 128,
        near_points: 128,
        space_points: 32,
        surface_pool: 2000,
        learning_rate: 2e-3,
        code_learning_rate: 5e-3,
        warmup_steps: 5,
        ..NphmTrainingConfig::default()
    };
    let device = Device::flex().autodiff();
    let mut trainer = NphmTrainer::new(sizes, training, &subjects, &device).unwrap();
    while trainer.step < trainer.steps() {
        trainer.train_step().unwrap();
    }
    let model = trainer.exported_model();
    let surface = scan(&subjects[1].identity, 3000, 7).surface;
    let config = IdentityFitConfig {
        iterations: 200,
        points: 1024,
        late_after: 150,
        ..IdentityFitConfig::default()
    };
    let fit = fit_identity(
        &model,
        std::slice::from_ref(&surface),
        false,
        &config,
        &device,
        |_, _, _| {},
    )
    .unwrap();
    // As close to the scan as the trained code itself.
    let plain = Device::flex();
    let at = |code: Vec<f32>| {
        let n = code.len();
        let id = model
            .identity(Tensor::from_data(TensorData::new(code, [n]), &plain))
            .unwrap();
        let q: Vec<f32> = surface
            .iter()
            .flat_map(|p| [p[0], p[1], p[2], 0.0, 0.0])
            .collect();
        let sdf = model
            .canonical_sdf(
                Tensor::from_data(TensorData::new(q, [surface.len(), 5]), &plain),
                &id,
            )
            .unwrap();
        let v = facetalk_tensor::HostTensor::from_tensor(sdf).data;
        v.iter().map(|x| x.abs() as f64).sum::<f64>() / v.len() as f64
    };
    let trained = at(trainer.identity_code(1));
    let zero = at(vec![0.0; trainer.identity_code(1).len()]);
    let fitted = fit.mean_abs_sdf[0];
    assert!((fitted - at(fit.identity.clone())).abs() < 1e-6);
    assert!(
        fitted < 1.2 * trained && fitted < 0.5 * zero,
        "fitted {:.3} mm, trained {:.3} mm, zero code {:.3} mm",
        mm(fitted),
        mm(trained),
        mm(zero)
    );
}
