//! Tensors on disk and in modules: the files every stage reads and writes (safetensors, npy,
//! `torch.save` checkpoints), written atomically; where a model's parameters come from (a
//! checkpoint or a seed); TOML configs; the compute device; the seeded generator of host data.
//!
//! Every stage talks to the others through files; this crate owns how those files are read and
//! written so that each stage can run alone.

pub mod config;
pub mod device;
pub mod error;
pub mod io;
pub mod npy;
pub mod params;
pub mod rng;
pub mod torch;

pub use config::load_toml;
pub use device::DeviceChoice;
pub use error::TensorError;
pub use io::{HostTensor, TensorFile, atomic_write, write_safetensors};
pub use npy::{read_npy, write_npy};
pub use params::{Init, ParamSource};
pub use rng::SeededRng;
