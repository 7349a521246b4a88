//! Element-wise activations as one fused, parallel pass on the CPU.
//!
//! flex evaluates element-wise ops one scalar pass at a time on one thread, and Burn composes
//! activations such as Softplus from several passes; for the MLPs and transformers here that cost
//! as much as their matmuls. When no gradient is being recorded and the tensor lives on the CPU
//! (flex), [`map_fused`] applies a scalar function in one parallel pass over the host copy;
//! otherwise it falls back to the composed Burn version, which autodiff understands.

use burn::prelude::*;
use rayon::prelude::*;

/// Whether `x` may be computed on the host instead of through Burn ops: no gradient is being
/// recorded for it and it lives on the CPU (flex), so a host pass is as good and does not cost
/// a device transfer.
pub fn host_evaluable<const D: usize>(x: &Tensor<D>) -> bool {
    !x.is_tracked() && x.device().inner() == Device::flex()
}

/// `scalar` applied to every element of `x` in one parallel host pass where that is valid
/// ([`host_evaluable`]), `fallback(x)` elsewhere. Both must compute the same function.
pub fn map_fused<const D: usize>(
    x: Tensor<D>,
    scalar: impl Fn(f32) -> f32 + Sync,
    fallback: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<D> {
    if !host_evaluable(&x) {
        return fallback(x);
    }
    let device = x.device();
    let shape = x.shape();
    let mut values = x
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 after convert");
    values.par_chunks_mut(1 << 14).for_each(|chunk| {
        for v in chunk {
            *v = scalar(*v);
        }
    });
    Tensor::from_data(TensorData::new(values, shape), &device)
}

/// Exact (erf) GELU, the activation of wav2vec 2.0: 0.5 x (1 + erf(x / sqrt 2)).
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    map_fused(
        x,
        |v| 0.5 * v * (1.0 + libm::erff(v * std::f32::consts::FRAC_1_SQRT_2)),
        burn::tensor::activation::gelu,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_gelu_equals_burns_on_and_off_the_tape() {
        let dev = Device::flex();
        let xs: Vec<f32> = (0..4001).map(|i| -8.0 + i as f32 * 0.004).collect();
        let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [xs.len()]), &dev);
        let fused: Vec<f32> = gelu(x.clone()).into_data().try_to_vec().unwrap();
        let reference: Vec<f32> = burn::tensor::activation::gelu(x)
            .into_data()
            .try_to_vec()
            .unwrap();
        let max = fused
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(max < 1e-6, "max abs difference {max:e}");
        // On an autodiff tape the Burn version runs, so gradients exist.
        let ad = Device::flex().autodiff();
        let x = Tensor::<1>::from_data(TensorData::new(xs, [4001]), &ad).require_grad();
        let grads = gelu(x.clone()).sum().backward();
        assert!(x.grad(&grads).is_some());
    }
}
