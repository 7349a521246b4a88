//! Adam on host tensors, with PyTorch's update rule, so a training run's whole state (weights
//! and both moments, by parameter path) is plain tensors that a checkpoint stores and a resume
//! restores exactly.

use std::collections::BTreeMap;

use rayon::prelude::*;

use facetalk_tensor::HostTensor;

/// Adam's hyper-parameters (`torch.optim.Adam`: bias-corrected moments, epsilon outside the
/// square root, no weight decay).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adam {
    pub learning_rate: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
}

/// Zeros shaped like every tensor of `like` (fresh moments).
pub fn zeros_like(like: &BTreeMap<String, HostTensor>) -> BTreeMap<String, HostTensor> {
    like.iter()
        .map(|(k, v)| {
            (
                k.clone(),
                HostTensor::new(v.shape.clone(), vec![0.0; v.data.len()]),
            )
        })
        .collect()
}

/// One step of an exponential moving average of `weights` (Polyak averaging) in `ema`, which
/// has their keys and shapes: decay min(`decay`, (1 + step) / (10 + step)), the usual warm-up,
/// so that the average of an early checkpoint is already usable.
pub fn ema_update(
    step: usize,
    decay: f64,
    ema: &mut BTreeMap<String, HostTensor>,
    weights: &BTreeMap<String, HostTensor>,
) {
    let s = step as f64;
    let decay = decay.min((1.0 + s) / (10.0 + s)) as f32;
    ema.par_iter_mut().for_each(|(name, e)| {
        for (ei, &wi) in e.data.iter_mut().zip(&weights[name].data) {
            *ei = decay * *ei + (1.0 - decay) * wi;
        }
    });
}

impl Adam {
    /// Step `step` (1-based) of every weight that has a gradient; `m` and `v` have the
    /// weights' keys and shapes.
    pub fn update(
        &self,
        step: usize,
        weights: &mut BTreeMap<String, HostTensor>,
        m: &mut BTreeMap<String, HostTensor>,
        v: &mut BTreeMap<String, HostTensor>,
        grads: &BTreeMap<String, HostTensor>,
    ) {
        let (b1, b2, eps, lr) = (self.beta1, self.beta2, self.epsilon, self.learning_rate);
        let c1 = 1.0 - b1.powi(step as i32);
        let c2 = 1.0 - b2.powi(step as i32);
        let work: Vec<(
            &mut HostTensor,
            &mut HostTensor,
            &mut HostTensor,
            &HostTensor,
        )> = weights
            .iter_mut()
            .zip(m.values_mut().zip(v.values_mut()))
            .filter_map(|((name, w), (m, v))| grads.get(name).map(|g| (w, m, v, g)))
            .collect();
        // Chunks of every tensor in parallel; zipped slices (no index checks) so the loop
        // vectorises.
        const CHUNK: usize = 1 << 14;
        for (w, m, v, g) in work {
            w.data
                .par_chunks_mut(CHUNK)
                .zip(m.data.par_chunks_mut(CHUNK))
                .zip(v.data.par_chunks_mut(CHUNK))
                .zip(g.data.par_chunks(CHUNK))
                .for_each(|(((w, m), v), g)| {
                    for (((w, m), v), &g) in w.iter_mut().zip(m).zip(v).zip(g) {
                        *m = b1 * *m + (1.0 - b1) * g;
                        *v = b2 * *v + (1.0 - b2) * g * g;
                        let m_hat = *m / c1;
                        let v_hat = *v / c2;
                        *w -= lr * m_hat / (v_hat.sqrt() + eps);
                    }
                });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_weight_by_the_learning_rate_against_its_gradient() {
        // At step 1 the bias-corrected m / sqrt(v) is sign(g) (up to epsilon).
        let mut w = BTreeMap::from([(
            "a".to_string(),
            HostTensor::new(vec![3], vec![1.0, 2.0, 3.0]),
        )]);
        let g = BTreeMap::from([(
            "a".to_string(),
            HostTensor::new(vec![3], vec![0.5, -4.0, 0.0]),
        )]);
        let (mut m, mut v) = (zeros_like(&w), zeros_like(&w));
        let adam = Adam {
            learning_rate: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        };
        adam.update(1, &mut w, &mut m, &mut v, &g);
        let got = &w["a"].data;
        assert!(
            (got[0] - 0.9).abs() < 1e-6 && (got[1] - 2.1).abs() < 1e-6 && got[2] == 3.0,
            "{got:?}"
        );
        // Second step with the same gradient: m_hat = g, v_hat = g^2 again.
        adam.update(2, &mut w, &mut m, &mut v, &g);
        assert!((w["a"].data[0] - 0.8).abs() < 1e-5, "{:?}", w["a"].data);
    }
}
