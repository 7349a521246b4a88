//! Shared vocabulary of the facetalk pipeline: tensor files, atomic output, device choice.
//!
//! Every stage talks to the others through files; this crate owns how those files are read and
//! written so that each stage can run alone.

pub mod activation;
pub mod alloc;
pub mod attention;
pub mod bf16;
pub mod config;
pub mod device;
pub mod error;
pub mod host;
pub mod io;
pub mod named;
pub mod nn;
pub mod npy;
pub mod optim;
pub mod params;
pub mod product;
pub mod rng;
pub mod simd_math;
pub mod timing;
pub mod torch;
pub mod windows;

pub use bf16::Precision;
pub use config::load_toml;
pub use device::DeviceChoice;
pub use error::CoreError;
pub use io::{HostTensor, TensorFile, atomic_write, write_safetensors};
pub use named::{assign_params, named_grads, named_params};
pub use nn::LinearRows;
pub use npy::{read_npy, write_npy};
pub use optim::Adam;
pub use params::{Init, ParamSource};
pub use rng::SeededRng;
pub use windows::window_starts;
