//! Head meshing on the NPHM fixtures: identity-SDF reuse, constant topology, smoothing defaults.

use burn::prelude::*;
use facetalk_mesh::head::smoothing_from_anchors;
use facetalk_mesh::{CorrespondenceConfig, Grid, HeadMeshConfig, HeadMesher, Tracking};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel, load};
use facetalk_tensor::{HostTensor, TensorFile, write_safetensors};
use facetalk_test_support::max_point_diff;

fn fixture(name: &str) -> (NphmModel, TensorFile) {
    let path = format!(
        "{}/../../tests/fixtures/nphm/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    (
        load(&path, &Device::flex()).unwrap(),
        TensorFile::open(&path).unwrap(),
    )
}

/// The backward fixture model, its identity and its expression code.
fn backward(dev: &Device) -> (NphmModel, IdentityState, Tensor<1>) {
    let (model, io) = fixture("backward_small.safetensors");
    let id = model
        .identity(io.tensors["in.z_geo"].to_tensor(dev).unwrap())
        .unwrap();
    let code = io.tensors["in.z_exp"].to_tensor::<1>(dev).unwrap();
    (model, id, code)
}

fn config(reuse_below: f32) -> HeadMeshConfig {
    HeadMeshConfig {
        grid: Grid {
            resolution: 49,
            ..Grid::default()
        },
        reuse_below,
        track: Tracking::Isosurface,
        ..HeadMeshConfig::default()
    }
}

#[test]
fn reusing_the_identity_sdf_changes_vertices_by_less_than_1e4_at_the_default_threshold() {
    let dev = Device::flex();
    let (model, id, code) = backward(&dev);
    let mut exact = HeadMesher::new(&model, id.clone(), config(0.0), &dev).unwrap();
    let mut reuse = HeadMesher::new(
        &model,
        id.clone(),
        config(HeadMeshConfig::default().reuse_below),
        &dev,
    )
    .unwrap();
    let (a, sa) = exact.frame(code.clone()).unwrap();
    let (b, sb) = reuse.frame(code.clone()).unwrap();
    assert_eq!(sa.identity_queries, 0);
    assert!(sb.identity_queries > 0 && sb.deformed_queries < sa.deformed_queries);
    assert_eq!(a.faces, b.faces, "same triangles");
    let max = max_point_diff(&a.positions, &b.positions);
    eprintln!("reuse: max vertex difference {max:.2e}; frame 1 {sb:?}");
    assert!(max <= 1e-4, "{max}");
    // The second frame reads the cached identity SDF instead of querying it again.
    let (_, second) = reuse.frame(code * 0.5).unwrap();
    eprintln!("frame 2 {second:?}");
    assert!(
        second.identity_queries < sb.identity_queries / 4,
        "{second:?}"
    );
}

#[test]
fn tracked_frames_equal_coarse_to_fine_frames_on_the_backward_fixture() {
    let dev = Device::flex();
    let (model, id, code) = backward(&dev);
    let with_keyframes = |keyframe_every| HeadMeshConfig {
        keyframe_every,
        ..config(1e-5)
    };
    let mut every_frame = HeadMesher::new(&model, id.clone(), with_keyframes(1), &dev).unwrap();
    let mut tracking = HeadMesher::new(&model, id.clone(), with_keyframes(3), &dev).unwrap();
    let mut tracked_frames = 0;
    // Codes change by 3 % of the fixture code per frame, smoothly as in an animation.
    for (t, scale) in [1.0f32, 0.97, 0.94, 0.91, 0.88].into_iter().enumerate() {
        let (want, full) = every_frame.frame(code.clone() * scale).unwrap();
        let (got, stats) = tracking.frame(code.clone() * scale).unwrap();
        eprintln!("frame {t}: coarse to fine {full:?}, tracking {stats:?}");
        assert!(!full.tracked);
        assert_eq!(stats.tracked, t % 3 != 0, "keyframes at frames 0 and 3");
        // Same triangles; positions up to the last bits of batch-size dependent matmuls, which
        // an edge the surface crosses at a shallow angle amplifies (7.8e-7 with libm's
        // Softplus, 1.6e-6 with the vectorised one, on one vertex of frame 1).
        assert!(got.faces == want.faces, "frame {t}: same triangles");
        let max = max_point_diff(&got.positions, &want.positions);
        assert!(max <= 2e-6, "frame {t}: vertices differ by {max:.1e}");
        if stats.tracked {
            tracked_frames += 1;
            assert!(stats.deformed_queries < full.deformed_queries);
        }
    }
    assert_eq!(tracked_frames, 3);
}

