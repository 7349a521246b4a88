//! What the CLI tests share: the binary and the repository's files.
#![allow(dead_code)] // each test file uses a subset

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use facetalk_tensor::{TensorFile, write_safetensors};

/// The repository root (examples/, assets/, tests/fixtures/).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A head-model fixture.
pub fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/nphm").join(name)
}

/// The identity code of a head-model fixture's reference inputs (`in.z_geo`) as `DIR/id.safetensors`.
pub fn identity_file(dir: &Path, io: &TensorFile) -> PathBuf {
    let id = dir.join("id.safetensors");
    write_safetensors(
        &id,
        &[("identity", &io.tensors["in.z_geo"])],
        BTreeMap::new(),
    )
    .unwrap();
    id
}

/// Runs the `facetalk` binary with `args`.
pub fn facetalk(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args(args)
        .output()
        .expect("run facetalk")
}

/// Asserts that a run succeeded (showing its stderr otherwise) and returns its stderr.
pub fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "facetalk failed:\n{err}");
    err
}

/// A corpus spec of one bilabial-rich sentence in one voice, one sentence a subject: the
/// smallest `synth` dataset the head-model tests train and fit on.
pub const ONE_SENTENCE_CORPUS: &str = r#"
generated = 0
sentences = ["Bob may pay a bee by the map."]
voices = ["en-us+m3"]
per_subject = 1
"#;
