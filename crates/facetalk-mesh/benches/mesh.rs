//! Per-frame meshing cost: dense vs coarse-to-fine queries and time, where the time goes.
//!
//!   cargo bench -p facetalk-mesh --bench mesh
//!
//! An analytic head-like SDF (ellipsoid head, neck cylinder, nose) at 128^3 and 256^3, dense and
//! coarse-to-fine; a sequence of it at 256^3 with a moving jaw and brows under the facial
//! smoothing, coarse to fine vs tracked from the previous frame; one tracked 256^3 frame of that
//! head-like surface with the full-size backward model evaluated at its queries (what a frame
//! of a trained model costs: its surface, not a random field's, decides which points are
//! queried); then the full-size backward head model (random weights, real anchors) at 128^3, two
//! frames (the second tracked, reusing the identity-only SDF); correspondence tracking of the
//! moving head-like surface on a 40,000-vertex template, with the full-size backward model
//! evaluated wherever the tracker queries (its deformation with the Jacobian, its SDF with the
//! gradient, where the tracker asks for them), on one and two threads. `--analytic-only` stops
//! before the random model's frames.

use std::convert::Infallible;
use std::sync::Mutex;
use std::time::Instant;

use burn::prelude::*;
use facetalk_mesh::{
    BackwardFrame, CorrespondenceConfig, CorrespondenceTracker, FacialSmoothing, Grid,
    HeadMeshConfig, HeadMesher, NarrowBand, crossing_cells, evaluate_dense, evaluate_narrow_band,
    evaluate_tracked, marching_cubes, simplify,
};
use facetalk_nphm::host::HostPosedSdf;
use facetalk_nphm::loader::random;
use facetalk_nphm::{Architecture, HeadModel, IdentityState, NphmModel};
use facetalk_tensor::{SeededRng, TensorFile};

fn head_like(p: &[[f32; 3]]) -> Result<Vec<f32>, Infallible> {
    Ok(p.iter()
        .map(|q| {
            let e = ((q[0] / 0.3).powi(2)
                + ((q[1] - 0.1) / 0.4).powi(2)
                + ((q[2] + 0.1) / 0.35).powi(2))
            .sqrt();
            let head = (e - 1.0) * 0.3;
            let neck = ((q[0] * q[0] + (q[2] + 0.2).powi(2)).sqrt() - 0.15)
                .max(-(q[1] + 0.2))
                .max(q[1] - 0.5);
            let nose =
                ((q[0] * q[0] + (q[1] - 0.05).powi(2) + (q[2] - 0.25).powi(2)).sqrt()) - 0.06;
            head.min(neck).min(nose)
        })
        .collect())
}

/// Default smoothing of the NPHM mean anchors (docs/meshing.md).
const SMOOTHING: FacialSmoothing = FacialSmoothing {
    center: [0.0, -0.063, 0.163],
    sigma: [0.31, 0.46, 0.18],
};

/// The analytic head's vertical deformation in frame `t`: the jaw opens and closes (period 12
/// frames, up to 0.03 = 7.5 mm, ~3 cells per frame at 256^3) and the brows rise (period 8).
fn head_offset(t: usize, q: &[f32; 3]) -> f32 {
    let phase = |period: f32| (std::f32::consts::TAU * t as f32 / period).sin();
    let (jaw, brow) = (0.03 * phase(12.0), 0.01 * phase(8.0));
    let bump = |c: [f32; 3], s: f32| {
        (-((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)) / (2.0 * s * s))
            .exp()
    };
    jaw * bump([0.0, -0.12, 0.22], 0.07) + brow * bump([0.0, 0.15, 0.2], 0.06)
}

/// Frame `t` of the analytic head through the smoothing weight like a backward model:
/// F(x + w(x) d_t(x)).
fn moving_head(grid: &Grid, t: usize, p: &[[f32; 3]]) -> Result<Vec<f32>, Infallible> {
    let w = SMOOTHING.weights(grid, p);
    let moved: Vec<[f32; 3]> = p
        .iter()
        .zip(&w)
        .map(|(q, &w)| [q[0], q[1] + w * head_offset(t, q), q[2]])
        .collect();
    head_like(&moved)
}

