use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error(transparent)]
    Audio(#[from] facetalk_audio::AudioError),
    #[error(transparent)]
    Mesh(#[from] facetalk_mesh::MeshError),
    #[error(transparent)]
    Synth(#[from] facetalk_synth::SynthError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a metrics file of `facetalk evaluate`: {message}")]
    Metrics { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = EvalError> = std::result::Result<T, E>;
