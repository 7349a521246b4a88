use std::path::PathBuf;

/// Errors of the synthetic world.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error(transparent)]
    Model(#[from] facetalk_nphm::NphmError),
    #[error(transparent)]
    Mesh(#[from] facetalk_mesh::MeshError),
    #[error(
        "libespeak-ng could not be loaded ({0}); install the Debian packages espeak-ng and libespeak-ng1"
    )]
    EspeakMissing(String),
    #[error("espeak-ng: {0}")]
    Espeak(String),
    #[error(
        "espeak-ng has no voice `{0}` (`espeak-ng --voices` lists them; the name is the voice file's: en, en-us, en-gb-scotland, fr, it, ...)"
    )]
    UnknownVoice(String),
    #[error("espeak-ng produced no speech for the sentence {0:?}")]
    Unspeakable(String),
    #[error("{path}: {message}")]
    Corpus { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

pub type Result<T, E = SynthError> = std::result::Result<T, E>;
