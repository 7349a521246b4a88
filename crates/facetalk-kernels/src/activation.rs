//! Element-wise activations as one fused, parallel pass on the CPU.
//!
//! flex evaluates element-wise ops one scalar pass at a time on one thread, and Burn composes
//! activations such as Softplus from several passes; for the MLPs and transformers here that cost
//! as much as their matmuls. When no gradient is being recorded and the tensor lives on the CPU
//! (flex), [`map_fused`] applies a kernel in one parallel pass over the host copy;
//! otherwise it falls back to the composed Burn version, which autodiff understands.
//!
//! On an autodiff tape over flex, [`map_fused_differentiable`] computes the value and the
//! slope in the same host pass and records `f(x0) + f'(x0) (x - x0)` with `x0 = x` detached:
//! the exact value and the exact first-order gradient from three cheap taped ops, instead of a
//! composition whose transcendentals run again, one scalar pass each, in the backward pass.

use burn::prelude::*;
use rayon::prelude::*;

use crate::simd_math;

/// Whether `x` may be computed on the host instead of through Burn ops: no gradient is being
/// recorded for it and it lives on the CPU (flex), so a host pass is as good and does not cost
/// a device transfer.
pub fn host_evaluable<const D: usize>(x: &Tensor<D>) -> bool {
    !x.is_tracked() && on_flex(x)
}

/// Whether `x` lives on the CPU backend (flex), with or without autodiff.
fn on_flex<const D: usize>(x: &Tensor<D>) -> bool {
    is_flex(&x.device())
}

/// Whether `device` is the CPU backend (flex), with or without autodiff: host code computes
/// what its tensors would hold.
pub fn is_flex(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}

/// The host values of `x` (a copy, detached from any tape).
pub fn host_values<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 after convert")
}

/// `kernel` applied to the values of `x` in one parallel host pass where that is valid
/// ([`host_evaluable`]): `kernel(values)` replaces each value of a slice by f(value) (a
/// vectorised kernel, [`crate::simd_math`]). `fallback(x)` elsewhere; both compute the same f.
pub fn map_fused<const D: usize>(
    x: Tensor<D>,
    kernel: impl Fn(&mut [f32]) + Sync,
    fallback: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<D> {
    if !host_evaluable(&x) {
        return fallback(x);
    }
    let device = x.device();
    let shape = x.shape();
    let mut values = host_values(x);
    values.par_chunks_mut(CHUNK).for_each(&kernel);
    Tensor::from_data(TensorData::new(values, shape), &device)
}

/// Elements per parallel task of a host pass.
const CHUNK: usize = 1 << 14;

/// [`map_fused`] that stays on the host when a gradient is recorded too: `value(values)` as
/// there (off the tape), and on a tape over flex `value_and_slope(values, slopes)` also writes
/// f'(value) beside each value and the result is `f(x0) + f'(x0) (x - x0)` (module docs).
/// `fallback` serves other devices' tapes.
pub fn map_fused_differentiable<const D: usize>(
    x: Tensor<D>,
    value: impl Fn(&mut [f32]) + Sync,
    value_and_slope: impl Fn(&mut [f32], &mut [f32]) + Sync,
    fallback: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<D> {
    if !x.is_tracked() || !on_flex(&x) {
        return map_fused(x, value, fallback);
    }
    let device = x.device();
    let shape = x.shape();
    let mut values = host_values(x.clone().detach());
    let mut slopes = vec![0.0f32; values.len()];
    values
        .par_chunks_mut(CHUNK)
        .zip(slopes.par_chunks_mut(CHUNK))
        .for_each(|(values, slopes)| value_and_slope(values, slopes));
    let value = Tensor::<D>::from_data(TensorData::new(values, shape.clone()), &device);
    let slope = Tensor::<D>::from_data(TensorData::new(slopes, shape), &device);
    // x - x0 is exactly 0, so the value is f(x0) bit for bit; d/dx is f'(x0).
    value + (x.clone() - x.detach()) * slope
}

/// Exact (erf) GELU, the activation of wav2vec 2.0: 0.5 x (1 + erf(x / sqrt 2)), with its exact
/// derivative Phi(x) + x phi(x) on the tape (Burn's own backward uses the tanh approximation's).
/// On the CPU: one vectorised pass ([`simd_math::gelu`]).
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    map_fused_differentiable(
        x,
        simd_math::gelu,
        simd_math::gelu_with_slope,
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
        // On an autodiff tape: the same values bit for bit, and the exact derivative
        // Phi(x) + x phi(x) (f64 reference) as the gradient.
        let ad = Device::flex().autodiff();
        let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [4001]), &ad).require_grad();
        let taped = gelu(x.clone());
        assert_eq!(
            taped.clone().into_data().try_to_vec::<f32>().unwrap(),
            fused
        );
        let grads = taped.sum().backward();
        let slope: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let max = xs
            .iter()
            .zip(&slope)
            .map(|(&v, &s)| {
                let v = v as f64;
                let exact = 0.5 * (1.0 + libm::erf(v / 2f64.sqrt()))
                    + v * (-0.5 * v * v).exp() / (2.0 * std::f64::consts::PI).sqrt();
                (exact - s as f64).abs()
            })
            .fold(0.0f64, f64::max);
        assert!(max < 1e-6, "gradient: max abs difference {max:e}");
    }

    #[test]
    fn taped_fused_maps_chain_like_burn_ops() {
        // y = sum(w * f(x W)) with f = GELU through the host pass and through Burn's erf GELU
        // written out in ops (exact derivative): the same gradients for x and W.
        let ad = Device::flex().autodiff();
        ad.seed(5);
        let x = Tensor::<2>::random([6, 5], burn::tensor::Distribution::Normal(0.0, 1.0), &ad);
        let w = Tensor::<2>::random([5, 4], burn::tensor::Distribution::Normal(0.0, 1.0), &ad);
        let weights = Tensor::<2>::random([6, 4], burn::tensor::Distribution::Default, &ad);
        let run = |fused: bool| {
            let (x, w) = (x.clone().require_grad(), w.clone().require_grad());
            let h = x.clone().matmul(w.clone());
            let y = if fused {
                gelu(h)
            } else {
                h.clone() * (h.div_scalar(2f32.sqrt()).erf() + 1.0) * 0.5
            };
            let grads = (y * weights.clone()).sum().backward();
            let grad = |t: Tensor<2>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
            (grad(x.grad(&grads).unwrap()), grad(w.grad(&grads).unwrap()))
        };
        let (fused, composed) = (run(true), run(false));
        for (a, b) in [(&fused.0, &composed.0), (&fused.1, &composed.1)] {
            let max = a
                .iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f32::max);
            assert!(max < 1e-5, "max abs difference {max:e}");
        }
    }
}
