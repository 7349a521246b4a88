//! One module per subcommand; what several of them run is in `facetalk_pipeline`, and the flags
//! they share are in `crate::args`, so no command imports another.

pub mod align;
pub mod animate;
pub mod convert_nphm;
pub mod evaluate;
pub mod features;
pub mod fit;
pub mod fit_identity;
pub mod info;
pub mod isosurface;
pub mod mesh;
pub mod query;
pub mod render;
pub mod sample;
pub mod stream;
pub mod synth;
pub mod train;
pub mod train_encoder;
pub mod train_nphm;
