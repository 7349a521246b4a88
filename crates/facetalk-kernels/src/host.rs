//! Layers on host slices, for models whose whole forward pass (the denoiser while sampling)
//! or whole training step (the denoiser's, with these backward passes) runs on the CPU without
//! Burn ops.
//!
//! At the sizes of these models (a few hundred rows, width 256-1024) a Burn op costs about as
//! much around its matrix product as in it: a fresh output buffer per op (flex copies it once
//! more to align it), a broadcast pass for the bias, a rayon hand-off per element-wise op. Here
//! a linear layer is one gemm accumulated onto its bias, in a buffer the caller reuses, and the
//! caller decides which thread runs what.

use std::sync::Arc;

use burn::nn::{LayerNorm, Linear};

use crate::activation::host_values;
use crate::bf16::{Bf16Weight, Precision};
pub use crate::product::Parallelism;
use crate::product::{View, check_strided, product};

/// A [`Linear`] layer's weight [in, out] (Burn's layout, row-major) and bias on the host.
#[derive(Debug, Clone)]
pub struct HostLinear {
    inputs: usize,
    outputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
    /// The weight in bfloat16, when the forward pass runs in that precision (frozen layers).
    bf16: Option<Arc<Bf16Weight>>,
}

impl HostLinear {
    /// A layer from its weight [in, out] row-major and bias [out] (None: zero).
    pub fn new(inputs: usize, outputs: usize, weight: Vec<f32>, bias: Option<Vec<f32>>) -> Self {
        assert_eq!(
            weight.len(),
            inputs * outputs,
            "weight [{inputs}, {outputs}]"
        );
        let bias = bias.unwrap_or_else(|| vec![0.0; outputs]);
        assert_eq!(bias.len(), outputs, "bias [{outputs}]");
        Self {
            inputs,
            outputs,
            weight,
            bias,
            bf16: None,
        }
    }

    /// This layer with its forward products in `precision` ([`crate::bf16`]); the backward
    /// passes stay f32.
    pub fn with_precision(mut self, precision: Precision) -> Self {
        self.set_precision(precision);
        self
    }

    /// [`Self::with_precision`] in place.
    pub fn set_precision(&mut self, precision: Precision) {
        self.bf16 = match precision {
            Precision::F32 => None,
            Precision::Bf16 => Some(Arc::new(Bf16Weight::new(
                self.inputs,
                self.outputs,
                &self.weight,
            ))),
        };
    }

    /// A copy of `linear`'s parameters.
    pub fn from_linear(linear: &Linear) -> Self {
        let [inputs, outputs] = linear.weight.dims();
        let bias = linear.bias.as_ref().map(|b| host_values(b.val()));
        Self::new(inputs, outputs, host_values(linear.weight.val()), bias)
    }

    /// One layer computing all of `parts` on the same input, their outputs side by side (the
    /// query, key and value projections as one product).
    pub fn side_by_side(parts: &[HostLinear]) -> Self {
        let inputs = parts.first().map_or(0, |p| p.inputs);
        assert!(parts.iter().all(|p| p.inputs == inputs), "same input width");
        let outputs = parts.iter().map(|p| p.outputs).sum();
        let mut weight = Vec::with_capacity(inputs * outputs);
        for row in 0..inputs {
            for p in parts {
                weight.extend_from_slice(&p.weight[row * p.outputs..(row + 1) * p.outputs]);
            }
        }
        let bias = parts.iter().flat_map(|p| p.bias.iter().copied()).collect();
        Self::new(inputs, outputs, weight, Some(bias))
    }

    pub fn inputs(&self) -> usize {
        self.inputs
    }

    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// `out` [rows, out] = `x` [rows, in] W + b, the product accumulated onto the bias (the same
    /// sum as Burn's product followed by the bias).
    pub fn forward(&self, x: &[f32], out: &mut [f32], parallelism: Parallelism) {
        let rows = x.len() / self.inputs;
        assert_eq!(
            x.len(),
            rows * self.inputs,
            "rows of {} values",
            self.inputs
        );
        self.forward_strided(x, rows, self.inputs, out, parallelism);
    }

