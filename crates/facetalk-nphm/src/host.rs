//! The backward NPHM on host slices: its posed SDF, deformation and canonical SDF where nothing
//! is recorded on a tape (meshing, queries), and the posed SDF with its gradient w.r.t. the
//! expression codes, what each fitting iteration evaluates (Eq. 17).
//!
//! The same computation as [`crate::BackwardNphm::posed_sdf_frames`] (deformation, canonical
//! query, kNN ensemble; docs/head-models.md), written for one purpose: the points are
//! data, so the backward pass needs no weight gradient and, through a Softplus, only its slope;
//! a chunk of points runs forward and backward on one thread with its buffers, and the chunks'
//! gradients are summed in order, so the result does not depend on the number of threads.
//!
//! Through Burn's tape a fitting iteration records a few hundred ops per chunk (gathers and
//! scatters per MLP type, the blend's element-wise passes), each with a fresh buffer, and runs
//! the backward pass of every one of them.

use std::ops::Range;

use facetalk_kernels::host::{HostLinear, Parallelism};
use facetalk_kernels::simd_math;
use rayon::prelude::*;

use crate::anchors::{is_mirrored, slot_of};
use crate::deep_sdf::DeepSdf;
use crate::ensemble::{self, KNN_SIGMA_ENTRIES, KnnEnsemble, nearest_anchors_into};

const KNN_EXTRA_DISTANCE: f32 = ensemble::KNN_EXTRA_DISTANCE as f32;
const KNN_NORM_EPS: f32 = ensemble::KNN_NORM_EPS as f32;
const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Points per chunk (at most): each runs forward and backward on one thread; small enough
/// that a window of fitting points makes a few chunks per thread.
const CHUNK: usize = 2048;

/// A [`DeepSdf`] whose input is `[coords, latent]` or `[latent, coords]` with a latent shared by
/// many rows, split as [`DeepSdf::forward_factored`] splits it: the latent's share of the first
/// and the skip layer is a per-latent constant ([`Self::constants`]).
#[derive(Debug, Clone)]
pub(crate) struct FactoredMlp {
    /// Layer 0's coordinate rows (no bias) and its latent rows with the bias.
    first_coords: HostLinear,
    first_latent: HostLinear,
    /// Layers 1..=last.
    layers: Vec<Layer>,
}

#[derive(Debug, Clone)]
enum Layer {
    Plain(HostLinear),
    /// `[h, input] / sqrt 2 W + b`, the 1 / sqrt 2 folded into the weights: the hidden and
    /// coordinate rows here, the latent rows (with the bias) in `latent`.
    Skip {
        hidden: HostLinear,
        coords: HostLinear,
        latent: HostLinear,
    },
}

/// The latent-only part of the first and the skip layer for each latent row.
#[derive(Debug, Clone)]
pub(crate) struct Constants {
    first: Vec<f32>,
    skip: Vec<f32>,
}

/// What the backward pass needs of a forward pass: each hidden layer's Softplus slope.
#[derive(Debug, Default)]
struct Tape {
    slopes: Vec<Vec<f32>>,
}

/// Rows `rows` of a weight [in, out], scaled by `factor`, as a layer with `bias` (unscaled) or
/// none.
fn rows_of(
    weight: &[f32],
    outputs: usize,
    rows: Range<usize>,
    bias: Option<&[f32]>,
    factor: f32,
) -> HostLinear {
    let inputs = rows.len();
    let w = weight[rows.start * outputs..rows.end * outputs]
        .iter()
        .map(|v| v * factor)
        .collect();
    HostLinear::new(inputs, outputs, w, bias.map(<[f32]>::to_vec))
}

