//! Meshes from signed distance fields: grids over the NPHM box, dense and coarse-to-fine
//! evaluation, surface tracking between frames, marching cubes, the paper's facial smoothing
//! weights (Eq. 11-15), OBJ / PLY / point-cache sequences.
//!
//! Grid, evaluation and marching cubes take any batched SDF function (negative inside); only
//! `head` (per-frame meshes of a head model, through the `HeadModel` trait) knows head models.

pub mod correspondence;
pub mod error;
pub mod extract;
pub mod gltf;
pub mod grid;
pub mod head;
pub mod mesh;
pub mod read;
pub mod sampling;
pub mod sequence;
pub mod simplify;
pub mod smoothing;
pub mod tracking;

pub use correspondence::{
    BackwardFrame, CorrespondenceConfig, CorrespondenceStats, CorrespondenceTracker,
};
pub use error::MeshError;
pub use extract::{marching_cubes, marching_cubes_box};
pub use gltf::{read_glb, write_glb};
pub use grid::Grid;
pub use head::{HeadMeshConfig, HeadMesher, Tracking};
pub use mesh::Mesh;
pub use sampling::{NarrowBand, evaluate_dense, evaluate_narrow_band};
pub use sequence::{
    SequenceFiles, SequenceFormat, SequenceReader, SequenceWriter, TRACKING_STATES, clear_sequence,
    sequence_files, write_frame_file,
};
pub use simplify::simplify;
pub use smoothing::FacialSmoothing;
pub use tracking::{crossing_cells, evaluate_tracked};
