pub mod features;
pub mod fit;
pub mod info;
pub mod isosurface;
pub mod mesh;
pub mod query;