impl FactoredMlp {
    /// `mlp` for inputs with `coords` coordinate columns, placed first (`coords_first`) or last.
    pub(crate) fn new(mlp: &DeepSdf, coords: usize, coords_first: bool) -> Self {
        let d_in = mlp.d_in();
        let latent = d_in - coords;
        // Rows of the input within a layer's input rows (offset by the hidden part).
        let (coord_rows, latent_rows) = if coords_first {
            (0..coords, coords..d_in)
        } else {
            (latent..d_in, 0..latent)
        };
        let shift = |r: &Range<usize>, by: usize| r.start + by..r.end + by;
        let host: Vec<HostLinear> = mlp.layers.iter().map(HostLinear::from_linear).collect();
        let first = &host[0];
        let layers = host
            .iter()
            .enumerate()
            .skip(1)
            .map(|(i, layer)| {
                if mlp.skip != Some(i) {
                    return Layer::Plain(layer.clone());
                }
                let h_in = layer.inputs() - d_in;
                let (w, out) = (layer.weight(), layer.outputs());
                Layer::Skip {
                    hidden: rows_of(w, out, 0..h_in, None, SQRT_HALF),
                    coords: rows_of(w, out, shift(&coord_rows, h_in), None, SQRT_HALF),
                    latent: rows_of(
                        w,
                        out,
                        shift(&latent_rows, h_in),
                        Some(layer.bias()),
                        SQRT_HALF,
                    ),
                }
            })
            .collect();
        Self {
            first_coords: rows_of(first.weight(), first.outputs(), coord_rows, None, 1.0),
            first_latent: rows_of(
                first.weight(),
                first.outputs(),
                latent_rows,
                Some(first.bias()),
                1.0,
            ),
            layers,
        }
    }

    fn outputs(&self) -> usize {
        match self.layers.last() {
            Some(Layer::Plain(l)) => l.outputs(),
            Some(Layer::Skip { hidden, .. }) => hidden.outputs(),
            None => self.first_coords.outputs(),
        }
    }

    fn latent_width(&self) -> usize {
        self.first_latent.inputs()
    }

    fn skip_latent(&self) -> Option<&HostLinear> {
        self.layers.iter().find_map(|l| match l {
            Layer::Skip { latent, .. } => Some(latent),
            Layer::Plain(_) => None,
        })
    }

    /// The per-latent constants of `latent` [R, latent width].
    pub(crate) fn constants(&self, latent: &[f32]) -> Constants {
        let p = Parallelism::None;
        Constants {
            first: self.first_latent.forward_vec(latent, p),
            skip: self
                .skip_latent()
                .map_or_else(Vec::new, |l| l.forward_vec(latent, p)),
        }
    }

    /// The output [N, out] at `coords` [N, coords], row r using constant row `row[r]`; with a
    /// tape, each hidden layer's slope is kept on it.
    fn forward(
        &self,
        coords: &[f32],
        row: &[u32],
        constants: &Constants,
        mut tape: Option<&mut Tape>,
    ) -> Vec<f32> {
        let p = Parallelism::None;
        let n = row.len();
        let mut pre = vec![0.0f32; n * self.first_coords.outputs()];
        self.first_coords.forward(coords, &mut pre, p);
        add_rows(&mut pre, &constants.first, row);
        let mut h = pre;
        for layer in &self.layers {
            let slope = activate(&mut h, tape.is_some());
            if let Some(t) = tape.as_deref_mut() {
                t.slopes.push(slope);
            }
            h = match layer {
                Layer::Plain(l) => l.forward_vec(&h, p),
                Layer::Skip {
                    hidden, coords: c, ..
                } => {
                    let mut out = hidden.forward_vec(&h, p);
                    let mut from_coords = vec![0.0f32; out.len()];
                    c.forward(coords, &mut from_coords, p);
                    out.iter_mut().zip(&from_coords).for_each(|(o, v)| *o += v);
                    add_rows(&mut out, &constants.skip, row);
                    out
                }
            };
        }
        h
    }

