//! Neural parametric head models (NPHM): the identity network that gives a canonical signed
//! distance field and the expression network that deforms it, in both published variants.
//!
//! - [`BackwardNphm`]: DPHM style, posed -> canonical deformation with hyper coordinates and a
//!   kNN ensemble identity network; FaceTalk's head model. Defines a posed SDF.
//! - [`ForwardNphm`]: the released NPHM (CVPR'23), canonical -> posed deformation and a dense
//!   mirrored ensemble; meshes are extracted once in canonical space, vertices moved per frame.
//!
//! - [`ParametricHead`]: an analytic head with named identity and expression parameters, the
//!   synthetic world's ground truth (docs/synthetic.md).
//!
//! Fitting and meshing use the [`HeadModel`] trait and do not need to know which it is.

pub mod anchors;
pub mod config;
pub mod convert;
pub mod deep_sdf;
pub mod deformation;
pub mod ensemble;
pub mod error;
pub mod head;
pub mod host;
pub mod loader;
pub mod model;
pub mod open;
pub mod parametric;
pub mod save;
pub mod train;

pub use config::Architecture;
pub use error::{NphmError, Result};
pub use head::{
    Deformation, EvalOptions, ExpressionState, HeadModel, IdentityState, ModelInfo, MouthGeometry,
    Variant,
};
pub use host::{HostPosedSdf, PosedSdfGradient, PosedSdfWithGradient};
pub use model::{BackwardNphm, ForwardNphm, NphmModel};
pub use open::load;
pub use parametric::ParametricHead;
