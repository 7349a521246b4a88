//! `facetalk isosurface` through the binary.

use std::path::Path;
use std::process::{Command, Output};

use facetalk_tensor::{HostTensor, write_npy};

fn isosurface(grid: &Path, extra: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .arg("isosurface")
        .arg(grid)
        .args(extra)
        .args(["-o", out.to_str().unwrap()])
        .output()
        .unwrap()
}

/// A sphere of radius 0.5 in [-1, 1]^3 sampled on `dims` points per axis (C order, x slowest).
fn sphere(dims: [usize; 3]) -> HostTensor {
    let mut data = Vec::with_capacity(dims.iter().product());
    for i in 0..dims[0] {
        for j in 0..dims[1] {
            for k in 0..dims[2] {
                let p = [i, j, k]
                    .iter()
                    .zip(dims)
                    .map(|(&v, n)| -1.0 + 2.0 * v as f32 / (n - 1) as f32)
                    .collect::<Vec<_>>();
                data.push((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5);
            }
        }
    }
    HostTensor::new(dims.to_vec(), data)
}

#[test]
fn sphere_grids_of_any_shape_to_obj_and_bad_grids_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A cube and a box grid with a different spacing per axis give the same sphere.
    for dims in [[40, 40, 40], [33, 45, 57]] {
        let grid = dir.path().join("sphere.npy");
        write_npy(&grid, &sphere(dims)).unwrap();
        let obj = dir.path().join("sphere.obj");
        let o = isosurface(&grid, &["--min", "-1,-1,-1", "--max", "1,1,1"], &obj);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (models, _) = tobj::load_obj(
            &obj,
            &tobj::LoadOptions {
                triangulate: true,
                single_index: true,
                ..Default::default()
            },
        )
        .unwrap();
        let p = &models[0].mesh.positions;
        assert!(p.len() > 300, "{dims:?}");
        let mut extent = [0.0f32; 3];
        for v in p.chunks_exact(3) {
            let radius = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!(
                (radius - 0.5).abs() < 0.01,
                "{dims:?}: vertex at radius {radius}"
            );
            (0..3).for_each(|a| extent[a] = extent[a].max(v[a].abs()));
        }
        // Every axis reaches the sphere's radius: no axis was scaled by another's spacing.
        assert!(
            extent.iter().all(|e| (e - 0.5).abs() < 0.02),
            "{dims:?}: {extent:?}"
        );
    }

    let flat = dir.path().join("flat.npy");
    write_npy(&flat, &HostTensor::new(vec![4, 30], vec![0.0; 120])).unwrap();
    let o = isosurface(&flat, &[], &dir.path().join("x.obj"));
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("flat.npy") && stderr.contains("[X, Y, Z]") && stderr.contains("[4, 30]"),
        "{stderr}"
    );
}
