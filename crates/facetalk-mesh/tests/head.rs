//! Head meshing on the NPHM fixtures: identity-SDF reuse, constant topology, smoothing defaults.

use burn::prelude::*;
use facetalk_mesh::head::smoothing_from_anchors;
use facetalk_mesh::{Grid, HeadMeshConfig, HeadMesher};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel, load};
use facetalk_tensor::TensorFile;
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
