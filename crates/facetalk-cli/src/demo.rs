//! Small models bundled in the binary, so a fresh clone runs end to end with no download. The
//! project trained them on its synthetic world with the paper's pipeline (scripts/build_demo.sh,
//! docs/demo.md):
//! - wav2vec 2.0: a small model of the architecture, trained as a frame-level phoneme
//!   classifier on espeak-ng speech (`facetalk train-encoder`);
//! - head model: the parametric head (constant topology: one marching cubes, then vertices moved
//!   per frame), with subject 0 of the fitting set as `assets/demo/identity.bin`;
//! - diffusion: trained with `facetalk train` on expression codes fitted to synthetic scans.

use anyhow::{Context, Result};
use burn::prelude::Device;
use facetalk_audio::Wav2Vec2;
use facetalk_audio::wav2vec2::{Wav2Vec2Config, loader};
use facetalk_core::TensorFile;
use facetalk_diffusion::DiffusionModel;
use facetalk_nphm::NphmModel;

pub const WAV2VEC2_NAME: &str = "bundled demo wav2vec2 (trained on synthetic speech)";
pub const HEAD_MODEL_NAME: &str = "bundled demo head model (the parametric head)";
pub const DIFFUSION_NAME: &str = "bundled demo diffusion model";

const WAV2VEC2_CONFIG: &str = include_str!("../../../assets/demo/wav2vec2/config.json");
pub const WAV2VEC2_WEIGHTS: &[u8] =
    include_bytes!("../../../assets/demo/wav2vec2/model.safetensors");
pub const HEAD_MODEL: &[u8] = include_bytes!("../../../assets/demo/nphm.safetensors");
pub const DIFFUSION: &[u8] = include_bytes!("../../../assets/demo/diffusion.safetensors");

pub fn wav2vec2(device: &Device) -> Result<Wav2Vec2> {
    let config = Wav2Vec2Config::from_json(WAV2VEC2_CONFIG)
        .map_err(anyhow::Error::msg)
        .context("bundled demo wav2vec2 config")?;
    let file = TensorFile::from_bytes(WAV2VEC2_WEIGHTS, "<bundled demo wav2vec2>")?;
    let model = loader::from_tensor_file(&config, &file, device)?;
    Ok(Wav2Vec2::new(config, model, device))
}

pub fn head_model(device: &Device) -> Result<NphmModel> {
    let file = TensorFile::from_bytes(HEAD_MODEL, "<bundled demo head model>")?;
    Ok(facetalk_nphm::loader::from_tensor_file(&file, device)?)
}

pub fn diffusion(device: &Device) -> Result<DiffusionModel> {
    let file = TensorFile::from_bytes(DIFFUSION, "<bundled demo diffusion model>")?;
    Ok(DiffusionModel::from_file(&file, device)?)
}
