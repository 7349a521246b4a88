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
use burn::nn::PaddingConfig1d;
use burn::nn::conv::Conv1d;
use burn::prelude::*;

use crate::activation::{host_evaluable, host_values};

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

/// [`Conv1d`] (no padding, dilation 1, one group) as one matrix product per kernel tap on the
/// host: out [C_out, T_out] += W[:, :, j] x X_j with X_j[c, t] = x[c, j + stride t], a strided
/// view of the input, so nothing is copied into columns. flex's tiled im2col ran wav2vec 2.0's
/// feature encoder (512 channels, kernel 3, stride 2) at half the gemm rate of one large product.
/// Other configurations, tapes and devices use [`Conv1d::forward`].
pub trait Conv1dTaps {
    /// `x` [B, C_in, T] -> [B, C_out, T_out].
    fn forward_taps(&self, x: Tensor<3>) -> Tensor<3>;
}

impl Conv1dTaps for Conv1d {
    fn forward_taps(&self, x: Tensor<3>) -> Tensor<3> {
        let [batch, c_in, t_in] = x.dims();
        let unpadded = matches!(
            self.padding,
            PaddingConfig1d::Valid | PaddingConfig1d::Explicit(0, 0)
        );
        let weight = self.weight.val();
        let plain = unpadded && self.groups == 1 && self.dilation == 1;
        if !plain || t_in < self.kernel_size || !host_evaluable(&x) || !host_evaluable(&weight) {
            return self.forward(x);
        }
        let (k, stride, c_out) = (self.kernel_size, self.stride, weight.dims()[0]);
        let t_out = (t_in - k) / stride + 1;
        let device = x.device();
        let (x, w) = (host_values(x), host_values(weight));
        let mut out = vec![0.0f32; batch * c_out * t_out];
        for (xb, ob) in x
            .chunks_exact(c_in * t_in)
            .zip(out.chunks_exact_mut(c_out * t_out))
        {
            for tap in 0..k {
                // SAFETY: the strided views stay inside `w` ([C_out, C_in, k]), `xb`
                // ([C_in, T], tap + stride (T_out - 1) < T) and `ob` ([C_out, T_out]).
                unsafe {
                    gemm::gemm(
                        c_out,
                        t_out,
                        c_in,
                        ob.as_mut_ptr(),
                        1,
                        t_out as isize,
                        tap > 0,
                        w.as_ptr().add(tap),
                        k as isize,
                        (c_in * k) as isize,
                        xb.as_ptr().add(tap),
                        stride as isize,
                        t_in as isize,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::Rayon(0),
                    );
                }
            }
        }
        let out = Tensor::<3>::from_data(TensorData::new(out, [batch, c_out, t_out]), &device);
        match &self.bias {
            Some(bias) => out + bias.val().reshape([1, c_out, 1]),
            None => out,
        }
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

    #[test]
    fn conv_taps_equal_burns_conv1d() {
        use burn::nn::conv::Conv1dConfig;
        let dev = Device::flex();
        dev.seed(4);
        for (c_in, c_out, k, stride, bias, t) in [
            (1, 6, 10, 5, false, 203),
            (5, 7, 3, 2, true, 64),
            (4, 3, 2, 2, false, 9),
        ] {
            let conv = Conv1dConfig::new(c_in, c_out, k)
                .with_stride(stride)
                .with_bias(bias)
                .with_padding(PaddingConfig1d::Valid)
                .init(&dev);
            let x = Tensor::<3>::random([2, c_in, t], Distribution::Normal(0.0, 1.0), &dev);
            let expected = conv.forward(x.clone());
            let ours = conv.forward_taps(x);
            assert_eq!(ours.dims(), expected.dims());
            let max: f32 = (ours - expected).abs().max().into_scalar();
            assert!(max < 1e-5, "c_in {c_in}, k {k}: max difference {max}");
        }
    }
}
