//! The two NPHM variants, and [`NphmModel`], the head model any `--nphm` file loads as.
//!
//! Follows [DPHM](https://github.com/tangjiapeng/DPHM) at `d2a48d4`,
//! `src/dphm_tum/models/neural3dmm.py` (`nn3dmm.forward`, backward), and
//! [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/models/reconstruction.py` (`deform_mesh`, forward).
//!
//! Notation of the paper (Sec. 3): the identity network F_id(x; theta_id) gives the canonical SDF,
//! the expression network E(x; theta_id, theta_exp) a deformation. Backward (DPHM style, what
//! FaceTalk used): posed -> canonical, sdf(x) = F_id(x + E(x)). Forward (released NPHM):
//! canonical -> posed, meshes are extracted in canonical space and their vertices moved by E.

use burn::prelude::*;
use facetalk_kernels::activation::{host_values, is_flex};

use crate::anchors::AnchorMlp;
use crate::deformation::DeformationNetwork;
use crate::ensemble::{DenseEnsemble, KnnEnsemble};
use crate::error::{NphmError, Result};
use crate::head::{
    Deformation, EvalOptions, ExpressionState, HeadModel, IdentityState, ModelInfo, MouthGeometry,
    Variant, check_code, check_code_rows, check_points, chunked,
};
use crate::host::{HostPosedSdf, PosedSdfWithGradient};
use crate::parametric::ParametricHead;

/// The identity network of an NPHM variant: the canonical SDF of one chunk of queries.
pub trait IdentityNetwork {
    fn sdf(&self, queries: Tensor<2>, identity: &IdentityState, options: &EvalOptions)
    -> Tensor<1>;

    /// The kNN ensemble, which has a host path ([`HostPosedSdf`]).
    fn as_knn(&self) -> Option<&KnnEnsemble> {
        None
    }
}

impl IdentityNetwork for DenseEnsemble {
    fn sdf(&self, x: Tensor<2>, id: &IdentityState, options: &EvalOptions) -> Tensor<1> {
        let (sdf, weights) = DenseEnsemble::sdf(
            self,
            x,
            &id.code,
            &id.anchors,
            options.member_weight_threshold,
        );
        if !options.forward_eval_quirk {
            return sdf;
        }
        let [p] = sdf.dims();
        let forced = weights.slice(p - 1..p).sum_dim(1).reshape([1]);
        sdf.slice_assign(p - 1..p, forced)
    }
}

impl IdentityNetwork for KnnEnsemble {
    fn sdf(&self, q: Tensor<2>, id: &IdentityState, _: &EvalOptions) -> Tensor<1> {
        KnnEnsemble::sdf(self, q, &id.code, &id.anchors)
    }

    fn as_knn(&self) -> Option<&KnnEnsemble> {
        Some(self)
    }
}

/// An NPHM: anchor MLP, identity network `I` and expression network.
#[derive(Module, Debug)]
pub struct Nphm<I: Module + IdentityNetwork> {
    pub anchor_mlp: AnchorMlp,
    pub identity_net: I,
    pub expression_net: DeformationNetwork,
    #[module(skip)]
    pub info: ModelInfo,
    #[module(skip)]
    pub options: EvalOptions,
    /// Where the mouth is, where the file says (models learned in the parametric head's space).
    #[module(skip)]
    pub mouth: Option<MouthGeometry>,
}

impl<I: Module + IdentityNetwork> Nphm<I> {
    /// The host path where nothing is recorded for autodiff (the tape needs Burn ops).
    fn host_untracked<const D: usize>(
        &self,
        identity: &IdentityState,
        points: &Tensor<2>,
        codes: &Tensor<D>,
    ) -> Result<Option<HostPosedSdf>> {
        let tracked = points.is_tracked()
            || codes.is_tracked()
            || identity.code.is_tracked()
            || identity.anchors.is_tracked();
        if tracked {
            return Ok(None);
        }
        self.host_posed_sdf(identity)
    }

    /// Only backward models define a posed SDF (the forward deformation maps canonical points to
    /// posed ones; inverting it would need an iterative solve).
    fn require_posed_sdf(&self) -> Result<()> {
        match self.info.variant {
            Variant::Backward | Variant::Parametric => Ok(()),
            Variant::Forward => Err(NphmError::Unsupported(
                "forward",
                "a posed SDF (its deformation maps canonical to posed points); use a backward model",
            )),
        }
    }
}

