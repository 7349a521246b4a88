//! Writes the bundled demo encoder: a small wav2vec 2.0 with seeded random weights, in the
//! Hugging Face layout.
//!
//! cargo run --release -p facetalk-audio --example make_demo_wav2vec2 -- assets/demo/wav2vec2

use burn::prelude::Device;
use facetalk_audio::wav2vec2::{Wav2Vec2Config, loader};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "assets/demo/wav2vec2".into());
    // The base layout (group norm, post-LN, 50 Hz), narrowed so the file stays small.
    let config = Wav2Vec2Config {
        hidden_size: 64,
        num_hidden_layers: 2,
        num_attention_heads: 4,
        intermediate_size: 128,
        conv_dim: vec![64; 7],
        ..Wav2Vec2Config::base()
    };
    let (_, tensors) = loader::random(&config, 2024, &Device::flex());
    loader::save_hf(std::path::Path::new(&dir), &config, &tensors)?;
    println!("wrote {dir} ({} parameters)", config.num_params());
    Ok(())
}
