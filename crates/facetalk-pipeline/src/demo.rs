//! Small models bundled in the library, so a fresh clone runs end to end with no download. The
//! project trained them on its synthetic world with the paper's pipeline (scripts/build_demo.sh,
//! docs/demo.md):
//! - wav2vec 2.0: a small model of the architecture, trained as a frame-level phoneme
//!   classifier on espeak-ng speech (`facetalk train-encoder`);
//! - head model: the parametric head (constant topology: one marching cubes, then vertices moved
//!   per frame), with subject 0 of the fitting set as `assets/demo/identity.bin`;
//! - diffusion: trained with `facetalk train` on expression codes fitted to synthetic scans.

use std::path::Path;

use burn::prelude::Device;
use facetalk_audio::Wav2Vec2;
use facetalk_audio::wav2vec2::{PhonemeHead, Wav2Vec2Config, loader};
use facetalk_diffusion::DiffusionModel;
use facetalk_kernels::Precision;
use facetalk_nphm::NphmModel;
use facetalk_tensor::TensorFile;

use crate::error::{PipelineError, Result};
use crate::models::{Diffusion, Encoder, Head, ModelPaths, Models};
use crate::source::{Source, sha256_bytes};

pub const WAV2VEC2_NAME: &str = "bundled demo wav2vec2 (trained on synthetic speech)";
pub const HEAD_MODEL_NAME: &str = "bundled demo head model (the parametric head)";
pub const DIFFUSION_NAME: &str = "bundled demo diffusion model";

const WAV2VEC2_CONFIG: &str = include_str!("../../../assets/demo/wav2vec2/config.json");
const WAV2VEC2_VOCAB: &str = include_str!("../../../assets/demo/wav2vec2/vocab.json");
pub const WAV2VEC2_WEIGHTS: &[u8] =
    include_bytes!("../../../assets/demo/wav2vec2/model.safetensors");
pub const HEAD_MODEL: &[u8] = include_bytes!("../../../assets/demo/nphm.safetensors");
pub const DIFFUSION: &[u8] = include_bytes!("../../../assets/demo/diffusion.safetensors");
/// The identity of the README's main job (`assets/demo/identity.bin`).
pub const IDENTITY: &[u8] = include_bytes!("../../../assets/demo/identity.bin");

/// Where each bundled model comes from, as files written with it record it.
pub const WAV2VEC2_SOURCE: Source = Source::Bundled {
    name: WAV2VEC2_NAME,
    bytes: WAV2VEC2_WEIGHTS,
};
pub const HEAD_MODEL_SOURCE: Source = Source::Bundled {
    name: HEAD_MODEL_NAME,
    bytes: HEAD_MODEL,
};
pub const DIFFUSION_SOURCE: Source = Source::Bundled {
    name: DIFFUSION_NAME,
    bytes: DIFFUSION,
};

/// Grid resolution for the demo head model when none is given: the parametric head is smooth,
/// and its lips, lids and ears are resolved at 128 (0.5 mm features stay in the moved vertices).
pub const RESOLUTION: usize = 128;

/// The three bundled models, as [`Models`].
pub fn models(device: &Device) -> Result<Models> {
    Ok(Models {
        head: head(device)?,
        diffusion: diffusion(device)?,
        encoder: encoder(device)?,
    })
}

/// The bundled identity code.
pub fn identity() -> Vec<f32> {
    IDENTITY
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

pub fn wav2vec2(device: &Device) -> Result<Wav2Vec2> {
    let config = Wav2Vec2Config::from_json(WAV2VEC2_CONFIG)
        .map_err(|e| PipelineError::Invalid(format!("bundled demo wav2vec2 config: {e}")))?;
    let file = TensorFile::from_bytes(WAV2VEC2_WEIGHTS, "<bundled demo wav2vec2>")?;
    let model = loader::from_tensor_file(&config, &file, device)?;
    Ok(Wav2Vec2::new(config, model, device))
}

/// The bundled encoder, named and hashed as a diffusion model trained on it records it.
pub fn encoder(device: &Device) -> Result<Encoder> {
    Ok(Encoder {
        model: wav2vec2(device)?,
        source: WAV2VEC2_SOURCE,
        sha256: sha256_bytes(WAV2VEC2_WEIGHTS),
    })
}

pub fn head(device: &Device) -> Result<Head> {
    let file = TensorFile::from_bytes(HEAD_MODEL, "<bundled demo head model>")?;
    let model: NphmModel = facetalk_nphm::loader::from_tensor_file(&file, device)?;
    Ok(Head {
        model,
        source: HEAD_MODEL_SOURCE,
    })
}

pub fn diffusion(device: &Device) -> Result<Diffusion> {
    let file = TensorFile::from_bytes(DIFFUSION, "<bundled demo diffusion model>")?;
    Ok(Diffusion {
        model: DiffusionModel::from_file(&file, device)?,
        source: DIFFUSION_SOURCE,
    })
}

/// The models at `paths`, the bundled demo's where a path is missing, the encoder's products
/// in `precision` (`Animator::new` checks that they belong together).
pub fn load_or_bundled(
    paths: &ModelPaths,
    precision: Precision,
    device: &Device,
) -> Result<Models> {
    let head = match &paths.head {
        Some(p) => Head::load(p, device)?,
        None => {
            tracing::warn!("no --nphm given: using the {HEAD_MODEL_NAME}");
            head(device)?
        }
    };
    let diffusion = diffusion_or_bundled(paths.diffusion.as_deref(), device)?;
    let encoder =
        encoder_or_bundled(paths.wav2vec2.as_deref(), device)?.with_precision(precision)?;
    Ok(Models {
        head,
        diffusion,
        encoder,
    })
}

/// The phoneme classifier of the bundled encoder (its `lm_head` and `vocab.json`).
pub fn phoneme_head() -> Result<PhonemeHead> {
    let file = TensorFile::from_bytes(WAV2VEC2_WEIGHTS, "<bundled demo wav2vec2>")?;
    Ok(PhonemeHead::from_parts(
        WAV2VEC2_VOCAB,
        Path::new("<bundled demo wav2vec2>/vocab.json"),
        &file,
    )?)
}

/// The encoder folder given and its phoneme classifier, or the bundled demo's.
pub fn phoneme_encoder_or_bundled(
    dir: Option<&Path>,
    device: &Device,
) -> Result<(Encoder, PhonemeHead)> {
    match dir {
        Some(dir) => Ok((Encoder::load(dir, device)?, PhonemeHead::load(dir)?)),
        None => Ok((encoder_or_bundled(None, device)?, phoneme_head()?)),
    }
}

/// The diffusion model given, or the bundled demo's.
pub fn diffusion_or_bundled(path: Option<&Path>, device: &Device) -> Result<Diffusion> {
    match path {
        Some(path) => Diffusion::load(path, device),
        None => {
            tracing::warn!("no --model given: using the {DIFFUSION_NAME}");
            diffusion(device)
        }
    }
}

/// The wav2vec 2.0 folder given, or the bundled demo encoder.
pub fn encoder_or_bundled(dir: Option<&Path>, device: &Device) -> Result<Encoder> {
    match dir {
        Some(dir) => Encoder::load(dir, device),
        None => {
            tracing::warn!("no --wav2vec2 given: using the {WAV2VEC2_NAME}");
            encoder(device)
        }
    }
}
