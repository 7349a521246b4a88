//! The two identity networks: ensembles of small SDF MLPs around the anchors, blended with
//! Gaussian weights. Both evaluate (point, member) pairs grouped by MLP slot, so a member is run
//! only on the points it contributes to.
//!
//! Follows [NPHM](https://github.com/SimonGiebenhain/NPHM) at `60a7424`,
//! `src/NPHM/models/EnsembledDeepSDF.py` (dense, mirrored), and
//! [DPHM](https://github.com/tangjiapeng/DPHM) at `d2a48d4`,
//! `src/dphm_tum/models/canonical_space.py` (kNN).

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;
use facetalk_kernels::activation::host_values;
use rayon::prelude::*;

use crate::anchors::{is_mirrored, slot_of};
use crate::deep_sdf::DeepSdf;

/// Blend constants of the dense ensemble (NPHM forward, `sample_point_feature`).
const DENSE_VAR: f64 = 0.01;
const DENSE_DIST_EPS: f64 = 1e-5;
const DENSE_BACKGROUND_LOGIT: f64 = -0.2 / DENSE_VAR;
const DENSE_NORM_EPS: f64 = 1e-6;
/// Blend constants of the kNN ensemble (DPHM backward, `softmax_mod_varySize2`).
pub(crate) const KNN_EXTRA_DISTANCE: f64 = 0.75;
pub(crate) const KNN_NORM_EPS: f64 = 1e-8;
pub(crate) const KNN_SIGMA_ENTRIES: usize = 8;

/// (point, member) pairs of one MLP slot.
#[derive(Debug, Default, Clone)]
struct SlotPairs {
    point: Vec<i64>,
    /// Member (node) index, 0..=n_anchors.
    member: Vec<i64>,
    /// Row in the flattened [P, entries] blend-weight table.
    entry: Vec<i64>,
}

fn int_tensor(v: &[i64], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), device)
}

/// Each member's latent input `[z_glob, z_loc_m]` from an identity code laid out as
/// `[z_glob, z_loc_0, ..., z_loc_{members-1}]`: [members, lat_glob + lat_loc].
fn member_latents(code: &Tensor<1>, lat_glob: usize, lat_loc: usize, members: usize) -> Tensor<2> {
    let z_glob = code
        .clone()
        .slice(0..lat_glob)
        .unsqueeze_dim::<2>(0)
        .expand([members, lat_glob]);
    let z_loc = code
        .clone()
        .slice(lat_glob..lat_glob + members * lat_loc)
        .reshape([members, lat_loc]);
    Tensor::cat(vec![z_glob, z_loc], 1)
}

/// Per-member sign of the local coordinates (x mirrored for the second of each pair), [M, d].
fn mirror_signs(members: usize, n_symm: usize, d: usize, device: &Device) -> Tensor<2> {
    let signs: Vec<f32> = (0..members)
        .flat_map(|m| {
            (0..d).map(move |a| {
                if a == 0 && is_mirrored(m, n_symm) {
                    -1.0
                } else {
                    1.0
                }
            })
        })
        .collect();
    Tensor::from_data(TensorData::new(signs, [members, d]), device)
}

/// sdf[p] = sum over pairs of weight[entry] * mlp_slot([coords, latent[member]]).
///
/// `latent` [members, d] is each member's latent input ([z_glob, z_loc]); `coords(point, member,
/// entry)` the per-pair coordinate input, placed before (`coords_first`) or after the latent.
fn blend(
    slots: &[DeepSdf],
    pairs: &[SlotPairs],
    weights: Tensor<1>,
    points: usize,
    latent: &Tensor<2>,
    coords_first: bool,
    coords: impl Fn(&Tensor<1, Int>, &Tensor<1, Int>, &Tensor<1, Int>) -> Tensor<2>,
) -> Tensor<1> {
    let device = weights.device();
    let mut sdf = Tensor::<1>::zeros([points], &device);
    for (mlp, sp) in slots.iter().zip(pairs) {
        if sp.point.is_empty() {
            continue;
        }
        let point = int_tensor(&sp.point, &device);
        let member = int_tensor(&sp.member, &device);
        let entry = int_tensor(&sp.entry, &device);
        let constants = mlp
            .latent_constants(latent.clone(), coords_first)
            .gather(member.clone());
        let f = mlp
            .forward_factored(coords(&point, &member, &entry), &constants)
            .squeeze_dim::<1>(1);
        let w = weights.clone().select(0, entry);
        sdf = sdf.select_assign(0, point, f * w, IndexingUpdateOp::Add);
    }
    sdf
}

