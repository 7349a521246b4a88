use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DiffusionError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Shape(String),
    #[error("invalid diffusion config: {0}")]
    Config(String),
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("{path}: not a facetalk diffusion checkpoint: {message}")]
    Checkpoint { path: PathBuf, message: String },
    #[error("no training data: {0}")]
    NoData(String),
    #[error("{0}")]
    Features(String),
}

impl DiffusionError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
