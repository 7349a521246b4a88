//! The sizes of a head model: the hyper-parameters of the NPHM / DPHM configs
//! (docs/head-models.md), inferred from a checkpoint's shapes by the loader.

use serde::{Deserialize, Serialize};

use crate::head::Variant;

/// Every size of a head model. Inferred from a file's shapes, or written down for a random one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Architecture {
    pub variant: Variant,
    pub n_anchors: usize,
    pub n_symm: usize,
    pub lat_glob: usize,
    pub lat_loc: usize,
    pub pos_mlp_dim: usize,
    pub id_hidden: usize,
    /// Linear layers per ensemble member (4 hidden layers -> 5).
    pub id_layers: usize,
    pub expression_dim: usize,
    pub compressed_dim: usize,
    pub ex_hidden: usize,
    /// Linear layers of the deformation MLP (6 hidden layers -> 7).
    pub ex_layers: usize,
    /// The forward model's deformation net uses the legacy skip, the backward one appends.
    pub ex_legacy_skip: bool,
    pub n_hyper: usize,
    pub neighbours: usize,
    pub blend_std: f64,
}

impl Architecture {
    /// Released NPHM (CVPR'23) forward model; `pos_mlp_dim` is 256 (identity training) or 128.
    pub fn nphm_forward(pos_mlp_dim: usize) -> Self {
        Self {
            variant: Variant::Forward,
            n_anchors: 39,
            n_symm: 16,
            lat_glob: 64,
            lat_loc: 32,
            pos_mlp_dim,
            id_hidden: 200,
            id_layers: 5,
            expression_dim: 200,
            compressed_dim: 32,
            ex_hidden: 512,
            ex_layers: 7,
            ex_legacy_skip: true,
            n_hyper: 0,
            neighbours: 8,
            blend_std: 4.0,
        }
    }

    /// DPHM `nphm_backward` (configs/n3dmm_anc39_iden1344_expr200.yaml): FaceTalk's head model.
    pub fn dphm_backward() -> Self {
        Self {
            variant: Variant::Backward,
            pos_mlp_dim: 64,
            ex_legacy_skip: false,
            n_hyper: 2,
            ..Self::nphm_forward(64)
        }
    }

    pub fn identity_dim(&self) -> usize {
        self.lat_glob + (self.n_anchors + 1) * self.lat_loc
    }

    pub(crate) fn slots(&self) -> usize {
        self.n_anchors + 1 - self.n_symm
    }

    /// Input width of one ensemble member.
    pub(crate) fn member_d_in(&self) -> usize {
        match self.variant {
            Variant::Forward => 3 + self.lat_glob + self.lat_loc,
            Variant::Backward | Variant::Parametric => {
                self.lat_glob + self.lat_loc + 3 + self.n_hyper
            }
        }
    }

    pub(crate) fn member_skip(&self) -> Option<usize> {
        match self.variant {
            Variant::Forward => Some((self.id_layers - 1) / 2),
            Variant::Backward | Variant::Parametric => None,
        }
    }

    pub(crate) fn ex_d_in(&self) -> usize {
        3 + self.compressed_dim + self.expression_dim
    }
}