/// NPHM forward identity network (`FastEnsembleDeepSDFMirrored`): all n_anchors + 1 members
/// around the predicted anchors, fixed Gaussian blend with a background member in the global
/// frame. Member input `[local xyz, z_glob, z_loc]`.
#[derive(Module, Debug)]
pub struct DenseEnsemble {
    pub slots: Vec<DeepSdf>,
    #[module(skip)]
    pub n_symm: usize,
    #[module(skip)]
    pub lat_glob: usize,
    #[module(skip)]
    pub lat_loc: usize,
}

impl DenseEnsemble {
    /// Canonical SDF at `x` [P, 3]. Members whose normalised blend weight at a point is below
    /// `threshold` are not evaluated there (0: evaluate every member everywhere).
    pub fn sdf(
        &self,
        x: Tensor<2>,
        code: &Tensor<1>,
        anchors: &Tensor<2>,
        threshold: f32,
    ) -> (Tensor<1>, Tensor<2>) {
        let device = x.device();
        let [p, _] = x.dims();
        let [n, _] = anchors.dims();
        let members = n + 1;
        // Blend weights [P, members] from the un-mirrored distances to the anchors.
        let diff = x.clone().unsqueeze_dim::<3>(1) - anchors.clone().unsqueeze_dim::<3>(0);
        let dist = diff.powi_scalar(2).sum_dim(2).squeeze_dim::<2>(2).sqrt();
        let logits = Tensor::cat(
            vec![
                -(dist + DENSE_DIST_EPS).powi_scalar(2) / DENSE_VAR,
                Tensor::full([p, 1], DENSE_BACKGROUND_LOGIT, &device),
            ],
            1,
        );
        let w = logits.exp();
        let w = w.clone() / (w.sum_dim(1) + DENSE_NORM_EPS);

        let selected: Option<Vec<f32>> = (threshold > 0.0).then(|| host_values(w.clone()));
        let mut pairs = vec![SlotPairs::default(); self.slots.len()];
        for m in 0..members {
            let sp = &mut pairs[slot_of(m, self.n_symm)];
            for q in 0..p {
                if selected
                    .as_ref()
                    .is_none_or(|w| w[q * members + m] >= threshold)
                {
                    sp.point.push(q as i64);
                    sp.member.push(m as i64);
                    sp.entry.push((q * members + m) as i64);
                }
            }
        }
        let node_pos = Tensor::cat(vec![anchors.clone(), Tensor::zeros([1, 3], &device)], 0);
        let signs = mirror_signs(members, self.n_symm, 3, &device);
        let latent = member_latents(code, self.lat_glob, self.lat_loc, members);
        let sdf = blend(
            &self.slots,
            &pairs,
            w.clone().reshape([p * members]),
            p,
            &latent,
            true,
            |point, member, _| {
                (x.clone().select(0, point.clone()) - node_pos.clone().select(0, member.clone()))
                    * signs.clone().select(0, member.clone())
            },
        );
        (sdf, w)
    }

    pub fn num_params(&self) -> usize {
        self.slots.iter().map(DeepSdf::num_params).sum()
    }
}

/// DPHM backward identity network (`NPHM(MessagePassing)`): the K nearest anchors plus an extra
/// node at the origin, adaptive Gaussian blend. Member input `[z_glob, z_loc, delta (d_pos)]`.
#[derive(Module, Debug)]
pub struct KnnEnsemble {
    pub types: Vec<DeepSdf>,
    #[module(skip)]
    pub n_symm: usize,
    #[module(skip)]
    pub lat_glob: usize,
    #[module(skip)]
    pub lat_loc: usize,
    #[module(skip)]
    pub neighbours: usize,
    #[module(skip)]
    pub blend_std: f64,
}

impl KnnEnsemble {
    pub fn d_pos(&self) -> usize {
        self.types[0].d_in() - self.lat_glob - self.lat_loc
    }

