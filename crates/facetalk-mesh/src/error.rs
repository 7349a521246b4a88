use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error("grid values: expected {expected} = {res}^3, found {found}")]
    GridSize {
        expected: usize,
        res: usize,
        found: usize,
    },
    #[error("{path}: grid must be [X, Y, Z] with 2 to 1600 points per axis, found {found:?}")]
    GridShape { path: PathBuf, found: Vec<usize> },
    #[error("invalid grid: {0}")]
    InvalidGrid(String),
    #[error(transparent)]
    Model(#[from] facetalk_nphm::NphmError),
    #[error("{path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error("marching cubes failed: {0}")]
    MarchingCubes(String),
}
