//! The one entry of every `--nphm` flag: a head-model file in our layout, or an original
//! checkpoint converted on the fly.

use std::path::Path;

use burn::prelude::*;
use facetalk_tensor::TensorFile;

use crate::error::Result;
use crate::model::NphmModel;
use crate::{convert, loader};

/// Loads a head model: our layout (`facetalk convert-nphm`, the fixtures), or an original
/// backward checkpoint with its `configs.yaml` and anchors beside it ([`crate::convert`]).
pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<NphmModel> {
    let path = path.as_ref();
    let file = if facetalk_tensor::torch::is_torch_file(path) {
        convert::open_checkpoint(path)?
    } else {
        TensorFile::open(path)?
    };
    loader::from_tensor_file(&file, device)
}