/// Distance from each of `points` to the nearest of `cloud` (brute force).
fn nearest_distances(points: &[[f32; 3]], cloud: &[[f32; 3]]) -> Vec<f32> {
    points
        .iter()
        .map(|p| {
            cloud
                .iter()
                .map(|q| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>())
                .fold(f32::INFINITY, f32::min)
                .sqrt()
        })
        .collect()
}

#[test]
fn correspondence_tracking_keeps_one_topology_on_each_frames_isosurface() {
    let dev = Device::flex();
    let (model, id, code) = backward(&dev);
    let tracked_config = HeadMeshConfig {
        track: Tracking::Correspondence,
        correspondence: CorrespondenceConfig {
            vertices: 2000,
            ..Default::default()
        },
        keyframe_every: 3,
        ..config(1e-5)
    };
    let mut tracked = HeadMesher::new(&model, id.clone(), tracked_config, &dev).unwrap();
    let mut isosurface = HeadMesher::new(&model, id, config(1e-5), &dev).unwrap();
    assert!(tracked.constant_topology() && !isosurface.constant_topology());
    let h = tracked_config.grid.spacing()[0];
    let mut faces = None;
    for (t, scale) in [1.0f32, 0.97, 0.94, 0.91].into_iter().enumerate() {
        let (mesh, stats) = tracked.frame(code.clone() * scale).unwrap();
        let (truth, _) = isosurface.frame(code.clone() * scale).unwrap();
        let c = stats.correspondence.expect("tracked by correspondence");
        eprintln!("frame {t}: {c:?}");
        assert_eq!(
            stats.tracked,
            t != 0,
            "only the first frame from the template"
        );
        assert_eq!(&mesh.faces, faces.get_or_insert_with(|| mesh.faces.clone()));
        // The random fixture's surface has many borders where the box cuts it, which the
        // simplification keeps: it stops short of the budget.
        assert!(c.vertices <= 3000 && c.active > c.vertices / 2, "{c:?}");
        // Random weights fold space here and there: a few vertices fail or turn a face over
        // (25 of 2,111 in frame 0, 24 of them by turning a face against the template's) and
        // move with their neighbours; in the first frame a few faces around them still turn
        // over (7), in the next ones their corners keep the frame before's place (4 held)
        // and none does.
        assert!(c.failed <= c.active / 50, "{c:?}");
        assert!(c.max_abs_sdf <= 0.5 * h || c.failed > 0, "{c:?}");
        assert!(c.mean_abs_sdf <= 0.02 * h, "{c:?}");
        assert!(c.flipped_faces <= mesh.faces.len() / 100, "{c:?}");
        assert!(t == 0 || c.flipped_faces == 0, "{c:?}");
        // Vertices near this frame's marching-cubes surface. Vertices where the box cuts the
        // random surface may leave the box, where marching cubes has none: only those inside
        // by a cell count. The random field also has folds and bubbles under a cell that
        // marching cubes at 49^3 does not see (60 of 1,443 vertices are 1-1.9 cells from its
        // vertices, with |SDF| < 0.02 cells).
        let grid = tracked_config.grid;
        let inside: Vec<[f32; 3]> = mesh
            .positions
            .iter()
            .copied()
            .filter(|p| (0..3).all(|a| p[a] > grid.min[a] + h && p[a] < grid.max[a] - h))
            .collect();
        let distances = nearest_distances(&inside, &truth.positions);
        let far = distances.iter().filter(|&&d| d > h).count();
        let farthest = distances.iter().fold(0.0f32, |a, &b| a.max(b));
        assert!(
            far * 20 <= inside.len(),
            "{far} of {} over a cell away",
            inside.len()
        );
        assert!(farthest <= 2.5 * h, "a vertex {} cells away", farthest / h);
    }
}

