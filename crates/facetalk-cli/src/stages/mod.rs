//! What several commands run: the stages of the pipeline (encode speech, sample codes, mesh
//! frames, preview looks) and the readers of their inputs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::prelude::*;
use facetalk_core::{CodeKind, HostTensor, TensorFile, read_code};
use facetalk_nphm::{HeadModel, NphmModel};

pub mod encode;
pub mod mesh;
pub mod preview;
pub mod sample;

/// Loads a head model file, naming it in the error.
pub fn load_head_model(path: &Path, device: &Device) -> Result<NphmModel> {
    facetalk_nphm::load(path, device)
        .with_context(|| format!("loading head model {}", path.display()))
}

/// A latent code file of the length `model` expects, as a tensor on `device`.
pub fn code_tensor(
    path: &Path,
    kind: CodeKind,
    model: &NphmModel,
    device: &Device,
) -> Result<Tensor<1>> {
    let len = match kind {
        CodeKind::Identity => model.info().identity_dim,
        CodeKind::Expression => model.info().expression_dim,
    };
    let v = read_code(path, kind, len)?;
    Ok(Tensor::from_data(TensorData::new(v, [len]), device))
}

/// The per-frame tensor `key` [frames, dim] of a safetensors file (`expression` of a codes
/// file, `features` of a features file).
pub fn read_frames(path: &Path, key: &str) -> Result<HostTensor> {
    Ok(TensorFile::open(path)?.frames(key)?.clone())
}

/// Sample `k` of several written to one file name: `NAME.EXT` -> `NAME.k.EXT` (`sample`'s codes,
/// `animate`'s previews; `animate` puts each sample's frames in `OUT/sample_k/`).
pub fn numbered(path: &Path, k: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!("{stem}.{k}{ext}"))
}
