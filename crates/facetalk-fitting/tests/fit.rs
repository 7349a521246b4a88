//! Fitting on the small backward fixture: a known smooth trajectory, point clouds sampled from
//! its surfaces, fitted back from zero codes.

use std::convert::Infallible;

use burn::prelude::*;
use facetalk_core::TensorFile;
use facetalk_fitting::{FitConfig, FitState, Frame, fit_sequence};
use facetalk_mesh::{Grid, NarrowBand, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel, load};

const FRAMES: usize = 12;

struct Setup {
    /// For the fit: on an autodiff device.
    model: NphmModel,
    identity: IdentityState,
    device: Device,
    /// For sampling surfaces and measuring: no tape.
    plain: NphmModel,
    plain_identity: IdentityState,
    plain_device: Device,
    truth: Vec<Vec<f32>>,
    frames: Vec<Frame>,
}

fn surface_points(
    model: &NphmModel,
    id: &IdentityState,
    code: &[f32],
    dev: &Device,
) -> Vec<[f32; 3]> {
    let ex = model
        .expression(
            id,
            Tensor::from_data(TensorData::new(code.to_vec(), [code.len()]), dev),
        )
        .unwrap();
    let grid = Grid {
        resolution: 41,
        ..Grid::default()
    };
    let mut sdf = |p: &[[f32; 3]]| -> Result<Vec<f32>, Infallible> {
        let flat: Vec<f32> = p.iter().flatten().copied().collect();
        let x = Tensor::<2>::from_data(TensorData::new(flat, [p.len(), 3]), dev);
        Ok(model
            .posed_sdf(x, id, &ex)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap())
    };
    let (values, _) = evaluate_narrow_band(&grid, &NarrowBand::default(), &mut sdf).unwrap();
    marching_cubes(&grid, &values).unwrap().positions
}

fn setup() -> Setup {
    let device = Device::flex().autodiff();
    let plain_device = Device::flex();
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/nphm/backward_small.safetensors"
    );
    let model = load(path, &device).unwrap().valid();
    let plain = load(path, &plain_device).unwrap();
    let io = TensorFile::open(path).unwrap();
    let identity = model
        .identity(io.tensors["in.z_geo"].to_tensor(&device).unwrap())
        .unwrap();
    let plain_identity = plain
        .identity(io.tensors["in.z_geo"].to_tensor(&plain_device).unwrap())
        .unwrap();
    let base = &io.tensors["in.z_exp"].data;
    // A smooth trajectory: the fixture code scaled by a slow oscillation.
    let truth: Vec<Vec<f32>> = (0..FRAMES)
        .map(|f| {
            let s = 0.6 + 0.4 * (std::f32::consts::TAU * f as f32 / FRAMES as f32).sin();
            base.iter().map(|v| v * s).collect()
        })
        .collect();
    let frames = truth
        .iter()
        .enumerate()
        .map(|(f, code)| Frame {
            number: f as u64,
            path: format!("frame_{f}").into(),
            points: surface_points(&plain, &plain_identity, code, &plain_device),
        })
        .collect();
    Setup {
        model,
        identity,
        device,
        plain,
        plain_identity,
        plain_device,
        truth,
        frames,
    }
}

fn short_schedule(lambda_temp: f64) -> FitConfig {
    FitConfig {
        points_per_frame: 300,
        iterations: 80,
        learning_rate: 1e-1,
        late_learning_rate: 1e-2,
        late_after: 50,
        lambda_temp,
        ..FitConfig::default()
    }
}

