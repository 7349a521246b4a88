//! Layers applied the way the CPU backend runs them fastest.
//!
//! Burn's `Linear` on a [B, N, in] input broadcasts its [in, out] weight over B: the forward is
//! B products of [N, in] x [in, out], and autodiff's weight gradient is B products of
//! [in, N] x [N, out] (a short inner dimension, each operand copied to make it contiguous)
//! summed over B. Flattening the leading dimensions into rows makes both one gemm of the full
//! size: a FF layer's forward + backward at batch 32 x 48 frames takes 4x less time
//! (docs/benchmarks.md, "Linear layers as one product"). Every output row is still the
//! same dot products of the same values.

use burn::nn::Linear;
use burn::prelude::*;

/// [`Linear`] over the last dimension of an input of any rank, as one [rows, in] x [in, out]
/// product.
pub trait LinearRows {
    /// `x` [.., in] -> [.., out], the leading dimensions flattened into rows and restored.
    fn forward_rows<const D: usize>(&self, x: Tensor<D>) -> Tensor<D>;
}

impl LinearRows for Linear {
    fn forward_rows<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        if D <= 2 {
            return self.forward(x);
        }
        let mut dims = x.dims();
        let rows = dims[..D - 1].iter().product::<usize>();
        let y = self.forward(x.reshape([rows, dims[D - 1]]));
        dims[D - 1] = y.dims()[1];
        y.reshape(dims)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::Distribution;

    #[test]
    fn rows_equal_the_broadcast_linear_with_the_same_gradients() {
        let dev = Device::flex().autodiff();
        let linear = LinearConfig::new(24, 40).init(&dev);
        let x = Tensor::<3>::random([3, 7, 24], Distribution::Normal(0.0, 1.0), &dev);
        let target = Tensor::<3>::random([3, 7, 40], Distribution::Normal(0.0, 1.0), &dev);
        let run = |rows: bool| {
            let x = x.clone().require_grad();
            let y = if rows {
                linear.forward_rows(x.clone())
            } else {
                linear.forward(x.clone())
            };
            assert_eq!(y.dims(), [3, 7, 40]);
            let grads = (y.clone() * target.clone()).sum().backward();
            let values = |t: TensorData| t.try_to_vec::<f32>().unwrap();
            let bias = linear.bias.as_ref().unwrap();
            (
                values(y.detach().into_data()),
                values(x.grad(&grads).unwrap().into_data()),
                values(linear.weight.grad(&grads).unwrap().into_data()),
                values(bias.grad(&grads).unwrap().into_data()),
            )
        };
        let (broadcast, rows) = (run(false), run(true));
        let close = |a: &[f32], b: &[f32], what: &str| {
            assert_eq!(a.len(), b.len());
            let max = a
                .iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max);
            assert!(max < 1e-5, "{what}: max abs difference {max:e}");
        };
        close(&broadcast.0, &rows.0, "output");
        close(&broadcast.1, &rows.1, "input gradient");
        close(&broadcast.2, &rows.2, "weight gradient");
        close(&broadcast.3, &rows.3, "bias gradient");
        // Two-dimensional inputs take the plain path.
        let flat = Tensor::<2>::random([5, 24], Distribution::Normal(0.0, 1.0), &dev);
        assert_eq!(linear.forward_rows(flat).dims(), [5, 40]);
    }
}
