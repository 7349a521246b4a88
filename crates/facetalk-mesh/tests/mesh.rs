//! Marching cubes on analytic shapes, coarse-to-fine vs dense, smoothing weights, file output.

use std::convert::Infallible;

use facetalk_mesh::sampling::BandStats;
use facetalk_mesh::{
    FacialSmoothing, Grid, Mesh, NarrowBand, evaluate_dense, evaluate_narrow_band, marching_cubes,
};

fn cube_grid(resolution: usize) -> Grid {
    Grid {
        min: [-1.0; 3],
        max: [1.0; 3],
        resolution,
    }
}

fn sphere(p: &[[f32; 3]]) -> Result<Vec<f32>, Infallible> {
    Ok(p.iter()
        .map(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - 0.6)
        .collect())
}

/// Torus around the z axis, major radius 0.5, minor 0.2, shifted off the grid's symmetry.
fn torus(p: &[[f32; 3]]) -> Result<Vec<f32>, Infallible> {
    Ok(p.iter()
        .map(|q| {
            let (x, y, z) = (q[0] - 0.03, q[1] + 0.02, q[2] - 0.01);
            let ring = (x * x + y * y).sqrt() - 0.5;
            (ring * ring + z * z).sqrt() - 0.2
        })
        .collect())
}

type Sdf = fn(&[[f32; 3]]) -> Result<Vec<f32>, Infallible>;

fn mesh_of(grid: &Grid, f: Sdf) -> Mesh {
    let values = evaluate_dense(grid, &mut |p| f(p)).unwrap();
    marching_cubes(grid, &values).unwrap()
}

fn within(what: &str, got: f64, want: f64, rel: f64) {
    let err = (got - want).abs() / want;
    eprintln!("{what}: {got:.5} vs {want:.5} ({:.3} %)", 100.0 * err);
    assert!(err <= rel, "{what}: {got} vs {want}");
}

#[test]
fn sphere_and_torus_have_their_area_and_volume_and_are_closed() {
    let pi = std::f64::consts::PI;
    let grid = cube_grid(128);
    let s = mesh_of(&grid, sphere);
    within("sphere area", s.area(), 4.0 * pi * 0.36, 0.01);
    within("sphere volume", s.volume(), 4.0 / 3.0 * pi * 0.216, 0.01);
    let t = mesh_of(&grid, torus);
    within("torus area", t.area(), 4.0 * pi * pi * 0.5 * 0.2, 0.01);
    within("torus volume", t.volume(), 2.0 * pi * pi * 0.5 * 0.04, 0.01);
    for m in [&s, &t] {
        assert!(m.is_closed(), "every edge in exactly two triangles");
        assert!(m.volume() > 0.0, "outward-facing triangles");
        assert_eq!(m.normals.len(), m.positions.len());
        // Normals point out: along the gradient of the SDF (radially for the sphere).
    }
    for (p, n) in s.positions.iter().zip(&s.normals) {
        let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let dot = (p[0] * n[0] + p[1] * n[1] + p[2] * n[2]) / len;
        assert!(dot > 0.95, "normal {n:?} at {p:?}");
    }
}

#[test]
fn coarse_to_fine_gives_the_dense_mesh_with_far_fewer_queries() {
    for (name, f) in [
        (
            "sphere",
            sphere as fn(&[[f32; 3]]) -> Result<Vec<f32>, Infallible>,
        ),
        ("torus", torus),
    ] {
        for resolution in [64, 129, 200] {
            let grid = cube_grid(resolution);
            let dense = mesh_of(&grid, f);
            let (values, stats): (Vec<f32>, BandStats) =
                evaluate_narrow_band(&grid, &NarrowBand::default(), &mut |p| f(p)).unwrap();
            let fast = marching_cubes(&grid, &values).unwrap();
            assert_eq!(fast, dense, "{name} at {resolution}: identical mesh");
            let ratio = stats.grid_points as f64 / stats.evaluated as f64;
            eprintln!(
                "{name} {resolution}^3: {} of {} points evaluated ({ratio:.1}x fewer)",
                stats.evaluated, stats.grid_points
            );
            if resolution == 200 {
                assert!(ratio > 10.0, "{ratio}");
            }
        }
    }
}

