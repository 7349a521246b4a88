//! The diffusion config and training manifest readers under random and mutated input
//! (`facetalk_test_support::fuzz`).

use facetalk_test_support::fuzz::{CASES, config, file, input, names, repository_file};
use proptest::prelude::*;

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn configs_and_manifests(bytes in prop_oneof![
        input(repository_file("configs/diffusion.toml")),
        input(b"[[sequence]]\ncodes = \"a.safetensors\"\naudio = \"a.wav\"\nvalidation = true\n".to_vec()),
    ]) {
        let (_dir, path) = file("settings.toml", &bytes);
        let r = facetalk_tensor::load_toml::<facetalk_diffusion::config::DiffusionConfig>(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
        let r = facetalk_diffusion::data::Manifest::load(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}
