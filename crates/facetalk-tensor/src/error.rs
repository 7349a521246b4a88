use std::path::PathBuf;

/// Errors of file handling shared by every stage.
#[derive(Debug, thiserror::Error)]
pub enum TensorError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable safetensors file: {message}")]
    Safetensors { path: PathBuf, message: String },
    #[error(
        "{path}: tensor `{key}` has dtype {dtype}, expected a float type (F32, F16, BF16, F64)"
    )]
    Dtype {
        path: PathBuf,
        key: String,
        dtype: String,
    },
    #[error("{path}: no tensor `{key}`")]
    MissingTensor { path: PathBuf, key: String },
    #[error("{path}: tensor `{key}` has shape {found:?}, expected {expected}")]
    Shape {
        path: PathBuf,
        key: String,
        expected: String,
        found: Vec<usize>,
    },
    #[error("{path}: tensor `{key}` value {index} is not finite")]
    NotFinite {
        path: PathBuf,
        key: String,
        index: usize,
    },
    /// Tensors missing, unexpected or of the wrong shape for the model the config describes.
    #[error("{path}: the weights do not fit the model's config:\n{}", .problems.join("\n"))]
    Weights {
        path: PathBuf,
        problems: Vec<String>,
    },
    #[error("{path}: invalid config: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{path}: not a readable PyTorch checkpoint: {message}")]
    Torch { path: PathBuf, message: String },
    #[error("{path}: bad .npy file: {message}")]
    Npy { path: PathBuf, message: String },
    #[error("{path}: bad latent code: {message}")]
    Code { path: PathBuf, message: String },
    #[error("unknown device `{0}` (available: {1})")]
    UnknownDevice(String, String),
    #[error(
        "--device wgpu: no usable graphics adapter ({0}); on a machine without a GPU, Mesa's \
         software Vulkan (Debian package mesa-vulkan-drivers) provides one, or use --device flex"
    )]
    NoAdapter(String),
}

impl TensorError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
