//! Fuzzing the readers of user files (proptest): valid files mutated where their headers are,
//! or random bytes. A reader must not panic or allocate what a file merely claims, and its
//! error must name the file ([`names`]). Each crate's `tests/fuzz.rs` runs its own readers.

use std::path::{Path, PathBuf};

use proptest::prelude::*;

/// Inputs per property (a quarter of it for large seeds).
pub const CASES: u32 = 256;

/// The proptest settings of every reader property: [`CASES`] inputs, no failure files.
pub fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// One edit of a valid file: overwrite a byte, write an ASCII digit (to hit the numbers in
/// headers), cut the file, or insert bytes.
#[derive(Debug, Clone)]
pub enum Edit {
    Byte(usize, u8),
    Digit(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
}

pub fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Byte(i, b)),
        (any::<usize>(), 0u8..10).prop_map(|(i, d)| Edit::Digit(i, d)),
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Edit::Insert(i, b)),
    ]
}

/// Edits applied to `seed`; positions wrap around the current length. Most edits land in
/// the first 256 bytes, where the headers are.
pub fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for e in edits {
        let at = |i: usize, len: usize| {
            let window = if i.is_multiple_of(4) {
                len
            } else {
                len.min(256)
            };
            i % window.max(1)
        };
        match e {
            Edit::Byte(i, v) if !b.is_empty() => {
                let i = at(*i, b.len());
                b[i] = *v;
            }
            Edit::Digit(i, d) if !b.is_empty() => {
                let i = at(*i, b.len());
                b[i] = b'0' + d;
            }
            Edit::Truncate(i) => b.truncate(at(*i, b.len() + 1)),
            Edit::Insert(i, bytes) => {
                let i = at(*i, b.len() + 1);
                b.splice(i..i, bytes.iter().copied());
            }
            _ => {}
        }
    }
    b
}

/// A mutated copy of `seed`, or random bytes.
pub fn input(seed: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        4 => prop::collection::vec(edit(), 1..6).prop_map(move |e| mutate(&seed, &e)),
        1 => prop::collection::vec(any::<u8>(), 0..512),
    ]
}

/// Writes `bytes` as `name` in a fresh folder; the folder lives as long as the guard.
pub fn file(name: &str, bytes: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    (dir, path)
}

/// An error must name the file it is about.
pub fn names(result: Result<(), String>, path: &Path) -> Result<(), TestCaseError> {
    if let Err(e) = result {
        let name = path.file_name().unwrap().to_string_lossy();
        prop_assert!(
            e.contains(name.as_ref()),
            "error without the file name: {e}"
        );
    }
    Ok(())
}

/// A safetensors file of one tensor.
pub fn safetensors_seed(name: &str, t: &facetalk_tensor::HostTensor) -> Vec<u8> {
    let (_dir, path) = file("seed.safetensors", &[]);
    facetalk_tensor::write_safetensors(&path, &[(name, t)], Default::default()).unwrap();
    std::fs::read(&path).unwrap()
}

/// An ASCII PLY of one triangle.
pub const PLY_ASCII: &str = "ply\nformat ascii 1.0\ncomment scan\nelement vertex 3\n\
property float x\nproperty float y\nproperty float z\nelement face 1\n\
property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";

/// A binary PLY of one triangle.
pub fn ply_binary_seed() -> Vec<u8> {
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n\
end_header\n"
        .to_vec();
    for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in v {
            b.extend(c.to_le_bytes());
        }
    }
    b.push(3);
    for i in 0..3i32 {
        b.extend(i.to_le_bytes());
    }
    b
}

/// A header size no file holds.
pub const HUGE: &str = "99999999999999";

/// The repository's file `path` (tests/fixtures/..., configs/...).
pub fn repository_file(path: &str) -> Vec<u8> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    std::fs::read(root.join(path)).unwrap()
}
