//! Small models bundled in the binary, so a fresh clone runs end to end with no download.
//! They exercise the pipeline; they do not animate a real face:
//! - wav2vec 2.0: random (seeded) weights, `cargo run --release -p facetalk-audio --example
//!   make_demo_wav2vec2`;
//! - head model: the small random-weight forward NPHM of the test fixtures (constant topology:
//!   one marching cubes, then vertices moved per frame), with the fixture's
//!   identity code as `assets/demo/identity.bin`;
//! - diffusion: trained on the demo encoder's features of a few sentences against synthetic
//!   codes (a function of the audio in half the dimensions, blink-like pulses in the other),
//!   `scripts/make_demo_diffusion.sh`.

use anyhow::{Context, Result};
use burn::prelude::Device;
use facetalk_audio::Wav2Vec2;
use facetalk_audio::wav2vec2::{Wav2Vec2Config, loader};
use facetalk_core::TensorFile;
use facetalk_diffusion::DiffusionModel;
use facetalk_nphm::NphmModel;

pub const WAV2VEC2_NAME: &str = "bundled demo wav2vec2 (random weights)";
pub const HEAD_MODEL_NAME: &str = "bundled demo head model (random weights)";
pub const DIFFUSION_NAME: &str = "bundled demo diffusion model";

const WAV2VEC2_CONFIG: &str = include_str!("../../../assets/demo/wav2vec2/config.json");
const WAV2VEC2_WEIGHTS: &[u8] = include_bytes!("../../../assets/demo/wav2vec2/model.safetensors");
const HEAD_MODEL: &[u8] = include_bytes!("../../../assets/demo/nphm.safetensors");
const DIFFUSION: &[u8] = include_bytes!("../../../assets/demo/diffusion.safetensors");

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