    /// The backward pass of [`Self::forward`] for the output's gradient `d_out`: the
    /// coordinates' gradient into `d_coords` (added), the constants' gradients, summed per
    /// constant row, into `d_constants`.
    fn backward(
        &self,
        tape: &Tape,
        row: &[u32],
        mut d: Vec<f32>,
        mut d_coords: Option<&mut [f32]>,
        mut d_constants: Option<&mut Constants>,
    ) {
        let p = Parallelism::None;
        for (layer, slope) in self.layers.iter().zip(&tape.slopes).rev() {
            let linear = match layer {
                Layer::Plain(l) => l,
                Layer::Skip {
                    hidden, coords: c, ..
                } => {
                    if let Some(dc) = d_coords.as_deref_mut() {
                        c.backward_input(&d, dc, true, p);
                    }
                    if let Some(g) = d_constants.as_deref_mut() {
                        sum_rows(&d, row, &mut g.skip);
                    }
                    hidden
                }
            };
            let mut dh = vec![0.0f32; row.len() * linear.inputs()];
            linear.backward_input(&d, &mut dh, false, p);
            dh.iter_mut().zip(slope).for_each(|(v, s)| *v *= s);
            d = dh;
        }
        if let Some(dc) = d_coords {
            self.first_coords.backward_input(&d, dc, true, p);
        }
        if let Some(g) = d_constants {
            sum_rows(&d, row, &mut g.first);
        }
    }

    fn zero_constants(&self, rows: usize) -> Constants {
        Constants {
            first: vec![0.0; rows * self.first_latent.outputs()],
            skip: self
                .skip_latent()
                .map_or_else(Vec::new, |l| vec![0.0; rows * l.outputs()]),
        }
    }
}

/// Softplus(100) in place; its slope, when asked for, returned.
fn activate(h: &mut [f32], slope: bool) -> Vec<f32> {
    if slope {
        let mut s = vec![0.0f32; h.len()];
        simd_math::softplus100_with_slope(h, &mut s);
        s
    } else {
        simd_math::softplus100(h);
        Vec::new()
    }
}

/// `x[r] += constants[row[r]]` for rows of `x`'s width.
fn add_rows(x: &mut [f32], constants: &[f32], row: &[u32]) {
    if row.is_empty() {
        return;
    }
    let width = x.len() / row.len();
    for (xr, &r) in x.chunks_exact_mut(width).zip(row) {
        let c = &constants[r as usize * width..][..width];
        xr.iter_mut().zip(c).for_each(|(a, b)| *a += b);
    }
}

/// `into[row[r]] += d[r]`: a constant's gradient is the sum over the rows that used it.
fn sum_rows(d: &[f32], row: &[u32], into: &mut [f32]) {
    if row.is_empty() {
        return;
    }
    let width = d.len() / row.len();
    for (dr, &r) in d.chunks_exact(width).zip(row) {
        let g = &mut into[r as usize * width..][..width];
        g.iter_mut().zip(dr).for_each(|(a, b)| *a += b);
    }
}

/// The kNN identity network of one identity on the host (docs/head-models.md).
#[derive(Debug, Clone)]
struct HostKnn {
    types: Vec<FactoredMlp>,
    /// Per type: the constants of every node's latent (rows indexed by node).
    constants: Vec<Constants>,
    anchors: Vec<f32>,
    /// [n + 1, d_pos]: the anchors padded with zeros, and the extra node at the origin.
    node_pos: Vec<f32>,
    d_pos: usize,
    neighbours: usize,
    blend_std: f32,
    n_symm: usize,
}

/// One chunk's blend: per entry (point, j) its node, offset, distance and weight.
struct Blend {
    node: Vec<u32>,
    delta: Vec<f32>,
    dist: Vec<f32>,
    sigma: Vec<f32>,
    /// Index of the largest of the first distances, per point (sigma's).
    widest: Vec<usize>,
    weight: Vec<f32>,
    sum: Vec<f32>,
}

