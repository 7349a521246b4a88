//! Fitting on the small backward fixture: a known smooth trajectory, point clouds sampled from
//! its surfaces, fitted back from zero codes.

use std::convert::Infallible;

use burn::prelude::*;
use facetalk_fitting::{FitConfig, FitState, Frame, fit_sequence};
use facetalk_mesh::{Grid, NarrowBand, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel, load};
use facetalk_tensor::TensorFile;

const FRAMES: usize = 20;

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

/// The posed SDF of `code` and its central-difference gradient at `points`.
fn sdf_and_gradient(
    model: &NphmModel,
    id: &IdentityState,
    code: &[f32],
    dev: &Device,
    points: &[[f32; 3]],
) -> Vec<(f32, [f32; 3])> {
    let eps = 1e-3f32;
    let mut probes = Vec::with_capacity(points.len() * 7);
    for p in points {
        probes.push(*p);
        for a in 0..3 {
            for step in [eps, -eps] {
                let mut q = *p;
                q[a] += step;
                probes.push(q);
            }
        }
    }
    posed_sdf(model, id, code, dev, &probes)
        .chunks_exact(7)
        .map(|s| {
            let g = [0, 1, 2].map(|a| (s[1 + 2 * a] - s[2 + 2 * a]) / (2.0 * eps));
            (s[0], g)
        })
        .collect()
}

fn posed_sdf(
    model: &NphmModel,
    id: &IdentityState,
    code: &[f32],
    dev: &Device,
    points: &[[f32; 3]],
) -> Vec<f32> {
    let ex = model
        .expression(
            id,
            Tensor::from_data(TensorData::new(code.to_vec(), [code.len()]), dev),
        )
        .unwrap();
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    let x = Tensor::<2>::from_data(TensorData::new(flat, [points.len(), 3]), dev);
    model
        .posed_sdf(x, id, &ex)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
}

