use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a point cloud this reader understands: {message}")]
    Malformed { path: PathBuf, message: String },
    #[error("{path}: no usable points (after dropping non-finite ones)")]
    NoPoints { path: PathBuf },
    #[error("{path}: no .ply or .npy frames with a number in their name")]
    EmptySequence { path: PathBuf },
    #[error("{path}: frames {a} and {b} share frame number {number}")]
    DuplicateFrame {
        path: PathBuf,
        a: String,
        b: String,
        number: u64,
    },
    #[error(transparent)]
    Model(#[from] facetalk_nphm::NphmError),
    #[error("{path}: landmarks: {message}")]
    Landmarks { path: PathBuf, message: String },
    #[error("the head model cannot map landmarks to canonical space (set lambda_landmarks = 0)")]
    NoLandmarkMap,
    #[error("the fit diverged at iteration {iteration} (loss {value}); lower the learning rate")]
    Diverged { iteration: usize, value: f64 },
    #[error("{path}: invalid transform: {message}")]
    Transform { path: PathBuf, message: String },
}