impl HostKnn {
    fn new(net: &KnnEnsemble, code: &[f32], anchors: &[f32]) -> Self {
        let n = anchors.len() / 3;
        let d_pos = net.d_pos();
        let (lat_glob, lat_loc) = (net.lat_glob, net.lat_loc);
        // [z_glob, z_loc_m] per node m (the extra node is member n).
        let latent: Vec<f32> = (0..=n)
            .flat_map(|m| {
                code[..lat_glob]
                    .iter()
                    .chain(&code[lat_glob + m * lat_loc..][..lat_loc])
                    .copied()
            })
            .collect();
        let types: Vec<FactoredMlp> = net
            .types
            .iter()
            .map(|t| FactoredMlp::new(t, d_pos, false))
            .collect();
        let constants = types.iter().map(|t| t.constants(&latent)).collect();
        let mut node_pos = vec![0.0f32; (n + 1) * d_pos];
        for (a, pos) in anchors
            .chunks_exact(3)
            .zip(node_pos.chunks_exact_mut(d_pos))
        {
            pos[..3].copy_from_slice(a);
        }
        Self {
            types,
            constants,
            anchors: anchors.to_vec(),
            node_pos,
            d_pos,
            neighbours: net.neighbours.min(n),
            blend_std: net.blend_std as f32,
            n_symm: net.n_symm,
        }
    }

    fn entries(&self) -> usize {
        self.neighbours + 1
    }

    /// The blend of queries `q` [P, d_pos].
    fn blend(&self, q: &[f32]) -> Blend {
        let (d, k, e) = (self.d_pos, self.neighbours, self.entries());
        let p = q.len() / d;
        let n = self.anchors.len() / 3;
        let xyz: Vec<f32> = q.chunks_exact(d).flat_map(|r| [r[0], r[1], r[2]]).collect();
        let mut nearest = Vec::with_capacity(p * k);
        nearest_anchors_into(&xyz, &self.anchors, k, &mut nearest);
        let mut b = Blend {
            node: Vec::with_capacity(p * e),
            delta: vec![0.0; p * e * d],
            dist: vec![0.0; p * e],
            sigma: vec![0.0; p],
            widest: vec![0; p],
            weight: vec![0.0; p * e],
            sum: vec![0.0; p],
        };
        let first = k.min(KNN_SIGMA_ENTRIES);
        for (qi, query) in q.chunks_exact(d).enumerate() {
            let nodes = nearest[qi * k..][..k].iter().copied().chain([n]);
            for (j, node) in nodes.enumerate() {
                let entry = qi * e + j;
                b.node.push(node as u32);
                let delta = &mut b.delta[entry * d..][..d];
                let pos = &self.node_pos[node * d..][..d];
                delta
                    .iter_mut()
                    .zip(query.iter().zip(pos))
                    .for_each(|(o, (a, c))| *o = a - c);
                if is_mirrored(node, self.n_symm) {
                    delta[0] = -delta[0];
                }
                b.dist[entry] = if j < k {
                    (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt()
                } else {
                    KNN_EXTRA_DISTANCE
                };
            }
            let dist = &b.dist[qi * e..][..e];
            let widest = (0..first).fold(0, |best, j| if dist[j] > dist[best] { j } else { best });
            let sigma = dist[widest] / self.blend_std;
            let w = &mut b.weight[qi * e..][..e];
            for (wj, dj) in w.iter_mut().zip(dist) {
                let u = dj / sigma;
                *wj = (-(u * u) / 2.0).exp();
            }
            let sum: f32 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= sum + KNN_NORM_EPS);
            (b.sigma[qi], b.widest[qi], b.sum[qi]) = (sigma, widest, sum);
        }
        b
    }