    /// [`Self::forward`] on rows that start `stride` values apart in `x` (they may overlap: a
    /// convolution's windows).
    pub fn forward_strided(
        &self,
        x: &[f32],
        rows: usize,
        stride: usize,
        out: &mut [f32],
        parallelism: Parallelism,
    ) {
        check_strided((rows, stride), (self.inputs, self.outputs), x, out);
        for row in out.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias);
        }
        if rows == 0 {
            return;
        }
        if let Some(packed) = &self.bf16 {
            packed.accumulate(x, rows, stride, out, parallelism);
            return;
        }
        // SAFETY: every row of x lies inside it, W holds in x out values, out rows x out
        // (checked above and in `new`).
        unsafe {
            product(
                (rows, self.outputs, self.inputs),
                out.as_mut_ptr(),
                self.outputs,
                true,
                View::rows(x.as_ptr(), stride),
                View::rows(self.weight.as_ptr(), self.outputs),
                1.0,
                parallelism,
            );
        }
    }

    /// [`Self::forward`] into a new buffer.
    pub fn forward_vec(&self, x: &[f32], parallelism: Parallelism) -> Vec<f32> {
        let mut out = vec![0.0; x.len() / self.inputs * self.outputs];
        self.forward(x, &mut out, parallelism);
        out
    }

    /// The weight [in, out], row-major.
    pub fn weight(&self) -> &[f32] {
        &self.weight
    }

    pub fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// A layer of this shape with every value 0: the accumulator of its gradient.
    pub fn zeros_like(&self) -> Self {
        Self::new(
            self.inputs,
            self.outputs,
            vec![0.0; self.weight.len()],
            None,
        )
    }

    /// Adds `other`'s values (same shape) to this layer's: sums gradients.
    pub fn add_assign(&mut self, other: &HostLinear) {
        assert!(self.inputs == other.inputs && self.outputs == other.outputs);
        add_into(&mut self.weight, &other.weight);
        add_into(&mut self.bias, &other.bias);
    }

    /// The layers [`Self::side_by_side`] joined, given their output widths.
    pub fn split_side_by_side(&self, widths: &[usize]) -> Vec<HostLinear> {
        assert_eq!(
            widths.iter().sum::<usize>(),
            self.outputs,
            "widths of the parts"
        );
        let mut column = 0;
        widths
            .iter()
            .map(|&w| {
                let weight = self
                    .weight
                    .chunks_exact(self.outputs)
                    .flat_map(|row| &row[column..column + w])
                    .copied()
                    .collect();
                let bias = self.bias[column..column + w].to_vec();
                column += w;
                Self::new(self.inputs, w, weight, Some(bias))
            })
            .collect()
    }

    /// The backward pass of [`Self::forward`] at input `x` [rows, in] for the output's
    /// gradient `dy` [rows, out]: `grad` (this layer's shape) accumulates dW = x^T dy and
    /// db = the column sums of dy; `dx` [rows, in], when given, receives dy W^T, added to what
    /// it holds when `accumulate` (a residual's two branches), written over it otherwise.
    pub fn backward(
        &self,
        x: &[f32],
        dy: &[f32],
        grad: &mut HostLinear,
        dx: Option<(&mut [f32], bool)>,
        parallelism: Parallelism,
    ) {
        let rows = dy.len() / self.outputs;
        assert!(dy.len() == rows * self.outputs && x.len() == rows * self.inputs);
        assert!(grad.inputs == self.inputs && grad.outputs == self.outputs);
        for row in dy.chunks_exact(self.outputs) {
            add_into(&mut grad.bias, row);
        }
        if rows == 0 {
            return;
        }
        // SAFETY: x is [rows, in], dy [rows, out], both weights [in, out] (checked here and
        // above).
        unsafe {
            product(
                (self.inputs, self.outputs, rows),
                grad.weight.as_mut_ptr(),
                self.outputs,
                true,
                View::transposed(x.as_ptr(), self.inputs),
                View::rows(dy.as_ptr(), self.outputs),
                1.0,
                parallelism,
            );
        }
        if let Some((dx, accumulate)) = dx {
            self.backward_input(dy, dx, accumulate, parallelism);
        }
    }

    /// The input's part of [`Self::backward`] alone: `dx` [rows, in] receives dy W^T (added to
    /// what it holds when `accumulate`), for inputs that are data, not parameters.
    pub fn backward_input(
        &self,
        dy: &[f32],
        dx: &mut [f32],
        accumulate: bool,
        parallelism: Parallelism,
    ) {
        let rows = dy.len() / self.outputs;
        assert_eq!(
            dy.len(),
            rows * self.outputs,
            "rows of {} values",
            self.outputs
        );
        assert_eq!(dx.len(), rows * self.inputs, "[{rows}, {}] dx", self.inputs);
        if rows == 0 {
            return;
        }
        // SAFETY: dy is [rows, out], W [in, out], dx [rows, in] (checked here and in `new`).
        unsafe {
            product(
                (rows, self.inputs, self.outputs),
                dx.as_mut_ptr(),
                self.inputs,
                accumulate,
                View::rows(dy.as_ptr(), self.outputs),
                View::transposed(self.weight.as_ptr(), self.outputs),
                1.0,
                parallelism,
            );
        }
    }
}

