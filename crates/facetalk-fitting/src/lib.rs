//! Fitting expression codes to point-cloud sequences (paper Sec. 5), and identity codes to
//! scans of a new person (`identity`).
//!
//! Reading a sequence folder (per-frame `.ply` or `.npy` point clouds, ordered by the frame
//! number in the file name, optionally moved into NPHM units by a similarity) and the
//! sliding-window optimisation of the expression codes with the identity fixed, against the
//! points and, where a sequence has them, its detected landmarks.

pub mod error;
pub mod fit;
pub mod identity;
pub mod landmarks;
pub mod pointcloud;

pub use error::FitError;
pub use fit::{FitConfig, FitState, fit_sequence};
pub use identity::{IdentityFit, IdentityFitConfig, fit_identity};
pub use landmarks::{LandmarkTargets, Landmarks};
pub use pointcloud::{Frame, Similarity, read_frame, read_sequence};
