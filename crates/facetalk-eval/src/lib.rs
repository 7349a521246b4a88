//! Measuring FaceTalk animations (docs/evaluation.md): the mouth opening on meshes of any head
//! model that states its mouth ([`mouth`]), lip sync against a truth and phoneme timings per
//! clip ([`lipsync`]), the diversity of samples for one audio (paper Eq. 20, [`diversity`]),
//! fitted codes against true ones ([`codes`]), surfaces against surfaces (Chamfer
//! distance, normal consistency: [`surface`]), an encoder's phoneme frame accuracy
//! ([`encoder`]), forced-aligned timings against true ones ([`alignment`]), and the summary
//! of a folder of measured clips ([`summary`]).

pub mod alignment;
pub mod codes;
pub mod diversity;
pub mod encoder;
pub mod error;
pub mod lipsync;
pub mod mouth;
pub mod summary;
pub mod surface;

pub use alignment::{BoundaryErrors, boundary_errors_ms, matched_errors_ms, quantile};
pub use codes::CodeError;
pub use diversity::{diversity, relative_diversity};
pub use encoder::{FrameAccuracy, frame_accuracy};
pub use error::{EvalError, Result};
pub use lipsync::{ClipMetrics, bilabials, closed_at, vertex_diversity_by_region};
pub use mouth::{
    MouthWindow, jitter, lip_vertex_error_mm, lip_vertices, mouth_opening_mm, pearson,
};
pub use summary::{ClipSummary, Summary};
pub use surface::{Chamfer, chamfer};