    /// SDF at `q` [P, d_pos]; with `slope` (dL/dsdf per point) also dL/dq [P, d_pos].
    fn evaluate(&self, q: &[f32], slope: Option<&dyn Fn(f32) -> f32>) -> (Vec<f32>, Vec<f32>) {
        let (d, e) = (self.d_pos, self.entries());
        let p = q.len() / d;
        let b = self.blend(q);
        // Entries grouped by MLP type.
        let mut by_type: Vec<Vec<u32>> = vec![Vec::new(); self.types.len()];
        for (entry, &node) in b.node.iter().enumerate() {
            by_type[slot_of(node as usize, self.n_symm)].push(entry as u32);
        }
        let mut f = vec![0.0f32; p * e];
        let mut tapes = Vec::with_capacity(self.types.len());
        for (t, entries) in by_type.iter().enumerate() {
            let mut tape = slope.map(|_| Tape::default());
            if !entries.is_empty() {
                let coords: Vec<f32> = entries
                    .iter()
                    .flat_map(|&i| &b.delta[i as usize * d..][..d])
                    .copied()
                    .collect();
                let nodes: Vec<u32> = entries.iter().map(|&i| b.node[i as usize]).collect();
                let out = self.types[t].forward(&coords, &nodes, &self.constants[t], tape.as_mut());
                for (&i, v) in entries.iter().zip(out) {
                    f[i as usize] = v;
                }
                tapes.push((coords, nodes, tape));
            } else {
                tapes.push((Vec::new(), Vec::new(), tape));
            }
        }
        let sdf: Vec<f32> = (0..p)
            .map(|qi| {
                let r = qi * e..(qi + 1) * e;
                f[r.clone()]
                    .iter()
                    .zip(&b.weight[r])
                    .map(|(a, w)| a * w)
                    .sum()
            })
            .collect();
        let Some(slope) = slope else {
            return (sdf, Vec::new());
        };

        // Backward: through the blend weights (distances and sigma) and the members' inputs.
        let mut d_delta = vec![0.0f32; p * e * d];
        let mut d_f = vec![0.0f32; p * e];
        let k = self.neighbours;
        let mut d_dist = vec![0.0f32; e];
        for qi in 0..p {
            let g = slope(sdf[qi]);
            let r = qi * e..(qi + 1) * e;
            let (w, fs, dist) = (&b.weight[r.clone()], &f[r.clone()], &b.dist[r.clone()]);
            d_f[r.clone()]
                .iter_mut()
                .zip(w)
                .for_each(|(o, wj)| *o = g * wj);
            // dL/dw_hat = g f; through the normalisation, then w = exp(-u^2 / 2), u = d / sigma.
            let mean: f32 = fs.iter().zip(w).map(|(fj, wj)| g * fj * wj).sum();
            let (sigma, norm) = (b.sigma[qi], b.sum[qi] + KNN_NORM_EPS);
            let mut d_sigma = 0.0f32;
            d_dist.fill(0.0);
            for j in 0..e {
                let raw = w[j] * norm;
                let d_w = (g * fs[j] - mean) / norm;
                let u = dist[j] / sigma;
                let d_u = -d_w * raw * u;
                if j < k {
                    d_dist[j] += d_u / sigma;
                }
                d_sigma -= d_u * dist[j] / (sigma * sigma);
            }
            d_dist[b.widest[qi]] += d_sigma / self.blend_std;
            for j in 0..k {
                let entry = qi * e + j;
                if dist[j] > 0.0 {
                    let delta = &b.delta[entry * d..][..3];
                    let dd = &mut d_delta[entry * d..][..3];
                    dd.iter_mut()
                        .zip(delta)
                        .for_each(|(o, x)| *o += d_dist[j] * x / dist[j]);
                }
            }
        }
        for (t, (coords, nodes, tape)) in tapes.into_iter().enumerate() {
            let entries = &by_type[t];
            if entries.is_empty() {
                continue;
            }
            let d_out: Vec<f32> = entries.iter().map(|&i| d_f[i as usize]).collect();
            let mut d_coords = vec![0.0f32; coords.len()];
            let tape = tape.expect("taped when a slope is given");
            self.types[t].backward(&tape, &nodes, d_out, Some(&mut d_coords), None);
            for (&i, dc) in entries.iter().zip(d_coords.chunks_exact(d)) {
                let o = &mut d_delta[i as usize * d..][..d];
                o.iter_mut().zip(dc).for_each(|(a, v)| *a += v);
            }
        }
        // delta = (q - node) with x mirrored for mirrored nodes.
        let mut d_q = vec![0.0f32; p * d];
        for (entry, &node) in b.node.iter().enumerate() {
            let qi = entry / e;
            let dd = &d_delta[entry * d..][..d];
            let o = &mut d_q[qi * d..][..d];
            o.iter_mut().zip(dd).for_each(|(a, v)| *a += v);
            if is_mirrored(node as usize, self.n_symm) {
                o[0] -= 2.0 * dd[0];
            }
        }
        (sdf, d_q)
    }
}