    /// Canonical SDF at `q` [P, d_pos] (xyz + hyper coordinates).
    pub fn sdf(&self, q: Tensor<2>, code: &Tensor<1>, anchors: &Tensor<2>) -> Tensor<1> {
        let device = q.device();
        let [p, d_pos] = q.dims();
        let [n, _] = anchors.dims();
        let k = self.neighbours.min(n);
        let entries = k + 1;
        let nearest = nearest_anchors(
            &host_values(q.clone().slice([0..p, 0..3])),
            &host_values(anchors.clone()),
            k,
        );

        let mut point_all = Vec::with_capacity(p * entries);
        let mut node_all = Vec::with_capacity(p * entries);
        let mut pairs = vec![SlotPairs::default(); self.types.len()];
        for (qi, nbrs) in nearest.chunks_exact(k).enumerate() {
            for (j, &node) in nbrs.iter().chain(std::iter::once(&n)).enumerate() {
                let entry = (qi * entries + j) as i64;
                point_all.push(qi as i64);
                node_all.push(node as i64);
                let sp = &mut pairs[slot_of(node, self.n_symm)];
                sp.point.push(qi as i64);
                sp.member.push(node as i64);
                sp.entry.push(entry);
            }
        }
        // delta = q - [anchor, 0...] (the extra node sits at the origin), mirrored per node.
        let node_pos = Tensor::cat(
            vec![
                Tensor::cat(
                    vec![anchors.clone(), Tensor::zeros([n, d_pos - 3], &device)],
                    1,
                ),
                Tensor::zeros([1, d_pos], &device),
            ],
            0,
        );
        let node_all = int_tensor(&node_all, &device);
        let signs = mirror_signs(n + 1, self.n_symm, d_pos, &device);
        let delta = (q.clone().select(0, int_tensor(&point_all, &device))
            - node_pos.select(0, node_all.clone()))
            * signs.select(0, node_all);
        // Blend: d = |delta_xyz| (0.75 for the extra node), sigma = max of the first 8 / blend_std.
        let dist = delta
            .clone()
            .slice([0..p * entries, 0..3])
            .powi_scalar(2)
            .sum_dim(1)
            .sqrt()
            .reshape([p, entries]);
        let dist = Tensor::cat(
            vec![
                dist.slice([0..p, 0..k]),
                Tensor::full([p, 1], KNN_EXTRA_DISTANCE, &device),
            ],
            1,
        );
        let sigma = dist
            .clone()
            .slice([0..p, 0..k.min(KNN_SIGMA_ENTRIES)])
            .max_dim(1)
            / self.blend_std;
        let w = (-(dist / sigma).powi_scalar(2) / 2.0).exp();
        let w = w.clone() / (w.sum_dim(1) + KNN_NORM_EPS);

        let latent = member_latents(code, self.lat_glob, self.lat_loc, n + 1);
        blend(
            &self.types,
            &pairs,
            w.reshape([p * entries]),
            p,
            &latent,
            false,
            |_, _, entry| delta.clone().select(0, entry.clone()),
        )
    }

    pub fn num_params(&self) -> usize {
        self.types.iter().map(DeepSdf::num_params).sum()
    }
}

/// Indices of the `k` nearest anchors to every point, ascending distance (ties: lower index).
pub fn nearest_anchors(points_xyz: &[f32], anchors: &[f32], k: usize) -> Vec<usize> {
    points_xyz
        .par_chunks(3 * 1024)
        .flat_map_iter(|chunk| {
            let mut out = Vec::with_capacity(chunk.len() / 3 * k);
            nearest_anchors_into(chunk, anchors, k, &mut out);
            out
        })
        .collect()
}

/// [`nearest_anchors`] on the calling thread, appended to `out`.
pub fn nearest_anchors_into(points_xyz: &[f32], anchors: &[f32], k: usize, out: &mut Vec<usize>) {
    let n = anchors.len() / 3;
    let mut d: Vec<(f32, usize)> = Vec::with_capacity(n);
    for q in points_xyz.chunks_exact(3) {
        d.clear();
        d.extend((0..n).map(|a| {
            let (dx, dy, dz) = (
                q[0] - anchors[3 * a],
                q[1] - anchors[3 * a + 1],
                q[2] - anchors[3 * a + 2],
            );
            (dx * dx + dy * dy + dz * dz, a)
        }));
        d.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d[..k].sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.extend(d[..k].iter().map(|&(_, a)| a));
    }
}