#[test]
fn a_correspondence_run_resumed_at_a_keyframe_meshes_what_the_uninterrupted_run_did() {
    let dev = Device::flex();
    let (model, id, code) = backward(&dev);
    let config = HeadMeshConfig {
        track: Tracking::Correspondence,
        correspondence: CorrespondenceConfig {
            vertices: 2000,
            ..Default::default()
        },
        keyframe_every: 2,
        ..config(1e-5)
    };
    let scales = [1.0f32, 0.95, 0.9, 0.85];
    let mut whole = HeadMesher::new(&model, id.clone(), config, &dev).unwrap();
    assert!(whole.carries_state() && whole.tracking_state().is_none());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("keyframe_000002.safetensors");
    let mut meshes = Vec::new();
    for (f, scale) in scales.into_iter().enumerate() {
        if f == 2 {
            let state = whole.tracking_state().expect("tracked frames before");
            let named: Vec<(&str, &HostTensor)> = state.iter().map(|(k, t)| (*k, t)).collect();
            write_safetensors(&path, &named, Default::default()).unwrap();
        }
        meshes.push(whole.frame(code.clone() * scale).unwrap().0);
    }
    let mut resumed = HeadMesher::new(&model, id, config, &dev).unwrap();
    resumed
        .seek_restored(2, &TensorFile::open(&path).unwrap())
        .unwrap();
    for (f, scale) in scales.into_iter().enumerate().skip(2) {
        let (mesh, stats) = resumed.frame(code.clone() * scale).unwrap();
        assert!(stats.tracked);
        assert_eq!(mesh, meshes[f], "frame {f}");
    }
}

#[test]
fn forward_models_keep_one_topology_across_frames() {
    let dev = Device::flex();
    let (model, io) = fixture("forward_small.safetensors");
    let id = model
        .identity(io.tensors["in.z_id"].to_tensor(&dev).unwrap())
        .unwrap();
    let mut mesher = HeadMesher::new(&model, id, config(1e-4), &dev).unwrap();
    let code = io.tensors["in.z_ex"].to_tensor::<1>(&dev).unwrap();
    let (a, first) = mesher.frame(code.clone()).unwrap();
    let (b, second) = mesher.frame(code * -1.0).unwrap();
    assert_eq!(a.faces, b.faces);
    assert_ne!(a.positions, b.positions);
    assert!(
        first.identity_queries > 0 && second.identity_queries == 0,
        "canonical mesh once"
    );
    assert_eq!(
        second.deformed_queries,
        b.positions.len(),
        "one deformation query per vertex"
    );
}

#[test]
fn default_smoothing_keeps_the_face_and_not_the_back_of_the_head() {
    let (_, io) = fixture("forward_small.safetensors");
    let anchors: Vec<[f32; 3]> = io.tensors["mean_anchors"]
        .data
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let s = smoothing_from_anchors(&anchors);
    let grid = Grid::default();
    let w = s.weights(&grid, &anchors);
    let frontal: Vec<f32> = anchors
        .iter()
        .zip(&w)
        .filter(|(a, _)| a[2] > 0.1)
        .map(|(_, &w)| w)
        .collect();
    let min_front = frontal.iter().copied().fold(1.0f32, f32::min);
    let back = s.weights(&grid, &[[0.0, 0.1, -0.6], [0.0, -0.45, -0.3]]);
    eprintln!("smoothing {s:?}: frontal anchors >= {min_front:.2}, back of head / neck {back:?}");
    assert!(min_front > 0.5, "{min_front}");
    assert!(back.iter().all(|&v| v < 0.05), "{back:?}");
}

#[test]
fn without_facial_smoothing_the_deformation_has_full_weight_everywhere() {
    let dev = Device::flex();
    let (model, id, code) = backward(&dev);
    let smoothed = HeadMesher::new(&model, id.clone(), config(1e-5), &dev).unwrap();
    assert!(
        smoothed.smoothing().is_some(),
        "the backward model wants smoothing"
    );
    let off = HeadMeshConfig {
        facial_smoothing: false,
        ..config(1e-5)
    };
    let mut plain = HeadMesher::new(&model, id.clone(), off, &dev).unwrap();
    assert!(plain.smoothing().is_none());
    // Every vertex moves with the model's deformation: the mesh differs from the smoothed one
    // where the smoothing weight is below 1.
    let mut smoothed = HeadMesher::new(&model, id, config(1e-5), &dev).unwrap();
    let (a, _) = plain.frame(code.clone()).unwrap();
    let (b, _) = smoothed.frame(code).unwrap();
    assert_ne!(a.positions, b.positions);
    // The default is left out of the settings' serialisation (earlier runs' fingerprints).
    let json = serde_json::to_string(&config(1e-5)).unwrap();
    assert!(!json.contains("facial_smoothing"), "{json}");
    assert!(
        serde_json::to_string(&off)
            .unwrap()
            .contains("\"facial_smoothing\":false")
    );
}