/// Canonical queries `[x + offset, hyper]` from posed points and the expression network's output.
fn canonical_queries(x: Tensor<2>, deformation: Tensor<2>) -> Tensor<2> {
    let [p, w] = deformation.dims();
    let offsets = deformation.clone().slice([0..p, 0..3]);
    Tensor::cat(vec![x + offsets, deformation.slice([0..p, 3..w])], 1)
}

/// The released NPHM (CVPR'23): dense mirrored ensemble + forward deformation.
pub type ForwardNphm = Nphm<DenseEnsemble>;

/// DPHM-style NPHM with backward deformations and hyper coordinates (FaceTalk's head model).
pub type BackwardNphm = Nphm<KnnEnsemble>;

impl<I: Module + IdentityNetwork> HeadModel for Nphm<I> {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    fn mouth(&self) -> Option<MouthGeometry> {
        self.mouth
    }

    fn identity(&self, code: Tensor<1>) -> Result<IdentityState> {
        check_code("identity", &code, self.info.identity_dim)?;
        let anchors = self
            .anchor_mlp
            .forward(code.clone().slice(0..self.info.lat_glob));
        Ok(IdentityState { code, anchors })
    }

    fn expression(&self, identity: &IdentityState, code: Tensor<1>) -> Result<ExpressionState> {
        check_code("expression", &code, self.info.expression_dim)?;
        Ok(ExpressionState {
            condition: self.expression_net.condition(
                identity.code.clone(),
                identity.anchors.clone(),
                code,
            ),
        })
    }

    fn deform(&self, points: Tensor<2>, expression: &ExpressionState) -> Result<Deformation> {
        let p = check_points(&points, 3)?;
        let out = chunked(points, self.options.chunk_points, |x| {
            self.expression_net.forward(x, expression.condition.clone())
        });
        let width = 3 + self.info.n_hyper;
        Ok(Deformation {
            offsets: out.clone().slice([0..p, 0..3]),
            hyper: (self.info.n_hyper > 0).then(|| out.slice([0..p, 3..width])),
        })
    }

    fn canonical_sdf(&self, queries: Tensor<2>, identity: &IdentityState) -> Result<Tensor<1>> {
        check_points(&queries, 3 + self.info.n_hyper)?;
        Ok(chunked(queries, self.options.chunk_points, |q| {
            self.identity_net.sdf(q, identity, &self.options)
        }))
    }

    fn posed_sdf(
        &self,
        points: Tensor<2>,
        identity: &IdentityState,
        expression: &ExpressionState,
    ) -> Result<Tensor<1>> {
        self.require_posed_sdf()?;
        check_points(&points, 3)?;
        if let Some(host) = self.host_untracked(identity, &points, &expression.condition)? {
            let c = self.info.compressed_dim;
            let code = host_values(expression.condition.clone())[c..].to_vec();
            let frame = vec![0; points.dims()[0]];
            let sdf = host
                .evaluate(&host_values(points.clone()), &frame, &code, None)
                .sdf;
            return Ok(Tensor::from_data(
                TensorData::new(sdf, [frame.len()]),
                &points.device(),
            ));
        }
        // One chunk at a time through both networks keeps the memory bounded.
        Ok(chunked(points, self.options.chunk_points, |x| {
            let out = self
                .expression_net
                .forward(x.clone(), expression.condition.clone());
            self.identity_net
                .sdf(canonical_queries(x, out), identity, &self.options)
        }))
    }

    fn posed_sdf_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Tensor<1>> {
        self.require_posed_sdf()?;
        check_points(&points, 3)?;
        check_code_rows(&codes, self.info.expression_dim)?;
        if let Some(host) = self.host_untracked(identity, &points, &codes)? {
            let frame: Vec<u32> = frame
                .into_data()
                .convert::<i64>()
                .try_into_vec::<i64>()
                .expect("i64 after convert")
                .into_iter()
                .map(|f| f as u32)
                .collect();
            let sdf = host
                .evaluate(
                    &host_values(points.clone()),
                    &frame,
                    &host_values(codes),
                    None,
                )
                .sdf;
            return Ok(Tensor::from_data(
                TensorData::new(sdf, [frame.len()]),
                &points.device(),
            ));
        }
        let conditions =
            self.expression_net
                .conditions(identity.code.clone(), identity.anchors.clone(), codes);
        // One chunk at a time through both networks: smaller tensors are also reused by the
        // allocator instead of being mapped fresh (and zeroed by the kernel) every call.
        let [p, _] = points.dims();
        let chunk = self.options.chunk_points.max(1);
        let parts: Vec<Tensor<1>> = (0..p)
            .step_by(chunk)
            .map(|s| {
                let e = (s + chunk).min(p);
                let x = points.clone().slice([s..e, 0..3]);
                let out = self.expression_net.forward_frames(
                    x.clone(),
                    frame.clone().slice(s..e),
                    conditions.clone(),
                );
                self.identity_net
                    .sdf(canonical_queries(x, out), identity, &self.options)
            })
            .collect();
        Ok(Tensor::cat(parts, 0))
    }

