use std::path::PathBuf;

/// Errors of the pipeline. Each names the file, the key or the setting it concerns; stage
/// errors keep their own type as the source.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error(transparent)]
    Audio(#[from] facetalk_audio::AudioError),
    #[error(transparent)]
    HeadModel(#[from] facetalk_nphm::NphmError),
    #[error(transparent)]
    Mesh(#[from] facetalk_mesh::MeshError),
    #[error(transparent)]
    Diffusion(#[from] facetalk_diffusion::DiffusionError),
    #[error(transparent)]
    Render(#[from] facetalk_render::RenderError),
    #[error(transparent)]
    Fit(#[from] facetalk_fitting::FitError),
    #[error(transparent)]
    Synth(#[from] facetalk_synth::SynthError),
    #[error(transparent)]
    Eval(#[from] facetalk_eval::EvalError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable fingerprint: {message}")]
    Fingerprint { path: PathBuf, message: String },
    /// The output holds another run's work: refused unless overwriting.
    #[error("{output} {why}: rerun with --overwrite to replace them, or choose another output")]
    Claimed { output: PathBuf, why: String },
    /// Models that were not trained together.
    #[error("{0}")]
    Incompatible(String),
    /// An option no run can use.
    #[error("{0}")]
    Invalid(String),
    #[error("removing the earlier outputs of {path}: {source}")]
    Clear {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("a frame writer panicked")]
    WriterPanicked,
    /// What was being done when `source` happened (the file, the frame).
    #[error("{context}")]
    Context {
        context: String,
        #[source]
        source: Box<PipelineError>,
    },
}

impl PipelineError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// An error and its causes on one line, each cause once (errors often quote their source).
pub fn describe(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cause = c.source();
    }
    out
}

/// `.context(...)` on any stage result: the error keeps its type as the source.
pub trait Context<T> {
    fn context(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: Into<PipelineError>> Context<T> for std::result::Result<T, E> {
    fn context(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| PipelineError::Context {
            context: context(),
            source: Box::new(e.into()),
        })
    }
}
