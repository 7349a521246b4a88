//! Anchor positions of an identity: mean anchors + MLP_pos(z_glob).
//!
//! Follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/models/EnsembledDeepSDF.py` (the anchor MLP `mlp_pos`).

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::relu;

/// `mlp_pos`: Linear -> ReLU -> Linear -> ReLU -> Linear(3 * n_anchors).
#[derive(Module, Debug)]
pub struct AnchorMlp {
    pub layers: Vec<Linear>,
    /// Mean anchors [n_anchors, 3], row-major (a constant of the model, not a parameter).
    #[module(skip)]
    pub mean_anchors: Vec<f32>,
}

impl AnchorMlp {
    pub fn n_anchors(&self) -> usize {
        self.mean_anchors.len() / 3
    }

    pub fn lat_glob(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    /// z_glob [lat_glob] -> predicted anchors [n_anchors, 3].
    pub fn forward(&self, z_glob: Tensor<1>) -> Tensor<2> {
        let n = self.n_anchors();
        let device = z_glob.device();
        let mut h = z_glob.unsqueeze_dim::<2>(0);
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(h);
            if i + 1 < self.layers.len() {
                h = relu(h);
            }
        }
        let mean =
            Tensor::<2>::from_data(TensorData::new(self.mean_anchors.clone(), [n, 3]), &device);
        mean + h.reshape([n, 3])
    }

    pub fn num_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| {
                let [i, o] = l.weight.dims();
                i * o + o
            })
            .sum()
    }
}

/// Weight slot (forward) or MLP type (backward) of ensemble member `m`: the members of the
/// `n_symm` symmetric pairs (2k, 2k+1) share slot k, the rest get one slot each.
pub fn slot_of(member: usize, n_symm: usize) -> usize {
    if member < 2 * n_symm {
        member / 2
    } else {
        member - n_symm
    }
}

/// Members whose local x is mirrored: the second of each symmetric pair.
pub fn is_mirrored(member: usize, n_symm: usize) -> bool {
    member < 2 * n_symm && member % 2 == 1
}
