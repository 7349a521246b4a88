//! Inference layers on host slices, for models whose whole forward pass runs on the CPU without
//! Burn ops (the denoiser while sampling).
//!
//! At the sizes of these models (a few hundred rows, width 256-1024) a Burn op costs about as
//! much around its matrix product as in it: a fresh output buffer per op (flex copies it once
//! more to align it), a broadcast pass for the bias, a rayon hand-off per element-wise op. Here
//! a linear layer is one gemm accumulated onto its bias, in a buffer the caller reuses, and the
//! caller decides which thread runs what.

use burn::nn::{LayerNorm, Linear};
/// How a host product splits over threads (gemm's).
pub use gemm::Parallelism;

use crate::activation::host_values;

/// A [`Linear`] layer's weight [in, out] (Burn's layout, row-major) and bias on the host.
#[derive(Debug, Clone)]
pub struct HostLinear {
    inputs: usize,
    outputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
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
        }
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
        Self {
            inputs,
            outputs,
            weight,
            bias,
        }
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
        assert!(rows == 0 || (rows - 1) * stride + self.inputs <= x.len());
        assert_eq!(
            out.len(),
            rows * self.outputs,
            "[{rows}, {}] out",
            self.outputs
        );
        for row in out.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias);
        }
        if rows == 0 {
            return;
        }
        // SAFETY: every row of x lies inside it, W holds in x out values, out rows x out
        // (checked above and in `new`).
        unsafe {
            gemm::gemm(
                rows,
                self.outputs,
                self.inputs,
                out.as_mut_ptr(),
                1,
                self.outputs as isize,
                true,
                x.as_ptr(),
                1,
                stride as isize,
                self.weight.as_ptr(),
                1,
                self.outputs as isize,
                1.0,
                1.0,
                false,
                false,
                false,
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

    /// `out` = LayerNorm(`x`), row by row.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        let d = self.gamma.len();
        assert!(x.len() == out.len() && x.len().is_multiple_of(d));
        for (x, out) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let mean = lane_sum(x, |v| v) / d as f32;
            let var = lane_sum(x, |v| (v - mean) * (v - mean)) / d as f32;
            let inverse = 1.0 / (var + self.epsilon).sqrt();
            for (((o, &v), &g), &b) in out.iter_mut().zip(x).zip(&self.gamma).zip(&self.beta) {
                *o = (v - mean) * inverse * g + b;
            }
        }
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
