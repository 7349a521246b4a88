//! Per-frame meshing cost: dense vs coarse-to-fine queries and time, where the time goes.
//!
//!   cargo bench -p facetalk-mesh --bench mesh
//!
//! An analytic head-like SDF (ellipsoid head, neck cylinder, nose) at 128^3 and 256^3, dense and
//! coarse-to-fine; then the full-size backward head model (random weights, real anchors) at
//! 128^3 coarse to fine, two frames (the second reuses the identity-only SDF).

use std::convert::Infallible;
use std::time::Instant;

use burn::prelude::*;
use facetalk_core::{SeededRng, TensorFile};
use facetalk_mesh::{
    Grid, HeadMeshConfig, HeadMesher, NarrowBand, evaluate_dense, evaluate_narrow_band,
    marching_cubes,
};
use facetalk_nphm::loader::random;
use facetalk_nphm::{Architecture, HeadModel, NphmModel};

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
    }
    if std::env::args().any(|a| a == "--analytic-only") {
        return;
    }

    let dev = Device::flex();
    let mut model = random(&Architecture::dphm_backward(), 1, &dev);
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
            &dev,
        ))
        .unwrap();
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
