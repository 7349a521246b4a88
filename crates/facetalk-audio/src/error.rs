use std::path::PathBuf;

/// Errors of the audio stage. Each names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    #[error("{path}: cannot open: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable WAV file: {message}")]
    NotWav { path: PathBuf, message: String },
    #[error("{path}: truncated or corrupt sample data: {message}")]
    Truncated { path: PathBuf, message: String },
    #[error("{path}: contains no audio samples")]
    Empty { path: PathBuf },
    #[error(
        "{path}: too short: {samples} samples at 16 kHz, wav2vec 2.0 needs at least {min} (one frame)"
    )]
    TooShort {
        path: PathBuf,
        samples: usize,
        min: usize,
    },
    #[error("resampling {from} Hz -> {to} Hz failed: {message}")]
    Resample { from: u32, to: u32, message: String },
    #[error("{path}: invalid wav2vec 2.0 config: {message}")]
    Config { path: PathBuf, message: String },
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error("invalid request: {0}")]
    Invalid(String),
}

pub type Result<T, E = AudioError> = std::result::Result<T, E>;
