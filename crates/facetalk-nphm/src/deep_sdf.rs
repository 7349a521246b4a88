//! The DeepSDF-style MLP every NPHM network is built from, and its activation.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::softplus;

/// Softplus with beta = 100 and torch's threshold 20 (x where 100x > 20), the activation of
/// every NPHM MLP. Burn's version clamps the unused branch, so gradients stay finite.
pub fn softplus100<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    softplus(x, 100.0)
}

/// Linear layers with Softplus(100) between them (none after the last) and an optional skip:
/// before layer `skip`, `h = [h, input] / sqrt(2)`.
///
/// Both NPHM skip styles are this computation; they differ only in layer shapes: the "legacy"
/// skip (NPHM forward) shrinks the layer before the skip to `hidden - d_in` outputs, the
/// "append" skip (DPHM) widens the layer after it to `hidden + d_in` inputs.
#[derive(Module, Debug)]
pub struct DeepSdf {
    pub layers: Vec<Linear>,
    #[module(skip)]
    pub skip: Option<usize>,
}

impl DeepSdf {
    pub fn forward(&self, input: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut h = input.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            if self.skip == Some(i) {
                h = Tensor::cat(vec![h, input.clone()], 1) / std::f64::consts::SQRT_2;
            }
            h = layer.forward(h);
            if i < last {
                h = softplus100(h);
            }
        }
        h
    }

    pub fn d_in(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    pub fn d_out(&self) -> usize {
        self.layers[self.layers.len() - 1].weight.dims()[1]
    }

    pub fn num_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| {
                let [i, o] = l.weight.dims();
                i * o + l.bias.as_ref().map_or(0, |_| o)
            })
            .sum()
    }

    /// Multiply-adds per input row.
    pub fn macs(&self) -> usize {
        self.layers
            .iter()
            .map(|l| {
                let [i, o] = l.weight.dims();
                i * o
            })
            .sum()
    }
}
