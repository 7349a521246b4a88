//! `facetalk isosurface` through the binary.

use std::process::Command;

use facetalk_core::{HostTensor, write_npy};

#[test]
fn sphere_grid_to_obj_and_bad_grids_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let r = 40;
    let mut data = Vec::with_capacity(r * r * r);
    for i in 0..r {
        for j in 0..r {
            for k in 0..r {
                let p = [i, j, k].map(|v| -1.0 + 2.0 * v as f32 / (r - 1) as f32);
                data.push((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5);
            }
        }
    }
    let grid = dir.path().join("sphere.npy");
    write_npy(&grid, &HostTensor::new(vec![r, r, r], data)).unwrap();
    let obj = dir.path().join("sphere.obj");
    let o = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args([
            "isosurface",
            grid.to_str().unwrap(),
            "--min",
            "-1,-1,-1",
            "--max",
            "1,1,1",
            "-o",
            obj.to_str().unwrap(),
        ])
        .output()
        .unwrap();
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
    assert!(p.len() > 300);
    for v in p.chunks_exact(3) {
        let radius = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        assert!((radius - 0.5).abs() < 0.01, "vertex at radius {radius}");
    }

    let flat = dir.path().join("flat.npy");
    write_npy(&flat, &HostTensor::new(vec![4, 5, 6], vec![0.0; 120])).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args([
            "isosurface",
            flat.to_str().unwrap(),
            "-o",
            dir.path().join("x.obj").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("flat.npy") && stderr.contains("[4, 5, 6]"),
        "{stderr}"
    );
}
