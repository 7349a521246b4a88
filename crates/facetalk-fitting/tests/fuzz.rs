//! The fitting stage's readers (point-cloud PLY, landmarks, the fitting config) under random
//! and mutated input (`facetalk_test_support::fuzz`).

use facetalk_tensor::HostTensor;
use facetalk_test_support::fuzz::{
    CASES, HUGE, PLY_ASCII, config, file, input, names, ply_binary_seed, repository_file,
    safetensors_seed,
};
use proptest::prelude::*;

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn ply_point_clouds(bytes in prop_oneof![input(PLY_ASCII.as_bytes().to_vec()), input(ply_binary_seed())]) {
        let (_dir, path) = file("frame_0000.ply", &bytes);
        let r = facetalk_fitting::read_frame(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

    #[test]
    fn landmarks(bytes in input(safetensors_seed("landmarks", &HostTensor::new(vec![2, 8, 3], vec![0.0; 48])))) {
        let (_dir, path) = file("landmarks.safetensors", &bytes);
        let r = facetalk_fitting::Landmarks::read(&path, None).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

    #[test]
    fn configs(bytes in input(repository_file("configs/fitting.toml"))) {
        let (_dir, path) = file("settings.toml", &bytes);
        let r = facetalk_tensor::load_toml::<facetalk_fitting::FitConfig>(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}

/// A header that claims far more points than the file holds must not be allocated.
#[test]
fn claimed_sizes_are_not_allocated() {
    let ply = PLY_ASCII.replace("element vertex 3", &format!("element vertex {HUGE}"));
    let (_d, path) = file("huge.ply", ply.as_bytes());
    assert!(facetalk_fitting::read_frame(&path).is_err());
}
