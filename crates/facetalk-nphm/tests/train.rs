//! Training a backward NPHM on the parametric head: the loss falls in both stages, a resumed
//! run equals an uninterrupted one, the trained SDF is a distance (|grad| near 1 at the surface)
//! and the written model loads back as the same model.

use burn::prelude::*;
use facetalk_nphm::train::truth::SubjectTruth;
use facetalk_nphm::train::{NphmSizes, NphmTrainer, NphmTrainingConfig, Stage, TrainingSubject};
use facetalk_nphm::{HeadModel, NphmModel, save};
use facetalk_tensor::HostTensor;

fn tiny_sizes() -> NphmSizes {
    NphmSizes {
        lat_glob: 8,
        lat_loc: 4,
        pos_mlp_dim: 16,
        id_hidden: 32,
        id_layers: 3,
        expression_dim: 8,
        compressed_dim: 4,
        ex_hidden: 32,
        ex_layers: 3,
        n_hyper: 2,
        neighbours: 4,
        blend_std: 4.0,
    }
}

fn subjects() -> Vec<TrainingSubject> {
    (0..2)
        .map(|s| TrainingSubject {
            identity: (0..10)
                .map(|i| ((s * 7 + i * 3) % 11) as f32 / 11.0 - 0.5)
                .collect(),
            expressions: (0..6)
                .map(|f| {
                    let t = f as f32 / 5.0;
                    vec![t, 0.0, 0.1 * t, 0.0, 0.0, 1.0 - t, 0.0, 0.2]
                })
                .collect(),
        })
        .collect()
}

fn config(identity_steps: usize, expression_steps: usize) -> NphmTrainingConfig {
    NphmTrainingConfig {
        identity_steps,
        expression_steps,
        subjects_per_step: 2,
        surface_points: 128,
        near_points: 128,
        space_points: 32,
        frames_per_step: 4,
        posed_points: 96,
        posed_space_points: 16,
        surface_pool: 2000,
        learning_rate: 2e-3,
        code_learning_rate: 5e-3,
        warmup_steps: 5,
        ..NphmTrainingConfig::default()
    }
}

fn trainer(config: NphmTrainingConfig) -> NphmTrainer {
    NphmTrainer::new(
        tiny_sizes(),
        config,
        &subjects(),
        &Device::flex().autodiff(),
    )
    .unwrap()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn a_short_run_lowers_the_loss_of_both_stages() {
    let mut t = trainer(config(60, 120));
    let mut losses = [Vec::new(), Vec::new()];
    let mut correspondence = Vec::new();
    while t.step < t.steps() {
        let r = t.train_step().unwrap();
        losses[usize::from(r.stage == Stage::Expression)].push(r.loss);
        if r.stage == Stage::Expression {
            correspondence.push(r.terms[0].1);
        }
    }
    for (stage, l) in ["identity", "expression"].iter().zip(&losses) {
        let (first, last) = (mean(&l[..5]), mean(&l[l.len() - 5..]));
        assert!(last < 0.4 * first, "{stage}: loss {first:.4} -> {last:.4}");
    }
    // The deformation finds the correspondences to within 2 mm (L1 over the axes).
    let c = mean(&correspondence[correspondence.len() - 5..]);
    assert!(c < 2.0 * 0.004, "correspondence error {c:.4}");
}

fn state(t: &NphmTrainer) -> (std::collections::BTreeMap<String, HostTensor>, HostTensor) {
    (
        save::tensors(&t.exported_model()),
        t.expression_codes().clone(),
    )
}

#[test]
fn a_resumed_run_equals_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = dir.path().join("checkpoint.safetensors");
    let mut straight = trainer(config(4, 4));
    while straight.step < 8 {
        straight.train_step().unwrap();
    }
    let mut first = trainer(config(4, 4));
    for _ in 0..3 {
        first.train_step().unwrap();
    }
    first.save_checkpoint(&checkpoint).unwrap();
    drop(first);
    let mut resumed = trainer(config(4, 4));
    resumed.resume(&checkpoint).unwrap();
    assert_eq!(resumed.step, 3);
    while resumed.step < 8 {
        resumed.train_step().unwrap();
    }
    let (a, b) = (state(&straight), state(&resumed));
    assert_eq!(a.0, b.0, "weights");
    assert_eq!(a.1, b.1, "expression codes");
    assert_eq!(straight.identity_code(1), resumed.identity_code(1));
}