/// The posed SDF of a backward NPHM for one identity, on host slices, with its gradient w.r.t.
/// the expression codes: sdf(x) = F_id([x + offset(x), hyper(x)]), (offset, hyper) = E(x; cond),
/// cond = [compressor(z_id, anchors), theta] per frame.
#[derive(Debug, Clone)]
pub struct HostPosedSdf {
    deformation: FactoredMlp,
    identity: HostKnn,
    /// compressor([z_id, anchors]): the identity's part of every frame's condition.
    compressed: Vec<f32>,
    expression_dim: usize,
    /// Layer 0's and the skip layer's rows of the code within the condition: the codes'
    /// gradient is the constants' gradient through them.
    code_rows_first: HostLinear,
    code_rows_skip: Option<HostLinear>,
    chunk: usize,
}

/// The SDF at the points and, when asked for, the gradient of the loss w.r.t. the codes.
#[derive(Debug, Clone, PartialEq)]
pub struct PosedSdfGradient {
    pub sdf: Vec<f32>,
    /// [frames, expression_dim], empty when no gradient was asked for.
    pub codes: Vec<f32>,
}

/// Fitting's SDF term (Eq. 17) on host slices: a head model's posed SDF at the points of a
/// window of frames and, given the loss's slope dL/dsdf at each, dL/dcodes. The backward NPHM
/// ([`HostPosedSdf`]) and the parametric head ([`crate::parametric::HostParametricSdf`]) have
/// one ([`crate::HeadModel::host_sdf_term`]).
pub trait PosedSdfWithGradient: Send + Sync {
    /// `points` [P, 3] (flat); point p belongs to frame `frame[p]`, whose code is row
    /// `frame[p]` of `codes` [W, expression_dim] (flat). Without `slope`, the SDF alone.
    fn evaluate(
        &self,
        points: &[f32],
        frame: &[u32],
        codes: &[f32],
        slope: Option<&(dyn Fn(f32) -> f32 + Sync)>,
    ) -> PosedSdfGradient;
}

/// Chunks of points run in parallel; their gradients are summed in order.
impl PosedSdfWithGradient for HostPosedSdf {
    fn evaluate(
        &self,
        points: &[f32],
        frame: &[u32],
        codes: &[f32],
        slope: Option<&(dyn Fn(f32) -> f32 + Sync)>,
    ) -> PosedSdfGradient {
        let frames = codes.len() / self.expression_dim;
        let constants = self.frame_constants(codes, points, frame);
        let parts = self.in_chunks(frame.len(), |rows| {
            self.chunk_gradient(
                &points[rows.start * 3..rows.end * 3],
                &frame[rows],
                &constants,
                frames,
                slope.map(|s| s as &dyn Fn(f32) -> f32),
            )
        });
        let mut sdf = Vec::with_capacity(frame.len());
        let mut total: Option<Constants> = None;
        for (values, grad) in parts {
            sdf.extend(values);
            if let Some(g) = grad {
                match &mut total {
                    None => total = Some(g),
                    Some(t) => {
                        add(&mut t.first, &g.first);
                        add(&mut t.skip, &g.skip);
                    }
                }
            }
        }
        let codes = total.map_or_else(Vec::new, |g| {
            let p = Parallelism::None;
            let mut d = vec![0.0f32; frames * self.expression_dim];
            self.code_rows_first
                .backward_input(&g.first, &mut d, false, p);
            if let Some(skip) = &self.code_rows_skip {
                skip.backward_input(&g.skip, &mut d, true, p);
            }
            d
        });
        PosedSdfGradient { sdf, codes }
    }
}

