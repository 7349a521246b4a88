//! The expression (deformation) network: compressor + DeepSDF MLP (paper's E, Sec. 3).
//!
//! Follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/models/deepSDF.py` (`DeformationNetwork`, forward), and
//! [DPHM](https://github.com/tangjiapeng/DPHM) at `d2a48d4`, `src/dphm_tum/models/deformations.py`
//! (backward).

use burn::nn::Linear;
use burn::prelude::*;

use crate::deep_sdf::DeepSdf;

#[derive(Module, Debug)]
pub struct DeformationNetwork {
    /// [z_id, flattened predicted anchors] -> compressed identity (no activation).
    pub compressor: Linear,
    pub mlp: DeepSdf,
}

impl DeformationNetwork {
    pub fn compressed_dim(&self) -> usize {
        self.compressor.weight.dims()[1]
    }

    pub fn expression_dim(&self) -> usize {
        self.mlp.d_in() - 3 - self.compressed_dim()
    }

    /// Offset (3) plus hyper coordinates (n_hyper).
    pub fn out_dim(&self) -> usize {
        self.mlp.d_out()
    }

    /// Conditioning of one (identity, frame): [compressor([z_id, anchors]), z_exp].
    pub fn condition(
        &self,
        id_code: Tensor<1>,
        anchors: Tensor<2>,
        expression: Tensor<1>,
    ) -> Tensor<1> {
        self.conditions(id_code, anchors, expression.unsqueeze_dim::<2>(0))
            .squeeze_dim::<1>(0)
    }

    /// Conditioning of several frames at once: codes [W, d_exp] -> [W, C].
    pub fn conditions(
        &self,
        id_code: Tensor<1>,
        anchors: Tensor<2>,
        codes: Tensor<2>,
    ) -> Tensor<2> {
        let [w, _] = codes.dims();
        let compressed = self.compressed(id_code, anchors).unsqueeze_dim::<2>(0);
        let c = compressed.dims()[1];
        Tensor::cat(vec![compressed.expand([w, c]), codes], 1)
    }

    /// The identity's part of every condition: compressor([z_id, flattened anchors]).
    pub fn compressed(&self, id_code: Tensor<1>, anchors: Tensor<2>) -> Tensor<1> {
        let [n, _] = anchors.dims();
        let input = Tensor::cat(vec![id_code, anchors.reshape([n * 3])], 0).unsqueeze_dim::<2>(0);
        self.compressor.forward(input).squeeze_dim::<1>(0)
    }

    /// Points of several frames in one call: points [P, 3], `frame` [P] (row of `conditions`
    /// [W, C] for each point) -> [P, out_dim].
    pub fn forward_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        conditions: Tensor<2>,
    ) -> Tensor<2> {
        let constants = self.mlp.latent_constants(conditions, true).gather(frame);
        self.mlp.forward_factored(points, &constants)
    }

    /// points [P, 3], condition [C] -> [P, out_dim]: the MLP on `[x, condition]`. The
    /// condition is the same for every point, so its share of the first and the skip layer is
    /// computed once ([`DeepSdf::forward_factored`]).
    pub fn forward(&self, points: Tensor<2>, condition: Tensor<1>) -> Tensor<2> {
        let constants = self
            .mlp
            .latent_constants(condition.unsqueeze_dim::<2>(0), true);
        self.mlp.forward_factored(points, &constants)
    }

    pub fn num_params(&self) -> usize {
        let [i, o] = self.compressor.weight.dims();
        i * o + o + self.mlp.num_params()
    }
}
