//! The audio stage: WAV decoding and resampling to 16 kHz, and the wav2vec 2.0 encoder that
//! turns speech into one feature vector per animation frame.

pub mod align;
pub mod error;
pub mod pcm;
pub mod wav;
pub mod wav2vec2;

pub use error::{AudioError, Result};
pub use pcm::PcmStream;
pub use wav::{MIN_SAMPLES_16K, WAV2VEC2_RATE, Waveform, decode_wav, load_wav_16k, resample};
pub use wav2vec2::{AudioConfig, FrameRate, Wav2Vec2, Wav2Vec2Config, WindowConfig};