/// `into` += `values`, element by element.
fn add_into(into: &mut [f32], values: &[f32]) {
    assert_eq!(into.len(), values.len());
    into.iter_mut().zip(values).for_each(|(a, b)| *a += *b);
}

/// A [`LayerNorm`] over the last dimension on the host: (x - mean) / sqrt(var + eps) gamma +
/// beta, with the biased variance, as Burn and PyTorch compute it.
#[derive(Debug, Clone)]
pub struct HostLayerNorm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    epsilon: f32,
}

impl HostLayerNorm {
    /// A copy of `norm`'s parameters; `epsilon` is the one it was configured with (Burn keeps
    /// it private).
    pub fn from_layer_norm(norm: &LayerNorm, epsilon: f64) -> Self {
        let gamma = host_values(norm.gamma.val());
        let beta = norm
            .beta
            .as_ref()
            .map_or_else(|| vec![0.0; gamma.len()], |b| host_values(b.val()));
        Self {
            gamma,
            beta,
            epsilon: epsilon as f32,
        }
    }

    /// A layer norm from its gamma and beta (same length) and epsilon.
    pub fn new(gamma: Vec<f32>, beta: Vec<f32>, epsilon: f32) -> Self {
        assert_eq!(gamma.len(), beta.len(), "gamma and beta of one width");
        Self {
            gamma,
            beta,
            epsilon,
        }
    }

    pub fn gamma(&self) -> &[f32] {
        &self.gamma
    }

    pub fn beta(&self) -> &[f32] {
        &self.beta
    }

    /// A layer of this width with gamma and beta 0: the accumulator of its gradient.
    pub fn zeros_like(&self) -> Self {
        let d = self.gamma.len();
        Self::new(vec![0.0; d], vec![0.0; d], self.epsilon)
    }

    /// Adds `other`'s gamma and beta to this layer's: sums gradients.
    pub fn add_assign(&mut self, other: &HostLayerNorm) {
        add_into(&mut self.gamma, &other.gamma);
        add_into(&mut self.beta, &other.beta);
    }

