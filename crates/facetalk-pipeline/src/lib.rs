//! The FaceTalk pipeline as a library: speech and a head identity to a temporally coherent
//! sequence of head meshes (paper Fig. 2).
//!
//! ```no_run
//! use facetalk_pipeline::{AnimateOptions, Animator, Silent};
//! # fn main() -> Result<(), facetalk_pipeline::PipelineError> {
//! let animator = Animator::demo(burn::prelude::Device::flex())?;
//! let identity = facetalk_pipeline::demo::identity();
//! let animation = animator.animate(
//!     "examples/speech.wav".as_ref(),
//!     &identity,
//!     &AnimateOptions::default(),
//!     &Silent,
//! )?;
//! for mesh in animation.frames(0)? {
//!     println!("{} vertices", mesh?.positions.len());
//! }
//! # Ok(()) }
//! ```
//!
//! The `facetalk` command line is a front end of this crate: flags, progress bars, printing.

pub mod animate;
pub mod codes;
pub mod demo;
pub mod encoder_training;
pub mod error;
pub mod fingerprint;
pub mod fitting;
pub mod identity_fitting;
pub mod job;
pub mod meshing;
pub mod models;
pub mod nphm_training;
pub mod preview;
pub mod progress;
pub mod rig;
pub mod sampling;
pub mod source;
pub mod speech;
pub mod stream;
pub mod training;

pub use animate::{AnimateOptions, Animation, Animator, Frames};
pub use codes::{CodeKind, ExpressionSequence, read_code, write_code};
pub use encoder_training::EncoderTrainJob;
pub use error::{Context, PipelineError, Result};
pub use fingerprint::{Claim, Fingerprint};
pub use fitting::FitJob;
pub use identity_fitting::{IdentityFitJob, IdentityReport};
pub use job::{Job, Report};
pub use meshing::{CorrespondenceRun, MeshRun, mesh_frames};
pub use models::{Diffusion, Encoder, Head, ModelPaths, Models};
pub use nphm_training::NphmTrainJob;
pub use preview::write_preview;
pub use progress::{Progress, Silent, Stage};
pub use rig::{ArkitMapping, ArkitRig, LiveLinkCsv};
pub use sampling::SamplerOverrides;
pub use source::Source;
pub use stream::{StreamConfig, StreamFrame, Streamer};
pub use training::TrainJob;