#[test]
fn the_trained_sdf_is_a_distance_at_the_surface_and_loads_back_unchanged() {
    // Drawn uniformly, as the surface points it is measured on below.
    let mut t = trainer(NphmTrainingConfig {
        focus_fraction: 0.0,
        ..config(300, 0)
    });
    while t.step < t.steps() {
        t.train_step().unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nphm.safetensors");
    save::write(&path, &t.exported_model(), serde_json::json!({})).unwrap();
    let device = Device::flex();
    let loaded = facetalk_nphm::load(&path, &device).unwrap();
    assert!(matches!(loaded, NphmModel::Backward(_)));
    assert_eq!(loaded.info().n_anchors, 24);
    assert_eq!(loaded.info().expression_dim, 8);
    // It lives in the parametric head's space and says where the mouth is.
    assert_eq!(loaded.mouth(), Some(facetalk_nphm::parametric::MOUTH));

    let subject = &subjects()[0];
    let anchors = vec![[0.0; 3]; 24];
    let truth = SubjectTruth::new(&subject.identity, &anchors, 400, 99);
    let id = loaded
        .identity(Tensor::from_data(
            TensorData::new(t.identity_code(0), [t.identity_code(0).len()]),
            &device,
        ))
        .unwrap();
    let h = 1e-3f32;
    let mut rows = Vec::new();
    for p in &truth.surface {
        for d in [[0.0; 3], [h, 0.0, 0.0], [0.0, h, 0.0], [0.0, 0.0, h]] {
            rows.extend([p[0] + d[0], p[1] + d[1], p[2] + d[2], 0.0, 0.0]);
        }
    }
    let n = truth.surface.len();
    let q = Tensor::from_data(TensorData::new(rows, [4 * n, 5]), &device);
    let f = HostTensor::from_tensor(loaded.canonical_sdf(q.clone(), &id).unwrap()).data;
    let mut norms: Vec<f32> = f
        .chunks_exact(4)
        .map(|v| {
            let g = [v[1] - v[0], v[2] - v[0], v[3] - v[0]].map(|d| d / h);
            (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
        })
        .collect();
    norms.sort_by(f32::total_cmp);
    let median = norms[n / 2];
    let surface = f.iter().step_by(4).map(|v| v.abs()).sum::<f32>() / n as f32;
    assert!((0.85..1.15).contains(&median), "median |grad F| {median}");
    // Within 1.25 mm of the true surface on average (1 mm = 0.004 units).
    assert!(surface < 0.005, "mean |F| on the surface {surface}");

    // The written model is the trained one: the same SDF as the trainer's own.
    let own = t.exported_model();
    let own_id = own
        .identity(Tensor::from_data(
            TensorData::new(t.identity_code(0), [t.identity_code(0).len()]),
            &device,
        ))
        .unwrap();
    let g = HostTensor::from_tensor(own.canonical_sdf(q, &own_id).unwrap()).data;
    let worst = f
        .iter()
        .zip(&g)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst < 1e-6, "written model differs by {worst}");
}

#[test]
fn a_written_model_reads_back_bit_for_bit() {
    let arch = NphmSizes::default().architecture();
    let device = Device::flex();
    let NphmModel::Backward(model) = facetalk_nphm::loader::random(&arch, 3, &device) else {
        panic!("backward architecture");
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    save::write(&path, &model, serde_json::json!({"trained_by": "test"})).unwrap();
    let NphmModel::Backward(loaded) = facetalk_nphm::load(&path, &device).unwrap() else {
        panic!("loads as backward");
    };
    assert_eq!(save::tensors(&loaded), save::tensors(&model));
    assert_eq!(loaded.info, model.info);
    assert_eq!(loaded.mouth, None);
}