    /// `out` = LayerNorm(`x`), row by row.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        let d = self.gamma.len();
        assert!(x.len() == out.len() && x.len().is_multiple_of(d));
        for (x, out) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let (mean, inverse) = self.statistics(x);
            for (((o, &v), &g), &b) in out.iter_mut().zip(x).zip(&self.gamma).zip(&self.beta) {
                *o = (v - mean) * inverse * g + b;
            }
        }
    }

    /// The backward pass of [`Self::forward`] at input `x` for the output's gradient `dy`:
    /// `grad` accumulates dgamma = sum dy x_hat and dbeta = sum dy over the rows, and `dx`
    /// accumulates inverse (g - mean(g) - x_hat mean(g x_hat)) with g = dy gamma. The row
    /// statistics are computed again from `x` (cheaper than keeping them).
    pub fn backward(&self, x: &[f32], dy: &[f32], grad: &mut HostLayerNorm, dx: &mut [f32]) {
        let d = self.gamma.len();
        assert!(x.len() == dy.len() && x.len() == dx.len() && x.len().is_multiple_of(d));
        let mut x_hat = vec![0.0f32; d];
        let mut g = vec![0.0f32; d];
        for ((x, dy), dx) in x
            .chunks_exact(d)
            .zip(dy.chunks_exact(d))
            .zip(dx.chunks_exact_mut(d))
        {
            let (mean, inverse) = self.statistics(x);
            for j in 0..d {
                x_hat[j] = (x[j] - mean) * inverse;
                g[j] = dy[j] * self.gamma[j];
                grad.gamma[j] += dy[j] * x_hat[j];
                grad.beta[j] += dy[j];
            }
            let mean_g = lane_sum(&g, |v| v) / d as f32;
            let mean_gx = g.iter().zip(&x_hat).map(|(a, b)| a * b).sum::<f32>() / d as f32;
            for j in 0..d {
                dx[j] += inverse * (g[j] - mean_g - x_hat[j] * mean_gx);
            }
        }
    }

    /// A row's mean and 1 / sqrt(biased variance + epsilon).
    #[inline(always)]
    fn statistics(&self, x: &[f32]) -> (f32, f32) {
        let d = x.len() as f32;
        let mean = lane_sum(x, |v| v) / d;
        let var = lane_sum(x, |v| (v - mean) * (v - mean)) / d;
        (mean, 1.0 / (var + self.epsilon).sqrt())
    }
}