fn mean_abs_sdf(s: &Setup, codes: &[Vec<f32>]) -> f64 {
    let mut total = 0.0;
    for (frame, code) in s.frames.iter().zip(codes) {
        let ex = s
            .plain
            .expression(
                &s.plain_identity,
                Tensor::from_data(TensorData::new(code.clone(), [code.len()]), &s.plain_device),
            )
            .unwrap();
        let flat: Vec<f32> = frame.points.iter().flatten().copied().collect();
        let x = Tensor::<2>::from_data(
            TensorData::new(flat, [frame.points.len(), 3]),
            &s.plain_device,
        );
        let v: f32 = s
            .plain
            .posed_sdf(x, &s.plain_identity, &ex)
            .unwrap()
            .abs()
            .mean()
            .into_scalar();
        total += v as f64;
    }
    total / codes.len() as f64
}

fn temporal_mae(codes: &[Vec<f32>]) -> f64 {
    let pairs = codes
        .windows(2)
        .flat_map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (a - b).abs() as f64));
    let n = (codes.len() - 1) * codes[0].len();
    pairs.sum::<f64>() / n as f64
}

#[test]
fn fitting_recovers_the_surfaces_smoothly_and_resumes_exactly() {
    let s = setup();
    let zeros = vec![vec![0.0f32; s.truth[0].len()]; FRAMES];
    let initial = mean_abs_sdf(&s, &zeros);
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = dir.path().join("fit.json");
    let interrupted = dir.path().join("interrupted.json");
    let config = short_schedule(FitConfig::default().lambda_temp);
    // Keep the checkpoint as it was when the second window began: an interruption there.
    let fitted = fit_sequence(
        &s.model,
        &s.identity,
        &s.frames,
        &config,
        &s.device,
        Some(&checkpoint),
        |k, _, it, _| {
            if k == 1 && it == 1 {
                std::fs::copy(&checkpoint, &interrupted).unwrap();
            }
        },
    )
    .unwrap();
    let after = mean_abs_sdf(&s, &fitted);
    let truth_sdf = mean_abs_sdf(&s, &s.truth);
    eprintln!(
        "mean |SDF| at the points: zero codes {initial:.4e}, fitted {after:.4e}, true codes {truth_sdf:.4e}"
    );
    // 80 iterations per window reach 17 % of the zero-code value (160: 14 %); the paper's 500
    // iterations are beyond a unit test's budget.
    assert!(after <= 0.2 * initial, "{after} vs {initial}");

    let without = fit_sequence(
        &s.model,
        &s.identity,
        &s.frames,
        &short_schedule(0.0),
        &s.device,
        None,
        |_, _, _, _| {},
    )
    .unwrap();
    let (with_mae, without_mae) = (temporal_mae(&fitted), temporal_mae(&without));
    eprintln!(
        "temporal MAE of adjacent codes: with temporal loss {with_mae:.4e}, without {without_mae:.4e}, truth {:.4e}",
        temporal_mae(&s.truth)
    );
    assert!(with_mae < without_mae);

    // Interrupted after the first window: the rerun continues from the checkpoint and ends equal.
    let state: FitState =
        serde_json::from_str(&std::fs::read_to_string(&interrupted).unwrap()).unwrap();
    assert_eq!(state.windows_done, 1);
    let mut windows_run = std::collections::BTreeSet::new();
    let resumed = fit_sequence(
        &s.model,
        &s.identity,
        &s.frames,
        &config,
        &s.device,
        Some(&interrupted),
        |k, _, _, _| {
            windows_run.insert(k);
        },
    )
    .unwrap();
    assert!(
        !windows_run.contains(&0),
        "the finished window is not redone"
    );
    assert_eq!(resumed, fitted);
}

#[test]
fn windows_cover_the_sequence_with_the_overlap() {
    let c = FitConfig::default();
    assert_eq!(c.windows(20), [(0, 10), (8, 18), (16, 20)]);
    assert_eq!(c.windows(10), [(0, 10)]);
    assert_eq!(c.windows(3), [(0, 3)]);
}

#[test]
fn shipped_fitting_config_is_the_default() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/fitting.toml");
    let config: FitConfig = facetalk_core::load_toml(path).unwrap();
    assert_eq!(config, FitConfig::default());
}