/// Coarse to fine vs tracking over a sequence of the moving head.
fn sequence(grid: &Grid, frames: usize) {
    let mut seeds = Vec::new();
    let (mut band_total, mut tracked_total) = (0usize, 0usize);
    let (mut t_band, mut t_tracked) = (0.0, 0.0);
    let thresholds = [1e-5f32, 1e-3, 1e-2, 5e-2];
    let mut reusable = [0usize; 4];
    for t in 0..frames {
        let mut sdf = |p: &[[f32; 3]]| moving_head(grid, t, p);
        let clock = Instant::now();
        let (values, band) = evaluate_narrow_band(grid, &NarrowBand::default(), &mut sdf).unwrap();
        t_band += clock.elapsed().as_secs_f64();
        let want = marching_cubes(grid, &values).unwrap();
        if t == 0 {
            seeds = crossing_cells(grid, &values);
            continue;
        }
        // Which of the tracked queries would read the cached identity SDF at each threshold.
        let mut counting = |p: &[[f32; 3]]| {
            for w in SMOOTHING.weights(grid, p) {
                for (c, &thr) in reusable.iter_mut().zip(&thresholds) {
                    *c += usize::from(w < thr);
                }
            }
            moving_head(grid, t, p)
        };
        let clock = Instant::now();
        let tracked = evaluate_tracked(grid, &seeds, &mut counting)
            .unwrap()
            .expect("tracked");
        t_tracked += clock.elapsed().as_secs_f64();
        assert_eq!(
            marching_cubes(grid, &tracked.values).unwrap(),
            want,
            "frame {t}"
        );
        band_total += band.evaluated;
        tracked_total += tracked.stats.evaluated;
        seeds = tracked.crossing;
    }
    let n = (frames - 1) as f64;
    let dense = grid.len() as f64;
    let (band, tracked) = (band_total as f64 / n, tracked_total as f64 / n);
    println!(
        "moving head {}^3, frames 1-{}: coarse to fine {band:.0} queries per frame ({:.1}x fewer than dense) \
         {:.2} s; tracked {tracked:.0} ({:.1}x) {:.2} s",
        grid.resolution,
        frames - 1,
        dense / band,
        t_band / frames as f64,
        dense / tracked,
        t_tracked / n
    );
    for (thr, c) in thresholds.iter().zip(reusable) {
        let left = tracked - c as f64 / n;
        println!(
            "  identity SDF reused below weight {thr:e}: {left:.0} full queries per tracked frame ({:.1}x)",
            dense / left
        );
    }
}

/// Grid points that are corners of a cell with corners of both signs.
fn surface_corners(grid: &Grid, values: &[f32]) -> usize {
    let r = grid.resolution;
    let mut corner = vec![false; values.len()];
    for i in 0..r - 1 {
        for j in 0..r - 1 {
            for k in 0..r - 1 {
                let idx: Vec<usize> = (0..8)
                    .map(|n| grid.index(i + (n & 1), j + (n >> 1 & 1), k + (n >> 2 & 1)))
                    .collect();
                let inside = idx.iter().filter(|&&x| values[x] < 0.0).count();
                if inside > 0 && inside < 8 {
                    for x in idx {
                        corner[x] = true;
                    }
                }
            }
        }
    }
    corner.into_iter().filter(|&c| c).count()
}