    fn host_posed_sdf(&self, identity: &IdentityState) -> Result<Option<HostPosedSdf>> {
        let Some(knn) = self.identity_net.as_knn() else {
            return Ok(None);
        };
        if !self.options.host || !is_flex(&identity.code.device()) {
            return Ok(None);
        }
        self.require_posed_sdf()?;
        let compressed = self
            .expression_net
            .compressed(identity.code.clone(), identity.anchors.clone());
        Ok(Some(HostPosedSdf::new(
            &self.expression_net.mlp,
            knn,
            host_values(compressed),
            &host_values(identity.code.clone()),
            &host_values(identity.anchors.clone()),
            self.options.chunk_points,
        )))
    }
}

/// A head model of either variant, as loaded from a file.
#[derive(Debug)]
pub enum NphmModel {
    Forward(ForwardNphm),
    Backward(BackwardNphm),
    Parametric(ParametricHead),
}

impl NphmModel {
    fn inner(&self) -> &dyn HeadModel {
        match self {
            Self::Forward(m) => m,
            Self::Backward(m) => m,
            Self::Parametric(m) => m,
        }
    }

    pub fn set_options(&mut self, options: EvalOptions) {
        match self {
            Self::Forward(m) => m.options = options,
            Self::Backward(m) => m.options = options,
            Self::Parametric(m) => m.options = options,
        }
    }

    /// The model without autodiff on its parameters (they are constants for fitting: gradients
    /// then flow only to the codes, as `Module::valid`).
    pub fn valid(&self) -> Self {
        match self {
            Self::Forward(m) => Self::Forward(m.valid()),
            Self::Backward(m) => Self::Backward(m.valid()),
            Self::Parametric(m) => Self::Parametric(m.clone()),
        }
    }

    pub fn options(&self) -> EvalOptions {
        match self {
            Self::Forward(m) => m.options,
            Self::Backward(m) => m.options,
            Self::Parametric(m) => m.options,
        }
    }
}

impl HeadModel for NphmModel {
    fn info(&self) -> &ModelInfo {
        self.inner().info()
    }
    fn wants_facial_smoothing(&self) -> bool {
        self.inner().wants_facial_smoothing()
    }
    fn mouth(&self) -> Option<MouthGeometry> {
        self.inner().mouth()
    }
    fn expression_names(&self) -> Option<&'static [&'static str]> {
        self.inner().expression_names()
    }
    fn identity_names(&self) -> Option<&'static [&'static str]> {
        self.inner().identity_names()
    }
    fn expression_regions(&self) -> Vec<(&'static str, std::ops::Range<usize>)> {
        self.inner().expression_regions()
    }
    fn identity(&self, code: Tensor<1>) -> Result<IdentityState> {
        self.inner().identity(code)
    }
    fn expression(&self, identity: &IdentityState, code: Tensor<1>) -> Result<ExpressionState> {
        self.inner().expression(identity, code)
    }
    fn deform(&self, points: Tensor<2>, expression: &ExpressionState) -> Result<Deformation> {
        self.inner().deform(points, expression)
    }
    fn canonical_sdf(&self, queries: Tensor<2>, identity: &IdentityState) -> Result<Tensor<1>> {
        self.inner().canonical_sdf(queries, identity)
    }
    fn posed_sdf(
        &self,
        points: Tensor<2>,
        identity: &IdentityState,
        expression: &ExpressionState,
    ) -> Result<Tensor<1>> {
        self.inner().posed_sdf(points, identity, expression)
    }
    fn posed_sdf_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Tensor<1>> {
        self.inner()
            .posed_sdf_frames(points, frame, identity, codes)
    }
    fn landmark_names(&self) -> &[&'static str] {
        self.inner().landmark_names()
    }
    fn canonical_points_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Option<Tensor<2>>> {
        self.inner()
            .canonical_points_frames(points, frame, identity, codes)
    }
    fn host_posed_sdf(&self, identity: &IdentityState) -> Result<Option<HostPosedSdf>> {
        self.inner().host_posed_sdf(identity)
    }
    fn host_sdf_term(
        &self,
        identity: &IdentityState,
    ) -> Result<Option<Box<dyn PosedSdfWithGradient>>> {
        self.inner().host_sdf_term(identity)
    }
}
