//! FaceTalk's motion diffusion (paper Sec. 4): a FiLM transformer decoder that denoises
//! sequences of NPHM expression codes conditioned on per-frame audio features, trained with
//! classifier-free guidance on a cosine schedule, sampled with DDPM, DDIM or DPM-Solver++(2M).

pub mod checkpoint;
pub mod config;
pub mod data;
pub mod error;
pub mod host;
pub mod inference;
pub mod model;
pub mod sample;
pub mod schedule;
pub mod train;

pub use checkpoint::{Checkpoint, Normalization};
pub use config::{
    DenoiserConfig, DiffusionConfig, SampleConfig, SamplerKind, ScheduleConfig, TrainConfig,
};
pub use data::{AudioEncoderId, Manifest, ManifestEntry, Sequence, TrainData};
pub use error::DiffusionError;
pub use inference::DiffusionModel;
pub use model::{AudioContext, Denoiser};
pub use schedule::CosineSchedule;
pub use train::{TrainEvent, Trainer, train_run};

pub type Result<T> = std::result::Result<T, DiffusionError>;