#[test]
fn facial_smoothing_weights() {
    let grid = Grid::default();
    let s = FacialSmoothing {
        center: [0.0, -0.2, 0.3],
        sigma: [0.2, 0.25, 0.3],
    };
    let r = grid.resolution;
    let points: Vec<[f32; 3]> = (0..r)
        .step_by(5)
        .flat_map(|i| {
            (0..r)
                .step_by(5)
                .flat_map(move |j| (0..r).step_by(5).map(move |k| [i, j, k]))
        })
        .map(|[i, j, k]| grid.point(i, j, k))
        .collect();
    let w = s.weights(&grid, &points);
    assert!(w.iter().all(|&v| (0.0..=1.0).contains(&v)));
    // 1 at the grid point nearest C, 0 at the farthest corner.
    let h = grid.spacing();
    let nearest: [usize; 3] =
        [0, 1, 2].map(|a| ((s.center[a] - grid.min[a]) / h[a]).round() as usize);
    let at_c = s.weights(&grid, &[grid.point(nearest[0], nearest[1], nearest[2])]);
    assert!((at_c[0] - 1.0).abs() < 1e-6, "{at_c:?}");
    assert!(s.weights(&grid, &[[grid.max[0], grid.max[1], grid.min[2]]])[0] < 1e-6);
    // Symmetric in x for a centre on the mid-sagittal plane.
    for p in points.iter().take(2000) {
        let m = [-p[0], p[1], p[2]];
        let (a, b) = (s.weights(&grid, &[*p])[0], s.weights(&grid, &[m])[0]);
        assert!((a - b).abs() < 1e-6, "{p:?}: {a} vs {b}");
    }
}

#[test]
fn obj_and_ply_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let m = mesh_of(&cube_grid(40), torus);
    let obj = dir.path().join("torus.obj");
    m.write_obj(&obj).unwrap();
    let (models, _) = tobj::load_obj(
        &obj,
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
    )
    .unwrap();
    let read = &models[0].mesh;
    assert_eq!(read.positions.len(), 3 * m.positions.len());
    assert_eq!(read.indices.len(), 3 * m.faces.len());
    for (i, p) in m.positions.iter().enumerate() {
        for (a, v) in p.iter().enumerate() {
            assert!((read.positions[3 * i + a] - v).abs() < 1e-6);
        }
    }
    let faces: Vec<u32> = m.faces.iter().flatten().copied().collect();
    assert_eq!(read.indices, faces);
    assert_eq!(read.normals.len(), 3 * m.normals.len());

    let ply = dir.path().join("torus.ply");
    m.write_ply(&ply).unwrap();
    let bytes = std::fs::read(&ply).unwrap();
    let header_end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    assert_eq!(
        bytes.len() - header_end,
        m.positions.len() * 24 + m.faces.len() * 13
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        2,
        "no temporary files left"
    );
}

#[test]
fn bad_grids_are_errors() {
    let grid = cube_grid(8);
    assert!(
        marching_cubes(&grid, &[0.0; 10])
            .unwrap_err()
            .to_string()
            .contains("512")
    );
    let flat = Grid {
        max: [1.0, -1.0, 1.0],
        ..grid
    };
    assert!(marching_cubes(&flat, &[0.0; 512]).is_err());
}

#[test]
fn shipped_mesh_config_is_the_default() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/mesh.toml");
    let config: facetalk_mesh::HeadMeshConfig = facetalk_tensor::load_toml(path).unwrap();
    assert_eq!(config, facetalk_mesh::HeadMeshConfig::default());
}