fn main() {
    facetalk_bench_support::bench_allocator();
    for resolution in [128, 256] {
        let grid = Grid {
            resolution,
            ..Grid::default()
        };
        let t = Instant::now();
        let dense = evaluate_dense(&grid, &mut |p| head_like(p)).unwrap();
        let t_dense = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (band, stats) =
            evaluate_narrow_band(&grid, &NarrowBand::default(), &mut |p| head_like(p)).unwrap();
        let t_band = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mesh = marching_cubes(&grid, &band).unwrap();
        let t_mc = t.elapsed().as_secs_f64();
        assert_eq!(mesh, marching_cubes(&grid, &dense).unwrap());
        let dir = std::env::temp_dir().join("facetalk-mesh-bench.obj");
        let t = Instant::now();
        mesh.write_obj(&dir).unwrap();
        let t_io = t.elapsed().as_secs_f64();
        let _ = std::fs::remove_file(&dir);
        println!(
            "analytic head {resolution}^3: dense {} queries {t_dense:.2} s; coarse-to-fine {} queries ({:.1}x fewer) {t_band:.2} s; \
             marching cubes {t_mc:.2} s; OBJ {t_io:.2} s; {} triangles",
            stats.grid_points,
            stats.evaluated,
            stats.grid_points as f64 / stats.evaluated as f64,
            mesh.faces.len()
        );
        // No exact method can query fewer points than the corners of the cells the surface
        // crosses (marching cubes reads all of them).
        let floor = surface_corners(&grid, &dense);
        let (_, tight) = evaluate_narrow_band(
            &grid,
            &NarrowBand {
                safety: 1.0,
                ..NarrowBand::default()
            },
            &mut |p| head_like(p),
        )
        .unwrap();
        println!(
            "  lower bound: {floor} corners of surface cells ({:.1}x fewer than dense); \
             safety 1 (exact for true SDFs): {} queries ({:.1}x fewer)",
            stats.grid_points as f64 / floor as f64,
            tight.evaluated,
            stats.grid_points as f64 / tight.evaluated as f64
        );
        // A forward model moves the canonical mesh's vertices: one deformation query each.
        println!(
            "  forward model per frame: {} vertex queries ({:.1}x fewer than dense)",
            mesh.positions.len(),
            stats.grid_points as f64 / mesh.positions.len() as f64
        );
    }
    sequence(&Grid::default(), 13);
    let dev = Device::flex();
    let (model, id) = full_size_backward(&dev);
    tracked_frame_of_a_head(&Grid::default(), &model, &id);
    corresponded_frames_of_a_head(&Grid::default(), &model, &id);
    if std::env::args().any(|a| a == "--analytic-only") {
        return;
    }

    let mut rng = SeededRng::new(3);
    let info = model.info().clone();
    let config = HeadMeshConfig {
        grid: Grid {
            resolution: 128,
            ..Grid::default()
        },
        ..HeadMeshConfig::default()
    };
    let mut mesher = HeadMesher::new(&model, id, config, &dev).unwrap();
    for frame in 0..2 {
        let code = Tensor::from_data(
            TensorData::new(
                rng.normal_vec(info.expression_dim, 0.1),
                [info.expression_dim],
            ),
            &dev,
        );
        let t = Instant::now();
        let (mesh, stats) = mesher.frame(code).unwrap();
        println!(
            "backward NPHM (full size, random weights) 128^3 frame {frame}: {:.1} s, {} deformed + {} identity-only queries \
             ({:.1}x fewer than the {} dense), {} triangles",
            t.elapsed().as_secs_f64(),
            stats.deformed_queries,
            stats.identity_queries,
            stats.grid_points as f64 / (stats.deformed_queries + stats.identity_queries) as f64,
            stats.grid_points,
            mesh.faces.len()
        );
    }
}

/// Frame 1 of the moving analytic head tracked from frame 0 at the grid's resolution, with the
/// full-size backward model's smoothed posed SDF (deformation scaled by the facial smoothing,
/// then the identity network; meshing's computation) evaluated at every tracked query whose
/// smoothing weight keeps the deformation (the rest read the cached identity SDF). The time of
/// one tracked frame of a head: the model's queries, the tracking and marching cubes.
fn tracked_frame_of_a_head(grid: &Grid, model: &NphmModel, id: &IdentityState) {
    let host = model
        .host_posed_sdf(id)
        .unwrap()
        .expect("the backward model has a host path on the CPU");
    let info = model.info().clone();
    let code = SeededRng::new(4).normal_vec(info.expression_dim, 0.1);
    let (values, _) = evaluate_narrow_band(grid, &NarrowBand::default(), &mut |p| {
        moving_head(grid, 0, p)
    })
    .unwrap();
    let seeds = crossing_cells(grid, &values);
    let (mut queries, mut model_seconds) = (0usize, 0.0f64);
    let clock = Instant::now();
    let mut sdf = |p: &[[f32; 3]]| {
        let weights = SMOOTHING.weights(grid, p);
        let (points, w): (Vec<[f32; 3]>, Vec<f32>) = p
            .iter()
            .zip(&weights)
            .filter(|&(_, &w)| w >= HeadMeshConfig::default().reuse_below)
            .map(|(q, &w)| (*q, w))
            .unzip();
        let model_clock = Instant::now();
        let flat: Vec<f32> = points.iter().flatten().copied().collect();
        let mut q = host.deform(&flat, &vec![0; points.len()], &code);
        let width = 3 + info.n_hyper;
        for ((row, x), &w) in q.chunks_exact_mut(width).zip(&points).zip(&w) {
            row.iter_mut().for_each(|v| *v *= w);
            row[..3].iter_mut().zip(x).for_each(|(v, c)| *v += c);
        }
        std::hint::black_box(host.canonical_sdf(&q));
        model_seconds += model_clock.elapsed().as_secs_f64();
        queries += points.len();
        moving_head(grid, 1, p)
    };
    let tracked = evaluate_tracked(grid, &seeds, &mut sdf)
        .unwrap()
        .expect("tracked");
    let total = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let mesh = marching_cubes(grid, &tracked.values).unwrap();
    let t_mc = clock.elapsed().as_secs_f64();
    println!(
        "tracked {}^3 frame of a head, full-size backward model at its {queries} deformed queries \
         ({} tracked in all): {:.2} s ({model_seconds:.2} s the model, {:.2} s tracking, {t_mc:.2} s \
         marching cubes; {} triangles)",
        grid.resolution,
        tracked.stats.evaluated,
        total + t_mc,
        total - model_seconds,
        mesh.faces.len()
    );
}