/// Sum of f(x) over `x` in 16 independent partial sums, so that it vectorises (one running
/// sum is a serial chain of f32 additions, which the compiler may not reorder).
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    const LANES: usize = 16;
    let mut lanes = [0.0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (s, &v) in lanes.iter_mut().zip(chunk) {
            *s += f(v);
        }
    }
    chunks.remainder().iter().map(|&v| f(v)).sum::<f32>() + lanes.iter().sum::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{LayerNormConfig, LinearConfig};
    use burn::prelude::*;
    use burn::tensor::Distribution;

    fn max_difference(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn host_layers_equal_burn_layers() {
        let device = Device::flex();
        device.seed(3);
        let (rows, d, out) = (37, 24, 13);
        let x = Tensor::<2>::random([rows, d], Distribution::Normal(0.5, 2.0), &device);
        let values = host_values(x.clone());

        let linear = LinearConfig::new(d, out).init(&device);
        let host = HostLinear::from_linear(&linear);
        let ours = host.forward_vec(&values, Parallelism::None);
        let expected = host_values(linear.forward(x.clone()));
        assert!(max_difference(&ours, &expected) < 1e-5);

        let mut norm = LayerNormConfig::new(d).with_epsilon(1e-5).init(&device);
        norm.gamma = norm.gamma.map(|g| g.random_like(Distribution::Default));
        let host = HostLayerNorm::from_layer_norm(&norm, 1e-5);
        let mut ours = vec![0.0; values.len()];
        host.forward(&values, &mut ours);
        let expected = host_values(norm.forward(x));
        assert!(max_difference(&ours, &expected) < 1e-5);
    }

    /// The host backward passes against Burn's autodiff of the same layers: the loss is
    /// sum(y * target), so dy = target.
    #[test]
    fn host_backward_passes_equal_burns_gradients() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let (rows, d, out) = (29, 24, 11);
        let random = |shape: [usize; 2]| {
            Tensor::<2>::random(shape, Distribution::Normal(0.3, 1.5), &device).require_grad()
        };

        let linear = LinearConfig::new(d, out).init(&device);
        let (x, target) = (random([rows, d]), random([rows, out]));
        let grads = (linear.forward(x.clone()) * target.clone())
            .sum()
            .backward();
        let host = HostLinear::from_linear(&linear);
        let mut grad = host.zeros_like();
        // dx accumulates onto what it holds: start it at 1.
        let mut dx = vec![1.0; rows * d];
        host.backward(
            &host_values(x.clone()),
            &host_values(target.clone()),
            &mut grad,
            Some((&mut dx, true)),
            Parallelism::None,
        );
        let expected_dx: Vec<f32> = host_values(x.grad(&grads).unwrap())
            .iter()
            .map(|v| v + 1.0)
            .collect();
        assert!(max_difference(&dx, &expected_dx) < 1e-5);
        let weight = host_values(linear.weight.grad(&grads).unwrap());
        assert!(max_difference(grad.weight(), &weight) < 1e-4);
        let bias = host_values(linear.bias.as_ref().unwrap().grad(&grads).unwrap());
        assert!(max_difference(grad.bias(), &bias) < 1e-5);
        // Written over without `accumulate`.
        host.backward(
            &host_values(x.clone()),
            &host_values(target),
            &mut grad,
            Some((&mut dx, false)),
            Parallelism::None,
        );
        assert!(max_difference(&dx, &host_values(x.grad(&grads).unwrap())) < 1e-5);

        let mut norm = LayerNormConfig::new(d).with_epsilon(1e-5).init(&device);
        let random_like = |t: Tensor<1>| t.random_like(Distribution::Default).require_grad();
        norm.gamma = norm.gamma.map(random_like);
        norm.beta = norm.beta.map(|b| b.map(random_like));
        let (x, target) = (random([rows, d]), random([rows, d]));
        let grads = (norm.forward(x.clone()) * target.clone()).sum().backward();
        let host = HostLayerNorm::from_layer_norm(&norm, 1e-5);
        let mut grad = host.zeros_like();
        let mut dx = vec![0.0; rows * d];
        host.backward(
            &host_values(x.clone()),
            &host_values(target),
            &mut grad,
            &mut dx,
        );
        assert!(max_difference(&dx, &host_values(x.grad(&grads).unwrap())) < 1e-4);
        let gamma = host_values(norm.gamma.grad(&grads).unwrap());
        assert!(max_difference(grad.gamma(), &gamma) < 1e-4);
        let beta = host_values(norm.beta.as_ref().unwrap().grad(&grads).unwrap());
        assert!(max_difference(grad.beta(), &beta) < 1e-4);
    }

    #[test]
    fn side_by_side_layers_split_back_into_their_parts() {
        let device = Device::flex();
        device.seed(6);
        let parts: Vec<HostLinear> = [3, 5]
            .iter()
            .map(|&o| HostLinear::from_linear(&LinearConfig::new(4, o).init(&device)))
            .collect();
        let split = HostLinear::side_by_side(&parts).split_side_by_side(&[3, 5]);
        for (a, b) in parts.iter().zip(&split) {
            assert_eq!((a.weight(), a.bias()), (b.weight(), b.bias()));
        }
    }

    #[test]
    fn side_by_side_layers_are_their_parts() {
        let device = Device::flex();
        device.seed(4);
        let parts: Vec<HostLinear> = [5, 1, 7]
            .iter()
            .map(|&o| HostLinear::from_linear(&LinearConfig::new(6, o).init(&device)))
            .collect();
        let x: Vec<f32> = (0..4 * 6).map(|i| (i as f32 * 0.37).sin()).collect();
        let joint = HostLinear::side_by_side(&parts).forward_vec(&x, Parallelism::None);
        let mut column = 0;
        for p in &parts {
            let alone = p.forward_vec(&x, Parallelism::None);
            for row in 0..4 {
                let start = row * 13 + column;
                let got = &joint[start..start + p.outputs];
                let expected = &alone[row * p.outputs..(row + 1) * p.outputs];
                assert!(max_difference(got, expected) < 1e-6);
            }
            column += p.outputs;
        }
    }
}
