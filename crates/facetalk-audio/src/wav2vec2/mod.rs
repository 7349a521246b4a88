//! wav2vec 2.0: the Hugging Face `Wav2Vec2Model`, its loader, and utterance encoding at the
//! animation frame rate.

pub mod augment;
pub mod config;
pub mod encode;
pub mod host;
pub mod interpolate;
pub mod loader;
pub mod model;
pub mod phonemes;
pub mod stream;
pub mod train;

pub use augment::Augmentation;
pub use config::{FeatExtractNorm, Wav2Vec2Config};
pub use encode::{AudioConfig, FrameRate, Wav2Vec2, WindowConfig, frames_in, window_starts};
pub use interpolate::{interpolate_at, interpolate_frames};
pub use model::{Wav2Vec2Model, normalize_waveform};
pub use phonemes::PhonemeHead;
pub use stream::FeatureStream;
pub use train::{
    EncoderRunConfig, EncoderTrainer, EncoderTrainingConfig, FrameAccuracy, LabelledUtterance,
    PhonemeVocab, UNKNOWN_PHONEME, hf_tensors,
};
