//! The DeepSDF-style MLP every NPHM network is built from, and its activation.
//!
//! Follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/models/deepSDF.py`.

use burn::nn::Linear;
use burn::prelude::*;
use facetalk_kernels::activation::map_fused_differentiable;
use facetalk_kernels::simd_math;

/// Softplus with beta = 100 and torch's threshold 20 (x where 100x > 20), the activation of
/// every NPHM MLP.
///
/// On the CPU it runs as one fused, vectorised parallel pass ([`simd_math::softplus100`]), on
/// an autodiff tape too ([`map_fused_differentiable`]): Burn's composition (7
/// element-wise passes, single-threaded transcendentals, run again in the backward pass) cost
/// three times the matmuls of the same MLP. Other devices use the composed version below.
pub fn softplus100<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    map_fused_differentiable(
        x,
        simd_math::softplus100,
        simd_math::softplus100_with_slope,
        softplus100_composed,
    )
}

/// Softplus(100) from Burn ops for the autodiff tape: Burn's composition (x where 100x > 20,
/// the unused branch clamped so its gradient stays finite) with ln(1 + .) for log1p: glibc's
/// `log1pf` was a fifth of a fitting iteration. Where e^100x < 6e-8 the value rounds to 0
/// (absolute error below 6e-10); the gradient, e^z / (1 + e^z) through the tape, stays exact.
fn softplus100_composed<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let z = x.clone().mul_scalar(100.0);
    let linear = z.clone().greater_elem(20.0);
    let curved = z
        .mask_fill(linear.clone(), 20.0)
        .exp()
        .add_scalar(1.0)
        .log()
        .div_scalar(100.0);
    curved.mask_where(linear, x)
}

/// What [`DeepSdf::forward_factored`] needs of the latent part of the input.
#[derive(Debug, Clone)]
pub struct LatentConstants {
    /// latent x W0_latent + b0: [rows, H] (or [1, H], broadcast).
    pub first: Tensor<2>,
    /// latent x W_skip_latent / sqrt(2) + b_skip, when the MLP has a skip.
    pub skip: Option<Tensor<2>>,
    /// Input order: `[coords, latent]` (NPHM forward, deformation) or `[latent, coords]` (kNN).
    pub coords_first: bool,
}

impl LatentConstants {
    /// The constants of each row's latent: `rows` indexes the latent rows.
    pub fn gather(&self, rows: Tensor<1, Int>) -> Self {
        Self {
            first: self.first.clone().select(0, rows.clone()),
            skip: self.skip.as_ref().map(|s| s.clone().select(0, rows)),
            coords_first: self.coords_first,
        }
    }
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

    /// The same MLP for inputs `[coords, latent]` (or `[latent, coords]`) whose latent part is
    /// shared by many rows: the latent's share of the first layer and of the skip layer is
    /// computed once per latent row (`latent_constants`) and gathered, so each row only pays for
    /// its few coordinate columns there. Equal to `forward` up to float rounding.
    pub fn forward_factored(&self, coords: Tensor<2>, constants: &LatentConstants) -> Tensor<2> {
        let dc = coords.dims()[1];
        let last = self.layers.len() - 1;
        let (w0, _) = self.split_rows(0, 0, dc, constants.coords_first);
        let mut h = softplus100(coords.clone().matmul(w0) + constants.first.clone());
        for (i, layer) in self.layers.iter().enumerate().skip(1) {
            h = match (&constants.skip, self.skip == Some(i)) {
                (Some(skip), true) => {
                    let h_in = h.dims()[1];
                    let (wc, _) = self.split_rows(i, h_in, dc, constants.coords_first);
                    let wh = layer.weight.val().slice(0..h_in);
                    (h.matmul(wh) + coords.clone().matmul(wc)) / std::f64::consts::SQRT_2
                        + skip.clone()
                }
                _ => layer.forward(h),
            };
            if i < last {
                h = softplus100(h);
            }
        }
        h
    }

    /// Per-latent-row constants for [`Self::forward_factored`] from `latent` [R, d_latent]
    /// (R rows, or one row shared by all).
    pub fn latent_constants(&self, latent: Tensor<2>, coords_first: bool) -> LatentConstants {
        let dl = latent.dims()[1];
        let dc = self.d_in() - dl;
        let bias = |i: usize| {
            self.layers[i]
                .bias
                .as_ref()
                .map(|b| b.val().unsqueeze_dim::<2>(0))
                .expect("NPHM layers have biases")
        };
        let (_, w0l) = self.split_rows(0, 0, dc, coords_first);
        let first = latent.clone().matmul(w0l) + bias(0);
        let skip = self.skip.map(|s| {
            let h_in = self.layers[s].weight.dims()[0] - self.d_in();
            let (_, wl) = self.split_rows(s, h_in, dc, coords_first);
            // Only the latent columns: split_rows returns (coordinate rows, the rest).
            let [rows, _] = wl.dims();
            let wl = wl.slice(rows - dl..rows);
            latent.matmul(wl) / std::f64::consts::SQRT_2 + bias(s)
        });
        LatentConstants {
            first,
            skip,
            coords_first,
        }
    }

    /// Rows of layer `i`'s weight [in, out] whose input is `[h (h_in), inp]`: returns the rows
    /// of the `dc` coordinate columns of `inp`, and the remaining rows (h then latent, or latent).
    fn split_rows(
        &self,
        i: usize,
        h_in: usize,
        dc: usize,
        coords_first: bool,
    ) -> (Tensor<2>, Tensor<2>) {
        let w = self.layers[i].weight.val();
        let [rows, _] = w.dims();
        let d_in = rows - h_in;
        let (c0, c1) = if coords_first {
            (h_in, h_in + dc)
        } else {
            (rows - dc, rows)
        };
        let coords = w.clone().slice(c0..c1);
        let rest = if h_in == 0 {
            if coords_first {
                w.slice(dc..rows)
            } else {
                w.slice(0..d_in - dc)
            }
        } else {
            let h = w.clone().slice(0..h_in);
            let latent = if coords_first {
                w.slice(h_in + dc..rows)
            } else {
                w.slice(h_in..rows - dc)
            };
            Tensor::cat(vec![h, latent], 0)
        };
        (coords, rest)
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
