//! Meshes from signed distance fields: grids over the NPHM box, dense and coarse-to-fine
//! evaluation, surface tracking between frames, marching cubes, the paper's facial smoothing
//! weights (Eq. 11-15), OBJ / PLY output.
//!
//! The SDF is any batched function of points (negative inside), so this crate knows nothing of
//! the head models; the CLI connects them.

pub mod error;
pub mod extract;
pub mod grid;
pub mod head;
pub mod mesh;
pub mod metrics;
pub mod read;
pub mod sampling;
pub mod sequence;
pub mod smoothing;
pub mod tracking;

pub use error::MeshError;
pub use extract::marching_cubes;
pub use grid::Grid;
pub use head::{HeadMeshConfig, HeadMesher};
pub use mesh::Mesh;
pub use sampling::{NarrowBand, evaluate_dense, evaluate_narrow_band};
pub use sequence::{SequenceFiles, SequenceFormat, SequenceWriter, sequence_files};
pub use smoothing::FacialSmoothing;
pub use tracking::{crossing_cells, evaluate_tracked};
