//! The tensor readers (`.npy`, safetensors, `torch.save` checkpoints) under random and mutated
//! input (`facetalk_test_support::fuzz`).

use std::path::Path;

use facetalk_tensor::{HostTensor, TensorFile};
use facetalk_test_support::fuzz::{
    CASES, HUGE, config, file, input, names, repository_file, safetensors_seed,
};
use proptest::prelude::*;

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn npy(bytes in input({
        let (_dir, path) = file("seed.npy", &[]);
        facetalk_tensor::write_npy(&path, &HostTensor::new(vec![2, 3], vec![1.0; 6])).unwrap();
        std::fs::read(&path).unwrap()
    })) {
        let path = Path::new("points.npy");
        let r = facetalk_tensor::npy::parse_npy(&bytes, path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }

    #[test]
    fn safetensors(bytes in input(safetensors_seed("expression", &HostTensor::new(vec![4, 2], vec![0.5; 8])))) {
        let path = Path::new("codes.safetensors");
        let r = TensorFile::from_bytes(&bytes, path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }
}

proptest! {
    // A checkpoint is large (570 kB): fewer cases, each edit still hitting the zip's headers
    // and directory (positions wrap over the whole file a quarter of the time).
    #![proptest_config(config(CASES / 4))]

    #[test]
    fn torch_checkpoints(bytes in input(repository_file("tests/fixtures/nphm/torch/backward/checkpoint_epoch_6000.tar"))) {
        let (_dir, path) = file("checkpoint.tar", &bytes);
        let r = facetalk_tensor::torch::read_state_dict(&path, Some("id_decoder")).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}

/// A header that claims far more data than the file holds must not be allocated.
#[test]
fn claimed_sizes_are_not_allocated() {
    let npy = format!(
        "\u{93}NUMPY\u{1}\u{0}F\u{0}{{'descr': '<f4', 'fortran_order': False, 'shape': ({HUGE}, {HUGE}, {HUGE}), }}\n"
    );
    let bytes: Vec<u8> = npy.chars().map(|c| c as u32 as u8).collect();
    assert!(facetalk_tensor::npy::parse_npy(&bytes, Path::new("huge.npy")).is_err());
}