impl HostPosedSdf {
    /// `deformation` the expression network's MLP, `compressed` its compressor's output for
    /// this identity; `code` and `anchors` the identity's code and predicted anchors.
    pub(crate) fn new(
        deformation: &DeepSdf,
        identity: &KnnEnsemble,
        compressed: Vec<f32>,
        code: &[f32],
        anchors: &[f32],
        chunk: usize,
    ) -> Self {
        let deformation = FactoredMlp::new(deformation, 3, true);
        assert_eq!(
            deformation.outputs(),
            identity.d_pos(),
            "the deformation's output is the identity network's query"
        );
        let expression_dim = deformation.latent_width() - compressed.len();
        // The code's rows: the last expression_dim rows of each latent part.
        let code_rows = |l: &HostLinear| {
            let c = l.inputs() - expression_dim..l.inputs();
            rows_of(l.weight(), l.outputs(), c, None, 1.0)
        };
        Self {
            code_rows_first: code_rows(&deformation.first_latent),
            code_rows_skip: deformation.skip_latent().map(code_rows),
            identity: HostKnn::new(identity, code, anchors),
            deformation,
            compressed,
            expression_dim,
            chunk: chunk.max(1),
        }
    }

    pub fn expression_dim(&self) -> usize {
        self.expression_dim
    }

    /// The deformation network's output [P, 3 + n_hyper] (offset, hyper coordinates) at
    /// `points` [P, 3], point i under row `frame[i]` of `codes`.
    pub fn deform(&self, points: &[f32], frame: &[u32], codes: &[f32]) -> Vec<f32> {
        let constants = self.frame_constants(codes, points, frame);
        self.in_chunks(frame.len(), |rows| {
            self.deformation.forward(
                &points[rows.start * 3..rows.end * 3],
                &frame[rows],
                &constants,
                None,
            )
        })
        .concat()
    }

    /// Hyper coordinates per canonical query (the deformation's outputs after the offset).
    pub fn n_hyper(&self) -> usize {
        self.identity.d_pos - 3
    }

    /// The deformation's output [P, 3 + n_hyper] at `points` [P, 3] under one expression
    /// `code`, and its Jacobian w.r.t. the points, [P, (3 + n_hyper) x 3] row-major (row k:
    /// d output_k / dx): what inverting the deformation solves with (correspondence
    /// tracking). One backward pass per output.
    pub fn deform_with_jacobian(&self, points: &[f32], code: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let frame = vec![0u32; points.len() / 3];
        let constants = self.frame_constants(code, points, &frame);
        let d_pos = self.identity.d_pos;
        let parts = self.in_chunks(frame.len(), |rows| {
            let (x, f) = (&points[rows.start * 3..rows.end * 3], &frame[rows]);
            let mut tape = Tape::default();
            let out = self.deformation.forward(x, f, &constants, Some(&mut tape));
            let n = f.len();
            let mut jacobian = vec![0.0f32; n * d_pos * 3];
            for k in 0..d_pos {
                let mut d = vec![0.0f32; n * d_pos];
                d.iter_mut().skip(k).step_by(d_pos).for_each(|v| *v = 1.0);
                let mut dx = vec![0.0f32; n * 3];
                self.deformation.backward(&tape, f, d, Some(&mut dx), None);
                for (row, g) in jacobian.chunks_exact_mut(d_pos * 3).zip(dx.chunks_exact(3)) {
                    row[k * 3..k * 3 + 3].copy_from_slice(g);
                }
            }
            (out, jacobian)
        });
        let (out, jacobian): (Vec<_>, Vec<_>) = parts.into_iter().unzip();
        (out.concat(), jacobian.concat())
    }

