//! The head-model interface every model implements (the NPHM variants and the parametric
//! head): identity and expression states, deformation, canonical and posed SDF, what a model
//! is ([`ModelInfo`]), and the input checks they share.

use std::ops::Range;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{NphmError, Result};
use crate::host::{HostPosedSdf, PosedSdfWithGradient};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    Forward,
    Backward,
    /// The analytic head of the synthetic world (`parametric`): posed SDF and forward motion.
    Parametric,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Self::Forward => "forward",
            Self::Backward => "backward",
            Self::Parametric => "parametric",
        }
    }

    /// Whether meshes share one topology (the canonical mesh with moved vertices).
    pub fn constant_topology(self) -> bool {
        match self {
            Self::Forward | Self::Parametric => true,
            Self::Backward => false,
        }
    }
}

/// Evaluation settings that change cost, never results beyond the stated bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalOptions {
    /// Points per network call (bounds memory).
    pub chunk_points: usize,
    /// Forward identity net: skip ensemble members whose normalised blend weight at a point is
    /// below this. The SDF changes by at most (sum of the skipped weights) x max |member SDF|;
    /// 0 evaluates every member everywhere, as the original.
    pub member_weight_threshold: f32,
    /// Forward identity net: reproduce the original eval-mode bug that forces the last point of
    /// every chunk of `chunk_points` to SDF = sum of its blend weights (~ +1, "outside").
    pub forward_eval_quirk: bool,
    /// Fitting's posed SDF and its gradient w.r.t. the codes on host slices where the model has
    /// them (backward NPHMs, [`crate::host`], and the parametric head, by forward mode, on the
    /// CPU); false: through Burn's tape, the reference the host pass is tested against.
    pub host: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            chunk_points: 4096,
            member_weight_threshold: 1e-7,
            forward_eval_quirk: false,
            host: true,
        }
    }
}

/// Everything that depends on the identity code alone, computed once per identity.
#[derive(Debug, Clone)]
pub struct IdentityState {
    pub code: Tensor<1>,
    /// Predicted anchors [n_anchors, 3].
    pub anchors: Tensor<2>,
}

/// The deformation network's conditioning for one (identity, frame): computed once per frame.
#[derive(Debug, Clone)]
pub struct ExpressionState {
    pub condition: Tensor<1>,
}

/// Output of the expression network at a batch of points.
#[derive(Debug, Clone)]
pub struct Deformation {
    /// [P, 3]: backward: posed -> canonical; forward: canonical -> posed.
    pub offsets: Tensor<2>,
    /// [P, n_hyper] hyper coordinates (backward only).
    pub hyper: Option<Tensor<2>>,
}

/// Sizes of a head model, all read from its weights (nothing is assumed to be 1344 / 200).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    pub variant: Variant,
    pub identity_dim: usize,
    pub expression_dim: usize,
    pub n_anchors: usize,
    pub n_symm: usize,
    pub lat_glob: usize,
    pub lat_loc: usize,
    pub id_hidden: usize,
    pub pos_mlp_dim: usize,
    pub compressed_dim: usize,
    pub ex_hidden: usize,
    pub n_hyper: usize,
    /// Backward only: nearest anchors per query and the blend's sigma divisor.
    pub neighbours: Option<usize>,
    pub blend_std: Option<f64>,
    pub identity_params: usize,
    pub expression_params: usize,
    /// Multiply-adds per query: canonical SDF, deformation.
    pub identity_macs: usize,
    pub expression_macs: usize,
}

/// The mouth of a head model in its coordinates: what the mouth-opening metric casts its rays
/// from and where the lip region is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MouthGeometry {
    /// The jaw hinge axis (y, z), parallel to x (the face looks along +z).
    pub hinge: [f32; 2],
    /// The mouth centre, closed pose.
    pub centre: [f32; 3],
    /// One millimetre in model units.
    pub mm: f32,
}

/// What fitting and meshing need of a head model, whatever its variant. Inputs may live on an
/// autodiff device: every output is differentiable w.r.t. the codes (and the points).
pub trait HeadModel {
    fn info(&self) -> &ModelInfo;

    /// Where the mouth is, for lip-sync metrics measured on meshes (`None`: not stated).
    fn mouth(&self) -> Option<MouthGeometry> {
        None
    }

