use std::path::PathBuf;

/// Errors of the head-model stage.
#[derive(Debug, thiserror::Error)]
pub enum NphmError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error("{path}: not an NPHM head model: {message}")]
    NotAModel { path: PathBuf, message: String },
    #[error("{path}: invalid `config` metadata: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{what} code has {found} values, the model expects {expected}")]
    CodeLength {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("points must be [P, {expected}], got {found:?}")]
    PointShape { expected: usize, found: Vec<usize> },
    #[error("training: {0}")]
    Training(String),
    #[error("the {0} head model does not define this: {1}")]
    Unsupported(&'static str, &'static str),
}

pub type Result<T, E = NphmError> = std::result::Result<T, E>;
