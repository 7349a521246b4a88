//! How long work reports how far it is: the library counts, a front end draws (the CLI's
//! progress bars, a GUI, nothing).

/// A stage of the pipeline that reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Encoding speech, in chunks of audio.
    Encode,
    /// Denoising steps.
    Sample,
    /// Frames meshed and written (frames already on disk count as done).
    Mesh,
    /// Frames drawn for a preview.
    Preview,
    /// Iterations of an expression fit, over a sequence's windows.
    Fit,
    /// Training steps.
    Train,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Encode => "encoding",
            Self::Sample => "sampling",
            Self::Mesh => "meshing",
            Self::Preview => "preview",
            Self::Fit => "fitting",
            Self::Train => "training",
        }
    }

    /// What the stage counts.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Encode => "chunks",
            Self::Sample => "steps",
            Self::Mesh | Self::Preview => "frames",
            Self::Fit => "iterations",
            Self::Train => "steps",
        }
    }
}

/// Receives progress; called from worker threads too, so it is `Sync`.
pub trait Progress: Sync {
    /// `done` of `total` units of `stage` are finished.
    fn update(&self, stage: Stage, done: usize, total: usize);
    /// What `stage` is working on now (a sequence, its loss).
    fn message(&self, _stage: Stage, _text: &str) {}
    /// `stage` is over (its display can be cleared).
    fn finish(&self, _stage: Stage) {}
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {
    fn update(&self, _: Stage, _: usize, _: usize) {}
}