/// Frame `t` of the moving analytic head as correspondence tracking queries it (its
/// convergence), with the full-size model evaluated at the same points the same way (its cost).
struct CostedHead<'a> {
    t: usize,
    model: &'a HostPosedSdf,
    code: &'a [f32],
    /// Seconds in the model's calls, and in the analytic stand-in (not a cost of tracking a
    /// real model: there the model's outputs are the answers).
    model_seconds: &'a Mutex<f64>,
    stand_in_seconds: &'a Mutex<f64>,
}

fn add_seconds(into: &Mutex<f64>, since: Instant) {
    *into.lock().unwrap() += since.elapsed().as_secs_f64();
}

impl BackwardFrame for CostedHead<'_> {
    fn n_hyper(&self) -> usize {
        0
    }

    fn deform(&self, points: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        let clock = Instant::now();
        if jacobian {
            std::hint::black_box(self.model.deform_with_jacobian(points, self.code));
        } else {
            std::hint::black_box(
                self.model
                    .deform(points, &vec![0; points.len() / 3], self.code),
            );
        }
        add_seconds(self.model_seconds, clock);
        let clock = Instant::now();
        let (mut out, mut jac) = (Vec::new(), Vec::new());
        for p in points.chunks_exact(3) {
            let p = [p[0], p[1], p[2]];
            out.extend([0.0, head_offset(self.t, &p), 0.0]);
            if jacobian {
                let e = 1e-3;
                let d = [0, 1, 2].map(|a| {
                    let (mut hi, mut lo) = (p, p);
                    hi[a] += e;
                    lo[a] -= e;
                    (head_offset(self.t, &hi) - head_offset(self.t, &lo)) / (2.0 * e)
                });
                jac.extend([[0.0; 3], d, [0.0; 3]].into_iter().flatten());
            }
        }
        add_seconds(self.stand_in_seconds, clock);
        (out, jacobian.then_some(jac))
    }

    fn canonical_sdf(&self, queries: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        // The model's queries carry its hyper coordinates (zero here).
        let d = 3 + self.model.n_hyper();
        let padded: Vec<f32> = queries
            .chunks_exact(3)
            .flat_map(|q| q.iter().copied().chain(std::iter::repeat_n(0.0, d - 3)))
            .collect();
        let clock = Instant::now();
        if gradient {
            std::hint::black_box(self.model.canonical_sdf_with_gradient(&padded));
        } else {
            std::hint::black_box(self.model.canonical_sdf(&padded));
        }
        add_seconds(self.model_seconds, clock);
        let clock = Instant::now();
        let points: Vec<[f32; 3]> = queries
            .chunks_exact(3)
            .map(|q| [q[0], q[1], q[2]])
            .collect();
        let sdf = head_like(&points).unwrap();
        let grad = gradient.then(|| {
            let e = 1e-3;
            points
                .iter()
                .flat_map(|p| {
                    [0, 1, 2].map(|a| {
                        let (mut hi, mut lo) = (*p, *p);
                        hi[a] += e;
                        lo[a] -= e;
                        let f = head_like(&[hi, lo]).unwrap();
                        (f[0] - f[1]) / (2.0 * e)
                    })
                })
                .collect()
        });
        add_seconds(self.stand_in_seconds, clock);
        (sdf, grad)
    }
}