/// About 2000 points on the surface of `code`: marching-cubes vertices on a 41^3 grid, every
/// k-th, moved onto the surface by two Newton steps (marching cubes interpolates linearly
/// along grid edges, |SDF| ~2e-3 at its vertices here; after the steps ~3e-5).
fn surface_points(
    model: &NphmModel,
    id: &IdentityState,
    code: &[f32],
    dev: &Device,
) -> Vec<[f32; 3]> {
    let grid = Grid {
        resolution: 41,
        ..Grid::default()
    };
    let mut sdf =
        |p: &[[f32; 3]]| -> Result<Vec<f32>, Infallible> { Ok(posed_sdf(model, id, code, dev, p)) };
    let (values, _) = evaluate_narrow_band(&grid, &NarrowBand::default(), &mut sdf).unwrap();
    let vertices = marching_cubes(&grid, &values).unwrap().positions;
    let stride = vertices.len().div_ceil(2000).max(1);
    let mut points: Vec<[f32; 3]> = vertices.into_iter().step_by(stride).collect();
    for _ in 0..2 {
        let probes = sdf_and_gradient(model, id, code, dev, &points);
        for (p, (v, g)) in points.iter_mut().zip(probes) {
            let g2 = g.iter().map(|x| x * x).sum::<f32>().max(1e-12);
            for a in 0..3 {
                p[a] -= v * g[a] / g2;
            }
        }
    }
    points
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
    // A smooth trajectory: the fixture code scaled by a slow oscillation. Random-weight
    // networks are rough in the code: fitted from zero, codes of norm above ~0.5 (0.6-1.0 x the
    // fixture code) land in other minima (measured: SDF 4x the true codes', codes off by more
    // than their norm), so the trajectory stays at 0.1-0.3 x (norm 0.13-0.40).
    let truth: Vec<Vec<f32>> = (0..FRAMES)
        .map(|f| {
            let s = 0.2 + 0.1 * (std::f32::consts::TAU * f as f32 / FRAMES as f32).sin();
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
        iterations: 100,
        learning_rate: 5e-2,
        late_learning_rate: 5e-3,
        late_after: 60,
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

/// Mean distance from `points` to the zero level set of `code`, to first order:
/// |SDF| / |gradient SDF| (exact for a distance field, and the Newton step's length).
fn distance_to_surface(s: &Setup, code: &[f32], points: &[[f32; 3]]) -> f64 {
    sdf_and_gradient(&s.plain, &s.plain_identity, code, &s.plain_device, points)
        .into_iter()
        .map(|(v, g)| (v.abs() / g.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6)) as f64)
        .sum::<f64>()
        / points.len() as f64
}

/// Symmetric point-to-surface distance to the true surfaces, averaged over frames: points of
/// the true surface to the surface of `codes`, and points of that surface to the true one.
fn mean_surface_distance(s: &Setup, codes: &[Vec<f32>]) -> f64 {
    codes
        .iter()
        .zip(s.frames.iter().zip(&s.truth))
        .map(|(code, (frame, truth))| {
            let own = surface_points(&s.plain, &s.plain_identity, code, &s.plain_device);
            0.5 * (distance_to_surface(s, code, &frame.points)
                + distance_to_surface(s, truth, &own))
        })
        .sum::<f64>()
        / codes.len() as f64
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
    // The fit without the temporal loss runs alongside (small batches leave a core idle).
    // Keep the checkpoint as it was when the last window began: an interruption there.
    let (fitted, without) = std::thread::scope(|scope| {
        let without = scope.spawn(|| {
            fit_sequence(
                &s.model,
                &s.identity,
                &s.frames,
                None,
                &short_schedule(0.0),
                &s.device,
                None,
                |_, _, _, _| {},
            )
            .unwrap()
        });
        let fitted = fit_sequence(
            &s.model,
            &s.identity,
            &s.frames,
            None,
            &config,
            &s.device,
            Some(&checkpoint),
            |k, _, it, _| {
                if k == 2 && it == 1 {
                    std::fs::copy(&checkpoint, &interrupted).unwrap();
                }
            },
        )
        .unwrap();
        (fitted, without.join().unwrap())
    });
    let after = mean_abs_sdf(&s, &fitted);
    let truth_sdf = mean_abs_sdf(&s, &s.truth);
    eprintln!(
        "mean |SDF| at the points: zero codes {initial:.4e}, fitted {after:.4e}, true codes {truth_sdf:.4e}"
    );
    // 100 iterations per window (the paper's 500 are beyond a unit test's budget): 4.8 %
    // (docs/fitting.md).
    assert!(after <= 0.1 * initial, "{after} vs {initial}");
    // The fitted surfaces against the true ones: measured 0.0002 against 0.0044 for the
    // zero-code surface (the head spans ~1 unit; the sampling grid's voxel is 0.03).
    let (d_zero, d_fit) = (
        mean_surface_distance(&s, &zeros),
        mean_surface_distance(&s, &fitted),
    );
    eprintln!(
        "symmetric surface distance to the true surfaces: zero codes {d_zero:.4}, fitted {d_fit:.4}"
    );
    assert!(
        d_fit <= 0.001 && d_fit <= 0.25 * d_zero,
        "{d_fit} vs {d_zero}"
    );

    let (with_mae, without_mae) = (temporal_mae(&fitted), temporal_mae(&without));
    eprintln!(
        "temporal MAE of adjacent codes: with temporal loss {with_mae:.4e}, without {without_mae:.4e}, truth {:.4e}",
        temporal_mae(&s.truth)
    );
    assert!(with_mae < without_mae);

    // Interrupted after two windows: the rerun continues from the checkpoint and ends equal.
    let state: FitState =
        serde_json::from_str(&std::fs::read_to_string(&interrupted).unwrap()).unwrap();
    assert_eq!(state.windows_done, 2);
    let mut windows_run = std::collections::BTreeSet::new();
    let resumed = fit_sequence(
        &s.model,
        &s.identity,
        &s.frames,
        None,
        &config,
        &s.device,
        Some(&interrupted),
        |k, _, _, _| {
            windows_run.insert(k);
        },
    )
    .unwrap();
    assert_eq!(
        windows_run.into_iter().collect::<Vec<_>>(),
        [2],
        "finished windows are not redone"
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
    let config: FitConfig = facetalk_tensor::load_toml(path).unwrap();
    assert_eq!(config, FitConfig::default());
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/fitting-paper.toml"
    );
    let paper: FitConfig = facetalk_tensor::load_toml(path).unwrap();
    assert_eq!(paper, FitConfig::paper());
}

#[test]
fn config_validation_names_the_bad_value() {
    assert_eq!(FitConfig::default().validate(), Ok(()));
    assert_eq!(FitConfig::paper().validate(), Ok(()));
    let bad = [
        (
            FitConfig {
                iterations: 0,
                ..FitConfig::default()
            },
            "iterations",
        ),
        (
            FitConfig {
                overlap: 10,
                ..FitConfig::default()
            },
            "overlap",
        ),
        (
            FitConfig {
                lambda_reg: f64::NAN,
                ..FitConfig::default()
            },
            "lambda_reg",
        ),
        (
            FitConfig {
                learning_rate: -1e-3,
                ..FitConfig::default()
            },
            "learning_rate",
        ),
    ];
    for (config, name) in bad {
        let err = config.validate().unwrap_err();
        assert!(err.contains(name), "{err}");
    }
}