    /// The identity network's SDF at canonical `queries` [P, 3 + n_hyper] and its gradient
    /// w.r.t. the queries, [P, 3 + n_hyper].
    pub fn canonical_sdf_with_gradient(&self, queries: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let d = self.identity.d_pos;
        let unit = |_: f32| 1.0f32;
        let parts = self.in_chunks(queries.len() / d, |rows| {
            self.identity
                .evaluate(&queries[rows.start * d..rows.end * d], Some(&unit))
        });
        let (sdf, gradient): (Vec<_>, Vec<_>) = parts.into_iter().unzip();
        (sdf.concat(), gradient.concat())
    }

    /// The identity network's SDF at canonical `queries` [P, 3 + n_hyper].
    pub fn canonical_sdf(&self, queries: &[f32]) -> Vec<f32> {
        let d = self.identity.d_pos;
        self.in_chunks(queries.len() / d, |rows| {
            self.identity
                .evaluate(&queries[rows.start * d..rows.end * d], None)
                .0
        })
        .concat()
    }

    /// The deformation's per-frame constants of `codes` [frames, expression_dim].
    fn frame_constants(&self, codes: &[f32], points: &[f32], frame: &[u32]) -> Constants {
        let frames = codes.len() / self.expression_dim;
        assert_eq!(
            codes.len(),
            frames * self.expression_dim,
            "codes [frames, {}]",
            self.expression_dim
        );
        assert_eq!(
            points.len(),
            frame.len() * 3,
            "points [P, 3] with P = frame indices"
        );
        assert!(
            frame.iter().all(|&f| (f as usize) < frames),
            "frame indices below the {frames} codes"
        );
        let condition: Vec<f32> = codes
            .chunks_exact(self.expression_dim)
            .flat_map(|c| self.compressed.iter().chain(c).copied())
            .collect();
        self.deformation.constants(&condition)
    }

    /// `f` of each chunk of `rows` rows, in parallel, the results in order. The chunks have a
    /// fixed size whatever the number of threads: the same sums in the same order anywhere.
    fn in_chunks<T: Send>(&self, rows: usize, f: impl Fn(Range<usize>) -> T + Sync) -> Vec<T> {
        let chunk = self.chunk.min(CHUNK);
        (0..rows)
            .step_by(chunk)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|start| f(start..(start + chunk).min(rows)))
            .collect()
    }

    /// One chunk: forward through both networks and, with `slope`, back to the deformation's
    /// per-frame constants.
    fn chunk_gradient(
        &self,
        points: &[f32],
        frame: &[u32],
        constants: &Constants,
        frames: usize,
        slope: Option<&dyn Fn(f32) -> f32>,
    ) -> (Vec<f32>, Option<Constants>) {
        let d_pos = self.identity.d_pos;
        let mut tape = slope.map(|_| Tape::default());
        let out = self
            .deformation
            .forward(points, frame, constants, tape.as_mut());
        // Canonical query [x + offset, hyper]: the output is [offset (3), hyper].
        let mut q = out.clone();
        for (qr, x) in q.chunks_exact_mut(d_pos).zip(points.chunks_exact(3)) {
            qr[..3].iter_mut().zip(x).for_each(|(a, b)| *a += b);
        }
        let (sdf, d_q) = self.identity.evaluate(&q, slope);
        let Some(tape) = tape else {
            return (sdf, None);
        };
        // d out = d q: the offset adds to the point, the hyper coordinates pass through.
        let mut grad = self.deformation.zero_constants(frames);
        self.deformation
            .backward(&tape, frame, d_q, None, Some(&mut grad));
        (sdf, Some(grad))
    }
}

fn add(into: &mut [f32], values: &[f32]) {
    into.iter_mut().zip(values).for_each(|(a, b)| *a += b);
}
