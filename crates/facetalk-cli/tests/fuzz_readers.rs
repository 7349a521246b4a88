//! Every reader of user files under random and mutated input (proptest): WAV, PLY (ASCII and
//! binary, both readers), `.npy`, safetensors, code files, PyTorch checkpoints, TOML configs
//! and manifests, landmarks. None may panic or allocate what the file merely claims; each
//! returns an error that names the file. Each property runs CASES inputs (README: how many).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use facetalk_core::{HostTensor, TensorFile, write_safetensors};
use facetalk_pipeline::{CodeKind, read_code};
use proptest::prelude::*;

const CASES: u32 = 256;

/// One edit of a valid file: overwrite a byte, write an ASCII digit (to hit the numbers in
/// headers), cut the file, or insert bytes.
#[derive(Debug, Clone)]
enum Edit {
    Byte(usize, u8),
    Digit(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
}

fn edit() -> impl Strategy<Value = Edit> {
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
fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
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
fn input(seed: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        4 => prop::collection::vec(edit(), 1..6).prop_map(move |e| mutate(&seed, &e)),
        1 => prop::collection::vec(any::<u8>(), 0..512),
    ]
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

/// Writes `bytes` as `name` in a fresh folder; the folder lives as long as the guard.
fn file(name: &str, bytes: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    (dir, path)
}

/// An error must name the file it is about.
fn names(result: Result<(), String>, path: &Path) -> Result<(), TestCaseError> {
    if let Err(e) = result {
        let name = path.file_name().unwrap().to_string_lossy();
        prop_assert!(
            e.contains(name.as_ref()),
            "error without the file name: {e}"
        );
    }
    Ok(())
}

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

fn safetensors_seed(name: &str, t: &HostTensor) -> Vec<u8> {
    let (_dir, path) = file("seed.safetensors", &[]);
    write_safetensors(&path, &[(name, t)], Default::default()).unwrap();
    std::fs::read(&path).unwrap()
}

fn wav_seed() -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::new(&mut out, spec).unwrap();
    for i in 0..64i16 {
        w.write_sample(i * 100).unwrap();
        w.write_sample(-i * 50).unwrap();
    }
    w.finalize().unwrap();
    out.into_inner()
}

const PLY_ASCII: &str = "ply\nformat ascii 1.0\ncomment scan\nelement vertex 3\nproperty float x\n\
property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n\
end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";

fn ply_binary_seed() -> Vec<u8> {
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

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn wav(bytes in input(wav_seed())) {
        let path = Path::new("speech.wav");
        let r = facetalk_audio::decode_wav(Cursor::new(bytes), path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }

    #[test]
    fn ply_point_clouds(bytes in prop_oneof![input(PLY_ASCII.as_bytes().to_vec()), input(ply_binary_seed())]) {
        let (_dir, path) = file("frame_0000.ply", &bytes);
        let r = facetalk_fitting::read_frame(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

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

    #[test]
    fn npy(bytes in input({
        let (_dir, path) = file("seed.npy", &[]);
        facetalk_core::write_npy(&path, &HostTensor::new(vec![2, 3], vec![1.0; 6])).unwrap();
        std::fs::read(&path).unwrap()
    })) {
        let path = Path::new("points.npy");
        let r = facetalk_core::npy::parse_npy(&bytes, path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }

    #[test]
    fn safetensors(bytes in input(safetensors_seed("expression", &HostTensor::new(vec![4, 2], vec![0.5; 8])))) {
        let path = Path::new("codes.safetensors");
        let r = TensorFile::from_bytes(&bytes, path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }

    #[test]
    fn code_files(bytes in input(safetensors_seed("identity", &HostTensor::new(vec![6], vec![0.1; 6]))),
                  ext in prop::sample::select(vec!["bin", "npy", "safetensors"])) {
        let (_dir, path) = file(&format!("id.{ext}"), &bytes);
        let r = read_code(&path, CodeKind::Identity, 6).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

    #[test]
    fn landmarks(bytes in input(safetensors_seed("landmarks", &HostTensor::new(vec![2, 8, 3], vec![0.0; 48])))) {
        let (_dir, path) = file("landmarks.safetensors", &bytes);
        let r = facetalk_fitting::Landmarks::read(&path, None).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }

    #[test]
    fn configs_and_manifests(bytes in prop_oneof![
        input(std::fs::read(fixtures().join("../../configs/diffusion.toml")).unwrap()),
        input(b"[[sequence]]\ncodes = \"a.safetensors\"\naudio = \"a.wav\"\nvalidation = true\n".to_vec()),
    ]) {
        let (_dir, path) = file("settings.toml", &bytes);
        let r = facetalk_core::load_toml::<facetalk_diffusion::config::DiffusionConfig>(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
        let r = facetalk_core::load_toml::<facetalk_fitting::FitConfig>(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
        let r = facetalk_diffusion::data::Manifest::load(&path).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}

proptest! {
    // A checkpoint is large (570 kB): fewer cases, each edit still hitting the zip's headers
    // and directory (positions wrap over the whole file a quarter of the time).
    #![proptest_config(ProptestConfig { cases: CASES / 4, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn torch_checkpoints(bytes in input(std::fs::read(fixtures().join("nphm/torch/backward/checkpoint_epoch_6000.tar")).unwrap())) {
        let (_dir, path) = file("checkpoint.tar", &bytes);
        let r = facetalk_core::torch::read_state_dict(&path, Some("id_decoder")).map(|_| ());
        names(r.map_err(|e| e.to_string()), &path)?;
    }
}

/// Headers that claim far more data than the file holds must not be allocated.
#[test]
fn claimed_sizes_are_not_allocated() {
    let huge = "99999999999999";
    let ply = PLY_ASCII.replace("element vertex 3", &format!("element vertex {huge}"));
    let (_d, path) = file("huge.ply", ply.as_bytes());
    assert!(facetalk_fitting::read_frame(&path).is_err());
    let bin = String::from_utf8_lossy(&ply_binary_seed())
        .replace("element vertex 3", &format!("element vertex {huge}"));
    let (_d, path) = file("huge_mesh.ply", bin.as_bytes());
    assert!(facetalk_mesh::Mesh::read_ply(&path).is_err());
    let npy = format!(
        "\u{93}NUMPY\u{1}\u{0}F\u{0}{{'descr': '<f4', 'fortran_order': False, 'shape': ({huge}, {huge}, {huge}), }}\n"
    );
    let bytes: Vec<u8> = npy.chars().map(|c| c as u32 as u8).collect();
    assert!(facetalk_core::npy::parse_npy(&bytes, Path::new("huge.npy")).is_err());
}
