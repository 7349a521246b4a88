//! Small models bundled in the binary, so a fresh clone runs end to end with no download.
//! Their weights are random (seeded): they exercise the pipeline, they do not animate a face.
//! Regenerate with `cargo run --release -p facetalk-audio --example make_demo_wav2vec2`.

use anyhow::{Context, Result};
use burn::prelude::Device;
use facetalk_audio::Wav2Vec2;
use facetalk_audio::wav2vec2::{Wav2Vec2Config, loader};
use facetalk_core::TensorFile;

pub const WAV2VEC2_NAME: &str = "bundled demo wav2vec2 (random weights)";

const WAV2VEC2_CONFIG: &str = include_str!("../../../assets/demo/wav2vec2/config.json");
const WAV2VEC2_WEIGHTS: &[u8] = include_bytes!("../../../assets/demo/wav2vec2/model.safetensors");

pub fn wav2vec2(device: &Device) -> Result<Wav2Vec2> {
    let config = Wav2Vec2Config::from_json(WAV2VEC2_CONFIG)
        .map_err(anyhow::Error::msg)
        .context("bundled demo wav2vec2 config")?;
    let file = TensorFile::from_bytes(WAV2VEC2_WEIGHTS, "<bundled demo wav2vec2>")?;
    let model = loader::from_tensor_file(&config, &file, device)?;
    Ok(Wav2Vec2::new(config, model, device))
}
