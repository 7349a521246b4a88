//! The mesh readers (binary PLY, glTF animations) under random and mutated input
//! (`facetalk_test_support::fuzz`).

use facetalk_test_support::fuzz::{CASES, HUGE, config, file, input, names, ply_binary_seed};
use proptest::prelude::*;

/// A two-frame glTF animation of one triangle.
fn glb_seed() -> Vec<u8> {
    let (_dir, path) = file("seed.glb", &[]);
    let base = facetalk_mesh::Mesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        normals: Vec::new(),
        faces: vec![[0, 1, 2]],
    };
    let moved = vec![[0.0, 0.0, 0.5], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    facetalk_mesh::write_glb(&path, &base, &[base.positions.clone(), moved], 24.0).unwrap();
    std::fs::read(&path).unwrap()
}

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn ply_meshes(bytes in input(ply_binary_seed())) {
        let (_dir, path) = file("mesh.ply", &bytes);
        let r = facetalk_mesh::Mesh::read_ply(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

    #[test]
    fn gltf_animations(bytes in input(glb_seed())) {
        let (_dir, path) = file("animation.glb", &bytes);
        let r = facetalk_mesh::read_glb(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
        let r = facetalk_mesh::gltf::glb_frames(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}

/// A header that claims far more vertices than the file holds must not be allocated.
#[test]
fn claimed_sizes_are_not_allocated() {
    let bin = String::from_utf8_lossy(&ply_binary_seed())
        .replace("element vertex 3", &format!("element vertex {HUGE}"));
    let (_d, path) = file("huge_mesh.ply", bin.as_bytes());
    assert!(facetalk_mesh::Mesh::read_ply(&path).is_err());
}