/// Correspondence tracking of the moving analytic head on a template of the default vertex
/// budget: 13 frames (one jaw period) from the template, with the full-size model evaluated at
/// every query, on one and two threads.
fn corresponded_frames_of_a_head(grid: &Grid, model: &NphmModel, id: &IdentityState) {
    let host = model
        .host_posed_sdf(id)
        .unwrap()
        .expect("the backward model has a host path on the CPU");
    let code = SeededRng::new(4).normal_vec(model.info().expression_dim, 0.1);
    let (values, _) =
        evaluate_narrow_band(grid, &NarrowBand::default(), &mut |p| head_like(p)).unwrap();
    let canonical = marching_cubes(grid, &values).unwrap();
    let config = CorrespondenceConfig::default();
    let (template, _) = simplify(&canonical, config.vertices);
    let weights = SMOOTHING.weights_with_gradient(grid, &template.positions);
    let h = grid.spacing()[0];
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut tracker = CorrespondenceTracker::new(
                template.clone(),
                weights.clone(),
                HeadMeshConfig::default().reuse_below,
                0,
                config,
                h,
            );
            let (mut seconds, mut queries, mut jacobians, mut worst) = (0.0, 0, 0, 0.0f32);
            let (mut failed, mut flipped) = (0, 0);
            let (mut model_seconds, mut stand_in_seconds) = (0.0, 0.0);
            for t in 0..=12 {
                let (in_model, in_stand_in) = (Mutex::new(0.0), Mutex::new(0.0));
                let clock = Instant::now();
                let (_, stats) = tracker.track(&CostedHead {
                    t,
                    model: &host,
                    code: &code,
                    model_seconds: &in_model,
                    stand_in_seconds: &in_stand_in,
                });
                let in_stand_in = in_stand_in.into_inner().unwrap();
                let in_model = in_model.into_inner().unwrap();
                let elapsed = clock.elapsed().as_secs_f64() - in_stand_in;
                if t == 0 {
                    println!(
                        "correspondence, {threads} thread(s): template {} vertices ({} moving, from {}); \
                         first frame {elapsed:.2} s, {} queries ({} with derivatives)",
                        stats.vertices,
                        stats.active,
                        canonical.positions.len(),
                        stats.deformations,
                        stats.jacobians
                    );
                    continue;
                }
                seconds += elapsed;
                model_seconds += in_model;
                stand_in_seconds += in_stand_in;
                queries += stats.deformations;
                jacobians += stats.jacobians;
                worst = worst.max(stats.max_abs_sdf);
                failed += stats.failed;
                flipped += stats.flipped_faces;
            }
            println!(
                "  tracked frames: {:.2} s a frame ({:.2} s the model; the analytic stand-in's \
                 {:.2} s not counted), {} queries ({} with derivatives) a frame; max |SDF| {:.3} \
                 cells, {failed} failed vertices, {flipped} flipped faces in 12 frames",
                seconds / 12.0,
                model_seconds / 12.0,
                stand_in_seconds / 12.0,
                queries / 12,
                jacobians / 12,
                worst / h
            );
        });
    }
}

/// The full-size backward model with random weights and the NPHM mean anchors, and an identity.
fn full_size_backward(dev: &Device) -> (NphmModel, IdentityState) {
    let mut model = random(&Architecture::dphm_backward(), 1, dev);
    let anchors = TensorFile::open(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/nphm/forward_small.safetensors"
    ))
    .unwrap()
    .tensors["mean_anchors"]
        .data
        .clone();
    if let NphmModel::Backward(b) = &mut model {
        b.anchor_mlp.mean_anchors = anchors;
    }
    let mut rng = SeededRng::new(2);
    let info = model.info().clone();
    let id = model
        .identity(Tensor::from_data(
            TensorData::new(rng.normal_vec(info.identity_dim, 0.02), [info.identity_dim]),
            dev,
        ))
        .unwrap();
    (model, id)
}
