//! Fitting expression codes to point-cloud sequences (paper Sec. 5).
//!
//! So far: reading a sequence folder (per-frame `.ply` or `.npy` point clouds, ordered by the
//! frame number in the file name) and an optional similarity transform into NPHM units. The
//! sliding-window optimisation follows.

pub mod error;
pub mod pointcloud;

pub use error::FitError;
pub use pointcloud::{Frame, Similarity, read_frame, read_sequence};