    /// What each entry of the expression code means, where the model names them.
    fn expression_names(&self) -> Option<&'static [&'static str]> {
        None
    }

    /// What each entry of the identity code means, where the model names them.
    fn identity_names(&self) -> Option<&'static [&'static str]> {
        None
    }

    /// Entries of the expression code that move one region of the face (`mouth`,
    /// `upper_face`), for diversity by region; empty where the code is entangled.
    fn expression_regions(&self) -> Vec<(&'static str, Range<usize>)> {
        Vec::new()
    }

    /// Whether meshing damps the deformation away from the face by default (Eq. 11-15): NPHM
    /// deformations leak over the whole head, the parametric head's are local by construction
    /// (and damping them would keep its lips from closing).
    fn wants_facial_smoothing(&self) -> bool {
        true
    }

    /// Anchors and code of an identity; errors when the code has the wrong length.
    fn identity(&self, code: Tensor<1>) -> Result<IdentityState>;

    /// Conditioning of the deformation network for one frame.
    fn expression(&self, identity: &IdentityState, code: Tensor<1>) -> Result<ExpressionState>;

    /// Deformation at `points` [P, 3].
    fn deform(&self, points: Tensor<2>, expression: &ExpressionState) -> Result<Deformation>;

    /// Canonical SDF at `queries` [P, 3 + n_hyper] (negative inside).
    fn canonical_sdf(&self, queries: Tensor<2>, identity: &IdentityState) -> Result<Tensor<1>>;

    /// SDF of the posed head at `points` [P, 3], where the variant defines it (backward:
    /// F_id(x + E(x)); the forward variant would need an iterative inverse).
    fn posed_sdf(
        &self,
        points: Tensor<2>,
        identity: &IdentityState,
        expression: &ExpressionState,
    ) -> Result<Tensor<1>>;

    /// Posed SDF of the points of several frames in one call: point p belongs to frame
    /// `frame[p]`, whose expression code is row `frame[p]` of `codes` [W, d_exp] (fitting
    /// optimises a window of frames together).
    fn posed_sdf_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Tensor<1>>;

    /// Names of the landmarks that lead the identity's anchors (`anchors[..names.len()]`), to
    /// which a capture's detected landmarks are matched by name; empty where the model names
    /// none.
    fn landmark_names(&self) -> &[&'static str] {
        &[]
    }

    /// Canonical positions of posed `points` [P, 3], point p under row `frame[p]` of `codes`
    /// (the backward deformation), for fitting's landmark term; `None` where the model has no
    /// such map or names no landmarks.
    fn canonical_points_frames(
        &self,
        _points: Tensor<2>,
        _frame: Tensor<1, Int>,
        _identity: &IdentityState,
        _codes: Tensor<2>,
    ) -> Result<Option<Tensor<2>>> {
        Ok(None)
    }

    /// The backward NPHM of `identity` on host slices (posed SDF with its code gradient,
    /// deformation, canonical SDF), where the model is one and lives on the CPU; `None`: use
    /// Burn ops.
    fn host_posed_sdf(&self, _identity: &IdentityState) -> Result<Option<HostPosedSdf>> {
        Ok(None)
    }

    /// Fitting's SDF term for `identity` on host slices, where the model has one and lives on
    /// the CPU (fitting's hot loop); `None`: use the tape.
    fn host_sdf_term(
        &self,
        identity: &IdentityState,
    ) -> Result<Option<Box<dyn PosedSdfWithGradient>>> {
        Ok(self
            .host_posed_sdf(identity)?
            .map(|h| Box::new(h) as Box<dyn PosedSdfWithGradient>))
    }
}

pub(crate) fn check_code(what: &'static str, code: &Tensor<1>, expected: usize) -> Result<()> {
    let found = code.dims()[0];
    if found != expected {
        return Err(NphmError::CodeLength {
            what,
            expected,
            found,
        });
    }
    Ok(())
}

/// Expression codes [W, d] of `expected` values each.
pub(crate) fn check_code_rows(codes: &Tensor<2>, expected: usize) -> Result<()> {
    let [_, found] = codes.dims();
    if found != expected {
        return Err(NphmError::CodeLength {
            what: "expression",
            expected,
            found,
        });
    }
    Ok(())
}

pub(crate) fn check_points(points: &Tensor<2>, expected: usize) -> Result<usize> {
    let [p, d] = points.dims();
    if d != expected {
        return Err(NphmError::PointShape {
            expected,
            found: vec![p, d],
        });
    }
    Ok(p)
}

/// Applies `f` to chunks of `chunk` rows and concatenates the results.
pub(crate) fn chunked<const D: usize>(
    points: Tensor<2>,
    chunk: usize,
    f: impl Fn(Tensor<2>) -> Tensor<D>,
) -> Tensor<D> {
    let [p, d] = points.dims();
    let chunk = chunk.max(1);
    if p <= chunk {
        return f(points);
    }
    let parts: Vec<Tensor<D>> = (0..p)
        .step_by(chunk)
        .map(|s| f(points.clone().slice([s..(s + chunk).min(p), 0..d])))
        .collect();
    Tensor::cat(parts, 0)
}
