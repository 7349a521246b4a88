//! The code-file reader (`--id` and codes: `.bin`, `.npy`, `.safetensors`) under random and
//! mutated input (`facetalk_test_support::fuzz`).

use facetalk_pipeline::{CodeKind, read_code};
use facetalk_tensor::HostTensor;
use facetalk_test_support::fuzz::{CASES, config, file, input, names, safetensors_seed};
use proptest::prelude::*;

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn code_files(bytes in input(safetensors_seed("identity", &HostTensor::new(vec![6], vec![0.1; 6]))),
                  ext in prop::sample::select(vec!["bin", "npy", "safetensors"])) {
        let (_dir, path) = file(&format!("id.{ext}"), &bytes);
        let r = read_code(&path, CodeKind::Identity, 6).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}
