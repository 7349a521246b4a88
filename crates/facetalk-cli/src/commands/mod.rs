//! One module per subcommand, plus what several of them share.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::*;
use facetalk_core::{CodeKind, HostTensor, TensorFile, read_code};
use facetalk_nphm::{HeadModel, NphmModel};

pub mod animate;
pub mod audio;
pub mod convert_nphm;
pub mod evaluate;
pub mod features;
pub mod fingerprint;
pub mod fit;
pub mod info;
pub mod isosurface;
pub mod mesh;
pub mod query;
pub mod render;
pub mod sample;
pub mod synth;
pub mod train;
pub mod train_encoder;

/// Loads a head model file, naming it in the error.
fn load_head_model(path: &Path, device: &Device) -> Result<NphmModel> {
    facetalk_nphm::load(path, device)
        .with_context(|| format!("loading head model {}", path.display()))
}

/// A latent code file of the length `model` expects, as a tensor on `device`.
fn code_tensor(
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

/// The expression sequence of a codes file: tensor `expression` [N, d_exp].
fn read_expression(path: &Path) -> Result<HostTensor> {
    let file = TensorFile::open(path)?;
    let codes = file
        .tensors
        .get("expression")
        .with_context(|| format!("{}: no tensor `expression`", path.display()))?;
    if codes.shape.len() != 2 {
        anyhow::bail!(
            "{}: `expression` must be [N, d_exp], found {:?}",
            path.display(),
            codes.shape
        );
    }
    Ok(codes.clone())
}
