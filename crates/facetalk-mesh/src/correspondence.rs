//! Correspondence tracking for backward head models: one template mesh, its vertices found
//! again in every frame, so every frame shares one topology.
//!
//! A backward model maps a posed point x to the canonical query
//! q(x) = [x + w(x) offset(x), w(x) hyper(x)] (paper Eq. 15: the deformation scaled by the
//! facial smoothing weight w); the posed surface is where F_id(q(x)) = 0. The template is the
//! identity's canonical surface, F_id([c, 0]) = 0, simplified to a vertex budget: canonical
//! space has the mouth open (NPHM's canonical expression, and the synthetic world's), so both
//! lips have vertices, and a template made from the identity alone is the same for every
//! sequence of it (so two runs can be compared vertex by vertex).
//!
//! **From the template** (the first frame, a vertex that failed): Newton inverts the
//! deformation, x + w(x) offset(x) = c, then steps along the posed SDF's gradient onto the
//! surface, since the hyper coordinates move the canonical surface under c. Where that lands
//! fixes the vertex's canonical anchor a = q_xyz(x) and the canonical normal n there.
//!
//! **Tracked frames** solve, from the previous frame's x,
//!
//! G(x) = [F_id(q(x)), t1 . (q_xyz(x) - a), t2 . (q_xyz(x) - a)] = 0
//!
//! (t1, t2 tangents of n): on the posed surface, the canonical point on the line through a
//! along n. The anchor's frame is a root, so a sequence that comes back to it brings every
//! vertex back. Newton keeps G's Jacobian between iterations and frames, updated by Broyden's
//! rank-one rule, so most iterations cost one plain query (deformation, then identity); the
//! Jacobian (the deformation's by backward passes, the SDF's gradient) is evaluated again where
//! the steps stop contracting. A vertex whose tracked solve fails is solved from the template
//! again; one that fails there too (a fold, lips in contact: the inverse is not unique) gets
//! its neighbours' displacement.
//!
//! Vertices whose weight is below the identity-only threshold do not move.

use facetalk_tensor::{HostTensor, TensorError, TensorFile};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Mesh, MeshError};

/// One frame of a backward head model as correspondence tracking queries it: the deformation
/// (offset, hyper coordinates) and the identity's canonical SDF, both unscaled by the facial
/// smoothing (the tracker applies it).
pub trait BackwardFrame: Sync {
    /// Hyper coordinates per canonical query.
    fn n_hyper(&self) -> usize;
    /// [P, 3 + n_hyper] at `points` [P, 3]; with `jacobian`, also its Jacobian w.r.t. the
    /// points, [P, (3 + n_hyper) x 3] row-major (row k: d output_k / dx).
    fn deform(&self, points: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>);
    /// F_id at canonical `queries` [P, 3 + n_hyper]; with `gradient`, also dF_id / dq.
    fn canonical_sdf(&self, queries: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>);
}

/// Settings of correspondence tracking (`[correspondence]` in `configs/mesh.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorrespondenceConfig {
    /// Template vertices after simplification (0: the marching-cubes mesh as it is).
    pub vertices: usize,
    /// Newton iterations per frame (from the template: for the inversion, and again for the
    /// steps onto the surface).
    pub newton_iterations: usize,
    /// Converged: the residual (|SDF|, the canonical point's distance from its line or its
    /// template vertex) below this, in grid spacings.
    pub tolerance: f32,
    /// Failed: the residual above this, in grid spacings, after the iterations.
    pub failure: f32,
}

impl Default for CorrespondenceConfig {
    fn default() -> Self {
        Self {
            vertices: 40_000,
            newton_iterations: 8,
            tolerance: 0.02,
            failure: 0.5,
        }
    }
}

/// What one tracked frame cost and how well it held.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CorrespondenceStats {
    pub vertices: usize,
    /// Vertices that move (smoothing weight at or above the identity-only threshold).
    pub active: usize,
    /// Points the deformation was evaluated at, and how many of them with its Jacobian.
    pub deformations: usize,
    pub jacobians: usize,
    /// Points the identity's SDF was evaluated at, and how many of them with its gradient.
    pub sdfs: usize,
    pub gradients: usize,
    /// Vertices solved from the template: in the first frame, after a failed tracked solve.
    pub from_template: usize,
    /// Tracked vertices solved again from the template, and vertices that failed there (a
    /// fold; they moved with their neighbours).
    pub restarted: usize,
    pub failed: usize,
    /// |posed SDF| at the moving vertices, in model units.
    pub max_abs_sdf: f32,
    pub mean_abs_sdf: f32,
    /// Vertices that landed on another root of the inverse (far from where they were, or
    /// turning a face over: the other lip, where the lips touch); they moved with their
    /// neighbours. Part of `failed`.
    pub discontinuous: usize,
    /// Vertices kept where they were in the frame before, as the corners of faces the fills
    /// left turned over (a contact at the lip corners). Part of `failed`.
    #[serde(default)]
    pub held: usize,
    /// Faces whose normal turned against the frame before's (the template's in a first frame):
    /// triangles that folded over (not counting the template's slivers). And the smallest
    /// angle of any face.
    pub flipped_faces: usize,
    pub min_angle_degrees: f32,
}

/// A template and where its vertices are now.
#[derive(Debug, Clone)]
pub struct CorrespondenceTracker {
    template: Mesh,
    template_face_normals: Vec<[f32; 3]>,
    /// The last frame (None after a reset).
    last: Option<LastFrame>,
    /// Per template vertex: its index among the moving ones (u32::MAX: it does not move).
    slot: Vec<u32>,
    /// Per face: a sliver of the template (an angle under SLIVER_DEGREES), whose normal is
    /// numerically undefined: never counted as turned over.
    sliver: Vec<bool>,
    /// Vertex neighbours (compressed rows): `adjacency[offsets[v]..offsets[v + 1]]`.
    offsets: Vec<u32>,
    adjacency: Vec<u32>,
    /// Per moving vertex: its index, smoothing weight and gradient, template point.
    active: Vec<u32>,
    weight: Vec<(f32, [f32; 3])>,
    canonical: Vec<[f32; 3]>,
    /// Per moving vertex: the canonical anchor and the tangents of the normal there, and G's
    /// Jacobian (None: not solved since the template).
    anchor: Vec<[f32; 3]>,
    tangents: Vec<[[f32; 3]; 2]>,
    jacobian: Vec<Option<Mat3>>,
    /// Per moving vertex: position, and from the latest evaluation the deformation and the SDF.
    x: Vec<[f32; 3]>,
    out: Vec<f32>,
    sdf: Vec<f32>,
    d_pos: usize,
    config: CorrespondenceConfig,
    /// Grid spacing: the unit of the tolerances.
    spacing: f32,
}

type Mat3 = [[f32; 3]; 3];

/// A frame's vertex positions and face normals, what the next frame's continuity is judged by.
#[derive(Debug, Clone)]
struct LastFrame {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
}

/// The longest Newton step, and the furthest a vertex solved from the template may land from
/// where it was in the frame before, in grid spacings (a vertex moves less than that between
/// frames: the jaw of the moving head in the bench ~3; another root of the inverse, the other
/// lip, was 13-20 away).
const MAX_STEP_CELLS: f32 = 8.0;

/// How many rings of held vertices the last resort against turned-over faces grows.
const HOLD_PASSES: usize = 4;

/// Template faces with an angle below this are slivers (marching cubes makes some, and
/// simplification keeps a few: 38 of 80,000 faces on a learned head): their normal turns with
/// motions of a micrometre.
const SLIVER_DEGREES: f32 = 1.0;

fn det3(a: &Mat3) -> f32 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// A^-1 r by Cramer's rule; None where det A, relative to the lengths of A's rows (scale-free:
/// a learned SDF's gradient norm is not always 1), is near 0 or negative. For the inversion
/// A = I + w J, so that is the deformation folding; for G the line grazing the surface too.
fn solve3(a: &Mat3, r: [f32; 3]) -> Option<[f32; 3]> {
    let det = det3(a);
    let scale = a.iter().map(|row| norm(*row)).product::<f32>();
    // NaN (a non-finite Jacobian) fails too.
    if det.is_nan() || det <= 1e-2 * scale {
        return None;
    }
    Some([0, 1, 2].map(|c| {
        let mut m = *a;
        for row in 0..3 {
            m[row][c] = r[row];
        }
        det3(&m) / det
    }))
}

/// Broyden's rank-one update of a Jacobian `a` after the step `dx` changed the residual by
/// `dr`: a += (dr - a dx) dx^T / |dx|^2.
fn broyden(a: &mut Mat3, dx: [f32; 3], dr: [f32; 3]) {
    let s = dot(dx, dx).max(1e-30);
    for k in 0..3 {
        let e = dr[k] - dot(a[k], dx);
        (0..3).for_each(|c| a[k][c] += e * dx[c] / s);
    }
}

/// The posed SDF's gradient (dq/dx)^T dF/dq: `rows` the query's Jacobian rows, `g` dF/dq.
fn posed_gradient(rows: &[[f32; 3]], g: &[f32]) -> [f32; 3] {
    let mut grad = [0.0f32; 3];
    for (row, &gk) in rows.iter().zip(g) {
        (0..3).for_each(|a| grad[a] += gk * row[a]);
    }
    grad
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(v: [f32; 3]) -> f32 {
    dot(v, v).sqrt()
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(u: [f32; 3], v: [f32; 3]) -> [f32; 3] {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

fn face_normal(p: &[[f32; 3]], f: &[u32; 3]) -> [f32; 3] {
    let [a, b, c] = f.map(|i| p[i as usize]);
    cross(sub(b, a), sub(c, a))
}

/// Two unit vectors orthogonal to the unit vector `n` and to each other.
fn tangents(n: [f32; 3]) -> [[f32; 3]; 2] {
    let helper = if n[0].abs() < 0.6 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let t1 = cross(n, helper);
    let t1 = t1.map(|v| v / norm(t1).max(1e-30));
    [t1, cross(n, t1)]
}

/// The smallest interior angle of a triangle, in degrees (0 for a degenerate one).
fn min_angle(p: &[[f32; 3]], f: &[u32; 3]) -> f32 {
    let [a, b, c] = f.map(|i| p[i as usize]);
    let angle = |o: [f32; 3], s: [f32; 3], t: [f32; 3]| -> f32 {
        let (u, v) = (sub(s, o), sub(t, o));
        let l = norm(u) * norm(v);
        if l <= 0.0 {
            return 0.0;
        }
        (dot(u, v) / l).clamp(-1.0, 1.0).acos().to_degrees()
    };
    angle(a, b, c).min(angle(b, c, a)).min(angle(c, a, b))
}

/// The residual's sizes in model units: converged below the first, failed above the second.
#[derive(Clone, Copy)]
struct Bounds {
    tolerance: f32,
    failure: f32,
}

impl CorrespondenceTracker {
    /// `template` the identity's canonical surface (F_id([x, 0]) = 0, its mouth open as in
    /// NPHM's canonical expression, so both lips have vertices), the smoothing weight and its
    /// gradient at each of its vertices. Vertices with a weight below `reuse_below` stay where
    /// they are (the identity-only SDF there is the canonical one); `spacing` is the grid
    /// spacing.
    pub fn new(
        template: Mesh,
        weights: Vec<(f32, [f32; 3])>,
        reuse_below: f32,
        n_hyper: usize,
        config: CorrespondenceConfig,
        spacing: f32,
    ) -> Self {
        assert_eq!(
            weights.len(),
            template.positions.len(),
            "a weight per vertex"
        );
        let active: Vec<u32> = (0..template.positions.len() as u32)
            .filter(|&v| weights[v as usize].0 >= reuse_below)
            .collect();
        let weight: Vec<(f32, [f32; 3])> = active.iter().map(|&v| weights[v as usize]).collect();
        let canonical: Vec<[f32; 3]> = active
            .iter()
            .map(|&v| template.positions[v as usize])
            .collect();
        let d_pos = 3 + n_hyper;
        let m = active.len();
        let n = template.positions.len();
        let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
        for f in &template.faces {
            for e in 0..3 {
                let (a, b) = (f[e], f[(e + 1) % 3]);
                neighbours[a as usize].push(b);
                neighbours[b as usize].push(a);
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut adjacency = Vec::new();
        offsets.push(0u32);
        for mut list in neighbours {
            list.sort_unstable();
            list.dedup();
            adjacency.extend(list);
            offsets.push(adjacency.len() as u32);
        }
        let template_face_normals = template
            .faces
            .iter()
            .map(|f| face_normal(&template.positions, f))
            .collect();
        let sliver = template
            .faces
            .iter()
            .map(|f| min_angle(&template.positions, f) < SLIVER_DEGREES)
            .collect();
        let mut slot = vec![u32::MAX; n];
        for (i, &v) in active.iter().enumerate() {
            slot[v as usize] = i as u32;
        }
        Self {
            template_face_normals,
            last: None,
            slot,
            sliver,
            offsets,
            adjacency,
            active,
            weight,
            x: canonical.clone(),
            anchor: canonical.clone(),
            canonical,
            tangents: vec![[[0.0; 3]; 2]; m],
            jacobian: vec![None; m],
            out: vec![0.0; m * d_pos],
            sdf: vec![0.0; m],
            d_pos,
            config,
            spacing,
            template,
        }
    }

    pub fn template(&self) -> &Mesh {
        &self.template
    }

    /// What the tracker carries from one frame to the next, as named tensors over the moving
    /// vertices (positions, anchors, tangents, G's Jacobian with a flag: 0 where the vertex is
    /// solved from the template next) and the last frame's positions and face normals. Saved
    /// at keyframes, so a resumed run continues there as the uninterrupted run did.
    pub fn state(&self) -> Vec<(&'static str, HostTensor)> {
        let m = self.x.len();
        let flat = |rows: &[[f32; 3]]| rows.iter().flatten().copied().collect::<Vec<f32>>();
        let jacobian = self
            .jacobian
            .iter()
            .flat_map(|j| match j {
                Some(a) => std::iter::once(1.0)
                    .chain(a.iter().flatten().copied())
                    .collect(),
                None => vec![0.0; 10],
            })
            .collect();
        let tangents = self.tangents.iter().flatten().flatten().copied().collect();
        let mut state = vec![
            ("x", HostTensor::new(vec![m, 3], flat(&self.x))),
            ("anchor", HostTensor::new(vec![m, 3], flat(&self.anchor))),
            ("tangents", HostTensor::new(vec![m, 6], tangents)),
            ("jacobian", HostTensor::new(vec![m, 10], jacobian)),
        ];
        if let Some(last) = &self.last {
            let (n, f) = (last.positions.len(), last.normals.len());
            state.push((
                "last_positions",
                HostTensor::new(vec![n, 3], flat(&last.positions)),
            ));
            state.push((
                "last_normals",
                HostTensor::new(vec![f, 3], flat(&last.normals)),
            ));
        }
        state
    }

    /// Continues from a [`Self::state`] of a tracker with this template; shapes are checked
    /// against it, naming the file and the tensor.
    pub fn restore(&mut self, file: &TensorFile) -> Result<(), MeshError> {
        let (m, n, f) = (
            self.x.len(),
            self.template.positions.len(),
            self.template.faces.len(),
        );
        // Every tensor of the shape this template needs, every value finite.
        let get = |key: &str, shape: &[usize]| -> Result<&[f32], MeshError> {
            let t = file.get(key, shape)?;
            match t.data.iter().position(|v| !v.is_finite()) {
                Some(index) => Err(TensorError::NotFinite {
                    path: file.path.clone(),
                    key: key.into(),
                    index,
                }
                .into()),
                None => Ok(&t.data),
            }
        };
        let rows = |key: &str, count: usize| -> Result<Vec<[f32; 3]>, MeshError> {
            Ok(get(key, &[count, 3])?
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect())
        };
        let x = rows("x", m)?;
        let anchor = rows("anchor", m)?;
        let tangents = get("tangents", &[m, 6])?;
        let jacobian = get("jacobian", &[m, 10])?;
        let last = match file.tensors.contains_key("last_positions") {
            true => Some(LastFrame {
                positions: rows("last_positions", n)?,
                normals: rows("last_normals", f)?,
            }),
            false => None,
        };
        self.x = x;
        self.anchor = anchor;
        self.tangents = tangents
            .chunks_exact(6)
            .map(|t| [[t[0], t[1], t[2]], [t[3], t[4], t[5]]])
            .collect();
        self.jacobian = jacobian
            .chunks_exact(10)
            .map(|j| {
                (j[0] != 0.0).then(|| [[j[1], j[2], j[3]], [j[4], j[5], j[6]], [j[7], j[8], j[9]]])
            })
            .collect();
        self.last = last;
        Ok(())
    }

    /// Starts the next frame from the template (the first frame: what follows does not depend
    /// on the frames before).
    pub fn reset(&mut self) {
        self.x.clone_from(&self.canonical);
        self.jacobian.iter_mut().for_each(|j| *j = None);
        self.last = None;
    }

    fn bounds(&self) -> Bounds {
        Bounds {
            tolerance: self.config.tolerance * self.spacing,
            failure: self.config.failure * self.spacing,
        }
    }

    /// The deformation at the moving vertices `which` (kept in `out`), and with `jacobian` its
    /// Jacobian there, [which.len(), d_pos x 3].
    fn deform(
        &mut self,
        frame: &impl BackwardFrame,
        which: &[usize],
        jacobian: bool,
        stats: &mut CorrespondenceStats,
    ) -> Option<Vec<f32>> {
        let d = self.d_pos;
        let points: Vec<f32> = which.iter().flat_map(|&i| self.x[i]).collect();
        let (out, j) = frame.deform(&points, jacobian);
        for (k, &i) in which.iter().enumerate() {
            self.out[i * d..(i + 1) * d].copy_from_slice(&out[k * d..(k + 1) * d]);
        }
        stats.deformations += which.len();
        stats.jacobians += if jacobian { which.len() } else { 0 };
        j
    }

    /// The SDF at the canonical queries of `which` (after `deform`; kept in `sdf`), and with
    /// `gradient` its gradient w.r.t. the queries, [which.len(), d_pos].
    fn canonical_sdf(
        &mut self,
        frame: &impl BackwardFrame,
        which: &[usize],
        gradient: bool,
        stats: &mut CorrespondenceStats,
    ) -> Option<Vec<f32>> {
        let queries: Vec<f32> = which.iter().flat_map(|&i| self.query(i)).collect();
        let (sdf, g) = frame.canonical_sdf(&queries, gradient);
        for (&i, f) in which.iter().zip(sdf) {
            self.sdf[i] = f;
        }
        stats.sdfs += which.len();
        stats.gradients += if gradient { which.len() } else { 0 };
        g
    }

    /// d q / dx for moving vertex `i` from the deformation's Jacobian `j` there, with the
    /// smoothing: d (w o_k) / dx = w d o_k / dx + o_k grad w, plus the identity for the spatial
    /// rows.
    fn query_jacobian(&self, i: usize, j: &[f32]) -> Vec<[f32; 3]> {
        let (w, gw) = self.weight[i];
        (0..self.d_pos)
            .map(|k| {
                let o = self.out[i * self.d_pos + k];
                let mut row = [0, 1, 2].map(|c| w * j[k * 3 + c] + o * gw[c]);
                if k < 3 {
                    row[k] += 1.0;
                }
                row
            })
            .collect()
    }

    /// The spatial part of vertex `i`'s canonical query: x + w offset.
    fn canonical_point(&self, i: usize) -> [f32; 3] {
        let (w, _) = self.weight[i];
        let o = &self.out[i * self.d_pos..];
        [0, 1, 2].map(|a| self.x[i][a] + w * o[a])
    }

    fn query(&self, i: usize) -> impl Iterator<Item = f32> + '_ {
        let (w, _) = self.weight[i];
        let o = &self.out[i * self.d_pos..(i + 1) * self.d_pos];
        (0..self.d_pos).map(move |k| {
            let base = if k < 3 { self.x[i][k] } else { 0.0 };
            base + w * o[k]
        })
    }

    /// G at vertex `i` from its latest evaluation.
    fn residual(&self, i: usize) -> [f32; 3] {
        let r = sub(self.canonical_point(i), self.anchor[i]);
        let [t1, t2] = self.tangents[i];
        [self.sdf[i], dot(t1, r), dot(t2, r)]
    }

    /// Sets vertex `i`'s anchor to its canonical point, the line's direction to the SDF's
    /// gradient `g` at its query, and G's Jacobian from the query's Jacobian `rows`.
    fn anchor_here(&mut self, i: usize, rows: &[[f32; 3]], g: &[f32]) {
        self.anchor[i] = self.canonical_point(i);
        let normal = [g[0], g[1], g[2]];
        let length = norm(normal).max(1e-30);
        self.tangents[i] = tangents(normal.map(|v| v / length));
        self.jacobian[i] = Some(self.g_jacobian(i, rows, g));
    }

    /// G's Jacobian at vertex `i`: [(dq/dx)^T dF/dq; t1^T dq_xyz/dx; t2^T dq_xyz/dx].
    fn g_jacobian(&self, i: usize, rows: &[[f32; 3]], g: &[f32]) -> Mat3 {
        let grad = posed_gradient(rows, g);
        let [t1, t2] = self.tangents[i];
        let spatial = |t: [f32; 3]| [0, 1, 2].map(|c| (0..3).map(|a| t[a] * rows[a][c]).sum());
        [grad, spatial(t1), spatial(t2)]
    }

    /// A step of at most a few cells: further, the linearisation the step came from no longer
    /// holds.
    fn limited(&self, step: [f32; 3]) -> [f32; 3] {
        let limit = MAX_STEP_CELLS * self.spacing;
        let scale = (limit / norm(step).max(1e-30)).min(1.0);
        step.map(|v| -scale * v)
    }

    /// From the template (x = c): Newton on x + w offset(x) = c, then steps along the posed
    /// gradient onto the surface; anchors the converged. Returns |SDF| of the converged and the
    /// failed.
    fn solve_from_template(
        &mut self,
        frame: &impl BackwardFrame,
        which: Vec<usize>,
        stats: &mut CorrespondenceStats,
    ) -> (Vec<(usize, f32)>, Vec<usize>) {
        let Bounds { tolerance, failure } = self.bounds();
        let (d, dj) = (self.d_pos, self.d_pos * 3);
        stats.from_template += which.len();
        // Per vertex: the deformation's latest Jacobian, kept for the steps onto the surface.
        let mut raw = vec![0.0f32; self.x.len() * dj];
        let mut inverse = vec![None; self.x.len()];
        let (inverted, mut failed) = self.newton(which, &mut inverse, |this, subset, fresh| {
            let j = this.deform(frame, subset, fresh, stats);
            subset
                .iter()
                .enumerate()
                .map(|(k, &i)| {
                    let r = sub(this.canonical_point(i), this.canonical[i]);
                    let a = j.as_ref().map(|j| {
                        raw[i * dj..(i + 1) * dj].copy_from_slice(&j[k * dj..(k + 1) * dj]);
                        let rows = this.query_jacobian(i, &raw[i * dj..(i + 1) * dj]);
                        [rows[0], rows[1], rows[2]]
                    });
                    (r, a)
                })
                .collect()
        });
        let inverted: Vec<usize> = inverted.into_iter().map(|(i, _)| i).collect();
        // Onto the posed surface along (dq/dx)^T dF/dq, the deformation's Jacobian from the
        // inversion's last evaluation of it.
        let mut converged = Vec::with_capacity(inverted.len());
        let mut todo = inverted;
        for step in 0..=self.config.newton_iterations {
            if todo.is_empty() {
                break;
            }
            if step > 0 {
                self.deform(frame, &todo, false, stats);
            }
            let g = self
                .canonical_sdf(frame, &todo, true, stats)
                .expect("asked for the gradient");
            let mut next = Vec::with_capacity(todo.len());
            for (k, &i) in todo.iter().enumerate() {
                let f = self.sdf[i];
                let rows = self.query_jacobian(i, &raw[i * dj..(i + 1) * dj]);
                let g = &g[k * d..(k + 1) * d];
                if f.abs() <= tolerance
                    || (step == self.config.newton_iterations && f.abs() <= failure)
                {
                    self.anchor_here(i, &rows, g);
                    converged.push((i, f.abs()));
                    continue;
                }
                if step == self.config.newton_iterations {
                    failed.push(i);
                    continue;
                }
                let grad = posed_gradient(&rows, g);
                let dx = self.limited(grad.map(|v| v * f / dot(grad, grad).max(1e-30)));
                (0..3).for_each(|a| self.x[i][a] += dx[a]);
                next.push(i);
            }
            todo = next;
        }
        (converged, failed)
    }

    /// From the previous frame: Newton on G(x) = 0 with G's Jacobian kept and Broyden-updated,
    /// evaluated again where the steps stop contracting. Returns |SDF| of the converged and the
    /// failed.
    fn solve_tracked(
        &mut self,
        frame: &impl BackwardFrame,
        which: Vec<usize>,
        stats: &mut CorrespondenceStats,
    ) -> (Vec<(usize, f32)>, Vec<usize>) {
        let (d, dj) = (self.d_pos, self.d_pos * 3);
        let mut jacobian = std::mem::take(&mut self.jacobian);
        let (converged, failed) = self.newton(which, &mut jacobian, |this, subset, fresh| {
            let j = this.deform(frame, subset, fresh, stats);
            let g = this.canonical_sdf(frame, subset, fresh, stats);
            subset
                .iter()
                .enumerate()
                .map(|(k, &i)| {
                    let a = match (&j, &g) {
                        (Some(j), Some(g)) => {
                            let rows = this.query_jacobian(i, &j[k * dj..(k + 1) * dj]);
                            Some(this.g_jacobian(i, &rows, &g[k * d..(k + 1) * d]))
                        }
                        _ => None,
                    };
                    (this.residual(i), a)
                })
                .collect()
        });
        self.jacobian = jacobian;
        let converged = converged
            .into_iter()
            .map(|(i, r)| (i, r[0].abs()))
            .collect();
        (converged, failed)
    }

    /// Quasi-Newton on a residual of the vertices `which`: `evaluate` gives each vertex's
    /// residual and, when asked (`fresh`), its Jacobian; between fresh ones the Jacobian in
    /// `jacobian` (None: none yet, so evaluated first) is Broyden-updated, and evaluated again
    /// where the steps stop contracting. Steps are limited to MAX_STEP_CELLS. Returns the
    /// converged with their residuals, and the failed.
    #[allow(clippy::type_complexity)]
    fn newton(
        &mut self,
        which: Vec<usize>,
        jacobian: &mut [Option<Mat3>],
        mut evaluate: impl FnMut(&mut Self, &[usize], bool) -> Vec<([f32; 3], Option<Mat3>)>,
    ) -> (Vec<(usize, [f32; 3])>, Vec<usize>) {
        let Bounds { tolerance, failure } = self.bounds();
        let n = self.x.len();
        let iterations = self.config.newton_iterations;
        let mut refresh: Vec<bool> = jacobian.iter().map(Option::is_none).collect();
        let mut last: Vec<Option<([f32; 3], [f32; 3])>> = vec![None; n];
        let mut previous = vec![f32::INFINITY; n];
        let (mut converged, mut failed) = (Vec::with_capacity(which.len()), Vec::new());
        let mut todo = which;
        for iteration in 0..=iterations {
            if todo.is_empty() {
                break;
            }
            let mut next = Vec::with_capacity(todo.len());
            // Split before the loop below sets the flags for the next iteration.
            let (fresh, old): (Vec<usize>, Vec<usize>) = todo.iter().partition(|&&i| refresh[i]);
            for (flag, subset) in [(true, fresh), (false, old)] {
                if subset.is_empty() {
                    continue;
                }
                let evaluated = evaluate(self, &subset, flag);
                for (&i, (r, fresh_jacobian)) in subset.iter().zip(evaluated) {
                    let a = match fresh_jacobian {
                        Some(a) => a,
                        None => {
                            let Some(mut a) = jacobian[i] else {
                                unreachable!("a vertex without a Jacobian is evaluated fresh")
                            };
                            if let Some((dx, r0)) = last[i] {
                                broyden(&mut a, dx, sub(r, r0));
                            }
                            a
                        }
                    };
                    jacobian[i] = Some(a);
                    let e = norm(r);
                    if e <= tolerance || (iteration == iterations && e <= failure) {
                        converged.push((i, r));
                        continue;
                    }
                    if iteration == iterations {
                        failed.push(i);
                        continue;
                    }
                    // Not contracting under an old Jacobian: evaluate it where the step lands.
                    refresh[i] = !flag && e > 0.5 * previous[i];
                    previous[i] = e;
                    match solve3(&a, r) {
                        Some(step) => {
                            let dx = self.limited(step);
                            (0..3).for_each(|a| self.x[i][a] += dx[a]);
                            last[i] = Some((dx, r));
                            next.push(i);
                        }
                        // Singular under a fresh Jacobian: no unique solution here.
                        None if flag => failed.push(i),
                        None => {
                            refresh[i] = true;
                            last[i] = None;
                            next.push(i);
                        }
                    }
                }
            }
            todo = next;
        }
        (converged, failed)
    }

    /// The next frame: every vertex found again under `frame`.
    pub fn track(&mut self, frame: &impl BackwardFrame) -> (Mesh, CorrespondenceStats) {
        let n = self.x.len();
        let mut stats = CorrespondenceStats {
            vertices: self.template.positions.len(),
            active: n,
            ..Default::default()
        };
        let (tracked, keyed): (Vec<usize>, Vec<usize>) =
            (0..n).partition(|&i| self.jacobian[i].is_some());
        let (mut residual, mut failed) = self.solve_from_template(frame, keyed, &mut stats);
        let (r, lost) = self.solve_tracked(frame, tracked, &mut stats);
        residual.extend(r);
        if !lost.is_empty() {
            stats.restarted = lost.len();
            for &i in &lost {
                self.x[i] = self.canonical[i];
            }
            let (r, f) = self.solve_from_template(frame, lost, &mut stats);
            residual.extend(r);
            failed.extend(f);
        }
        let mut positions = self.template.positions.clone();
        for (&v, x) in self.active.iter().zip(&self.x) {
            positions[v as usize] = *x;
        }
        let last = self.last.take();
        let reference = last.as_ref().map_or_else(
            || self.template_face_normals.clone(),
            |last| last.normals.clone(),
        );
        let mut rejected = vec![false; n];
        failed.iter().for_each(|&i| rejected[i] = true);
        let mut reject = |found: Vec<usize>,
                          failed: &mut Vec<usize>,
                          residual: &mut Vec<(usize, f32)>,
                          stats: &mut CorrespondenceStats| {
            let found: Vec<usize> = found.into_iter().filter(|&i| !rejected[i]).collect();
            found.iter().for_each(|&i| rejected[i] = true);
            residual.retain(|&(i, _)| !rejected[i]);
            stats.discontinuous += found.len();
            failed.extend(&found);
            !found.is_empty()
        };
        let found = self.discontinuous(&positions, last.as_ref(), &reference);
        reject(found, &mut failed, &mut residual, &mut stats);
        // A filled vertex can turn a face over itself (in a contact, its neighbours lie on both
        // lips): the corners of such faces are filled too, with the rest, up to twice more.
        for pass in 0..3 {
            if failed.is_empty() {
                break;
            }
            let filled = self.fill_from_neighbours(frame, &failed, &mut positions, &mut stats);
            let mut more = vec![false; n];
            self.turned_over(&positions, &reference, &mut more);
            let more = (0..n).filter(|&i| more[i]).collect();
            if pass == 2 || !reject(more, &mut failed, &mut residual, &mut stats) {
                residual.extend(filled);
                break;
            }
        }
        if let Some(last) = &last {
            let held = self.hold_turned_over(&mut positions, last, &reference);
            if !held.is_empty() {
                stats.held = held.len();
                residual.retain(|&(i, _)| held.binary_search(&i).is_err());
                residual.extend(self.residual_at(frame, &held, &positions, &mut stats));
                for &i in &held {
                    if !rejected[i] {
                        rejected[i] = true;
                        failed.push(i);
                    }
                }
            }
        }
        stats.failed = failed.len();
        stats.max_abs_sdf = residual.iter().fold(0.0f32, |m, &(_, f)| m.max(f));
        stats.mean_abs_sdf = residual.iter().map(|&(_, f)| f as f64).sum::<f64>() as f32
            / residual.len().max(1) as f32;
        let normals: Vec<[f32; 3]> = self
            .template
            .faces
            .par_iter()
            .map(|f| face_normal(&positions, f))
            .collect();
        stats.flipped_faces = normals
            .iter()
            .zip(&reference)
            .zip(&self.sliver)
            .filter(|((n, r), sliver)| !**sliver && dot(**n, **r) < 0.0)
            .count();
        stats.min_angle_degrees = self
            .template
            .faces
            .par_iter()
            .map(|f| min_angle(&positions, f))
            .reduce(|| 180.0, f32::min);
        self.last = Some(LastFrame {
            positions: positions.clone(),
            normals,
        });
        (self.template.with_positions(positions), stats)
    }

    /// Moving vertices that found another root of the inverse: further than MAX_STEP_CELLS
    /// from where they were in the `last` frame, or a corner of a face turned against its
    /// `reference` normal (the frame before's; the template's in a first frame).
    fn discontinuous(
        &self,
        positions: &[[f32; 3]],
        last: Option<&LastFrame>,
        reference: &[[f32; 3]],
    ) -> Vec<usize> {
        let mut suspect = vec![false; self.x.len()];
        if let Some(LastFrame {
            positions: before, ..
        }) = last
        {
            let limit = MAX_STEP_CELLS * self.spacing;
            for (i, &v) in self.active.iter().enumerate() {
                suspect[i] = norm(sub(self.x[i], before[v as usize])) > limit;
            }
        }
        self.turned_over(positions, reference, &mut suspect);
        (0..self.x.len()).filter(|&i| suspect[i]).collect()
    }

    /// The last resort where the lips touch at a corner: faces still turned over after the
    /// fills keep their corners where they were in the `last` frame, grown over the faces that
    /// turns over, up to HOLD_PASSES times. Returns the vertices held (sorted); they start
    /// from the template in the next frame.
    fn hold_turned_over(
        &mut self,
        positions: &mut [[f32; 3]],
        last: &LastFrame,
        reference: &[[f32; 3]],
    ) -> Vec<usize> {
        let n = self.x.len();
        let mut held = vec![false; n];
        for _ in 0..HOLD_PASSES {
            let mut marks = vec![false; n];
            self.turned_over(positions, reference, &mut marks);
            let found: Vec<usize> = (0..n).filter(|&i| marks[i] && !held[i]).collect();
            if found.is_empty() {
                break;
            }
            for i in found {
                held[i] = true;
                let v = self.active[i] as usize;
                positions[v] = last.positions[v];
                self.x[i] = self.canonical[i];
                self.jacobian[i] = None;
            }
        }
        (0..n).filter(|&i| held[i]).collect()
    }

    /// |posed SDF| of the moving vertices `which` at `positions` (their x left as it is).
    fn residual_at(
        &mut self,
        frame: &impl BackwardFrame,
        which: &[usize],
        positions: &[[f32; 3]],
        stats: &mut CorrespondenceStats,
    ) -> Vec<(usize, f32)> {
        let kept: Vec<[f32; 3]> = which.iter().map(|&i| self.x[i]).collect();
        for &i in which {
            self.x[i] = positions[self.active[i] as usize];
        }
        self.deform(frame, which, false, stats);
        self.canonical_sdf(frame, which, false, stats);
        for (&i, x) in which.iter().zip(kept) {
            self.x[i] = x;
        }
        which.iter().map(|&i| (i, self.sdf[i].abs())).collect()
    }

    /// Marks the moving corners of the faces turned against their `reference` normals.
    fn turned_over(&self, positions: &[[f32; 3]], reference: &[[f32; 3]], marks: &mut [bool]) {
        let faces = self.template.faces.iter().zip(reference).zip(&self.sliver);
        for ((f, r), &sliver) in faces {
            if !sliver && dot(face_normal(positions, f), *r) < 0.0 {
                for &v in f {
                    let i = self.slot[v as usize];
                    if i != u32::MAX {
                        marks[i as usize] = true;
                    }
                }
            }
        }
    }

    /// Moves each of the failed vertices `which` with the mean displacement of its neighbours
    /// (those solved first, then those filled before it) and from there onto the posed
    /// surface, solves them from the template in the next frame, and returns their |SDF| here.
    fn fill_from_neighbours(
        &mut self,
        frame: &impl BackwardFrame,
        which: &[usize],
        positions: &mut [[f32; 3]],
        stats: &mut CorrespondenceStats,
    ) -> Vec<(usize, f32)> {
        let mut pending = vec![false; positions.len()];
        for &i in which {
            pending[self.active[i] as usize] = true;
        }
        let mut left: Vec<usize> = which.to_vec();
        while !left.is_empty() {
            let before = left.len();
            left.retain(|&i| {
                let v = self.active[i] as usize;
                let mut sum = [0.0f32; 3];
                let mut count = 0;
                for &u in &self.adjacency[self.offsets[v] as usize..self.offsets[v + 1] as usize] {
                    if pending[u as usize] {
                        continue;
                    }
                    let d = sub(positions[u as usize], self.template.positions[u as usize]);
                    (0..3).for_each(|a| sum[a] += d[a]);
                    count += 1;
                }
                if count == 0 {
                    return true;
                }
                let t = self.template.positions[v];
                positions[v] = [0, 1, 2].map(|a| t[a] + sum[a] / count as f32);
                pending[v] = false;
                false
            });
            if left.len() == before {
                // A region with no solved vertex around it stays at the template.
                break;
            }
        }
        for &i in which {
            self.x[i] = positions[self.active[i] as usize];
            self.jacobian[i] = None;
        }
        // Then onto the posed surface.
        self.project_onto_surface(frame, which, stats);
        for &i in which {
            positions[self.active[i] as usize] = self.x[i];
        }
        self.deform(frame, which, false, stats);
        self.canonical_sdf(frame, which, false, stats);
        let residual = which.iter().map(|&i| (i, self.sdf[i].abs())).collect();
        // Solved from the template next frame.
        for &i in which {
            self.x[i] = self.canonical[i];
        }
        residual
    }

    /// Moves the vertices `which` (their x) onto the posed surface along its gradient: Newton
    /// steps on the SDF, fresh derivatives every step (these are few).
    fn project_onto_surface(
        &mut self,
        frame: &impl BackwardFrame,
        which: &[usize],
        stats: &mut CorrespondenceStats,
    ) {
        let Bounds { tolerance, .. } = self.bounds();
        let (d, dj) = (self.d_pos, self.d_pos * 3);
        let mut todo = which.to_vec();
        for _ in 0..self.config.newton_iterations {
            if todo.is_empty() {
                break;
            }
            let j = self.deform(frame, &todo, true, stats);
            let g = self.canonical_sdf(frame, &todo, true, stats);
            let (Some(j), Some(g)) = (j, g) else {
                unreachable!("asked for the derivatives")
            };
            let mut next = Vec::with_capacity(todo.len());
            for (k, &i) in todo.iter().enumerate() {
                let f = self.sdf[i];
                if f.abs() <= tolerance {
                    continue;
                }
                let rows = self.query_jacobian(i, &j[k * dj..(k + 1) * dj]);
                let grad = posed_gradient(&rows, &g[k * d..(k + 1) * d]);
                // No direction where the posed SDF is flat (a fold): stay.
                if dot(grad, grad) < 1e-12 {
                    continue;
                }
                let dx = self.limited(grad.map(|v| v * f / dot(grad, grad)));
                (0..3).for_each(|a| self.x[i][a] += dx[a]);
                next.push(i);
            }
            todo = next;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Grid, evaluate_dense, marching_cubes};

    /// A sphere of radius 0.5 whose one hyper coordinate grows it (F = |q| - 0.5 - h), under a
    /// smooth deformation of strength `t`: offset = t (0.06 sin 3y, 0.04 x, 0.05 z cos 2x),
    /// hyper = 0.03 t (y + 0.5).
    struct Sphere {
        t: f32,
    }

    impl BackwardFrame for Sphere {
        fn n_hyper(&self) -> usize {
            1
        }

        fn deform(&self, points: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>) {
            let t = self.t;
            let mut out = Vec::new();
            let mut jac = Vec::new();
            for p in points.chunks_exact(3) {
                let [x, y, z] = [p[0], p[1], p[2]];
                out.extend([
                    t * 0.06 * (3.0 * y).sin(),
                    t * 0.04 * x,
                    t * 0.05 * z * (2.0 * x).cos(),
                    t * 0.03 * (y + 0.5),
                ]);
                jac.extend(
                    [
                        [0.0, t * 0.18 * (3.0 * y).cos(), 0.0],
                        [t * 0.04, 0.0, 0.0],
                        [
                            -t * 0.1 * z * (2.0 * x).sin(),
                            0.0,
                            t * 0.05 * (2.0 * x).cos(),
                        ],
                        [0.0, t * 0.03, 0.0],
                    ]
                    .into_iter()
                    .flatten(),
                );
            }
            (out, jacobian.then_some(jac))
        }

        fn canonical_sdf(&self, q: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>) {
            let mut sdf = Vec::new();
            let mut grad = Vec::new();
            for q in q.chunks_exact(4) {
                let r = norm([q[0], q[1], q[2]]);
                sdf.push(r - 0.5 - q[3]);
                grad.extend([q[0] / r, q[1] / r, q[2] / r, -1.0]);
            }
            (sdf, gradient.then_some(grad))
        }
    }

    impl Sphere {
        fn posed_sdf(&self, p: [f32; 3]) -> f32 {
            let (out, _) = self.deform(&p, false);
            let q = [p[0] + out[0], p[1] + out[1], p[2] + out[2], out[3]];
            self.canonical_sdf(&q, false).0[0]
        }
    }

    /// The canonical sphere (F at hyper 0) as the template, on a 41^3 grid.
    fn tracker() -> CorrespondenceTracker {
        let grid = Grid {
            min: [-0.8; 3],
            max: [0.8; 3],
            resolution: 41,
        };
        let values = evaluate_dense(&grid, &mut |p: &[[f32; 3]]| {
            Ok::<_, std::convert::Infallible>(p.iter().map(|&q| norm(q) - 0.5).collect())
        })
        .unwrap();
        let mesh = marching_cubes(&grid, &values).unwrap();
        let weights = vec![(1.0, [0.0; 3]); mesh.positions.len()];
        let h = grid.spacing()[0];
        CorrespondenceTracker::new(mesh, weights, 1e-5, 1, Default::default(), h)
    }

    #[test]
    fn tracked_vertices_lie_on_the_posed_surface_and_keep_their_canonical_points() {
        let mut tracker = tracker();
        let h = tracker.spacing;
        let canonical = tracker.canonical.clone();
        for step in 1..=10 {
            let frame = Sphere {
                t: step as f32 / 10.0,
            };
            let (mesh, stats) = tracker.track(&frame);
            assert_eq!(mesh.faces, tracker.template.faces, "one topology");
            assert_eq!(stats.failed, 0, "{stats:?}");
            assert_eq!(stats.flipped_faces, 0);
            for (p, c) in mesh.positions.iter().zip(&canonical) {
                let f = frame.posed_sdf(*p);
                assert!(f.abs() <= 0.03 * h, "|SDF| {f} at {p:?}");
                // The surface moved radially under c (the hyper coordinate grows the sphere):
                // the canonical point keeps its direction.
                let (out, _) = frame.deform(p, false);
                let q = [0, 1, 2].map(|a| p[a] + out[a]);
                let cos = (q[0] * c[0] + q[1] * c[1] + q[2] * c[2]) / (norm(q) * norm(*c));
                assert!(
                    cos > 1.0 - 1e-4,
                    "direction moved by {} rad",
                    cos.min(1.0).acos()
                );
            }
            assert!(stats.max_abs_sdf <= 0.03 * h && stats.min_angle_degrees > 0.0);
        }
    }

    #[test]
    fn vertices_return_where_they_started_and_a_reset_frame_matches_a_tracked_one() {
        let mut tracker = tracker();
        let h = tracker.spacing;
        let start = tracker.template.positions.clone();
        let mut last = None;
        for step in (0..=20).chain((0..20).rev()) {
            last = Some(tracker.track(&Sphere {
                t: step as f32 / 20.0,
            }));
        }
        let (mesh, _) = last.unwrap();
        let drift = mesh
            .positions
            .iter()
            .zip(&start)
            .map(|(a, b)| norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]))
            .fold(0.0f32, f32::max);
        assert!(drift <= 0.05 * h, "drift {drift} over 41 frames");

        let frame = Sphere { t: 0.7 };
        let (tracked, _) = tracker.track(&frame);
        tracker.reset();
        let (cold, stats) = tracker.track(&frame);
        assert_eq!(stats.failed, 0);
        let apart = tracked
            .positions
            .iter()
            .zip(&cold.positions)
            .map(|(a, b)| norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]))
            .fold(0.0f32, f32::max);
        // A cold start anchors each vertex where its step onto the surface lands, a warm one
        // keeps the anchor of the first frame: the two agree to a fraction of a cell.
        assert!(apart <= 0.1 * h, "warm and cold starts {apart} apart");
    }

    #[test]
    fn a_restored_state_continues_as_the_uninterrupted_tracker_did() {
        let frames: Vec<Sphere> = (0..12).map(|k| Sphere { t: k as f32 / 11.0 }).collect();
        let mut whole = tracker();
        let mut resumed = tracker();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.safetensors");
        for (k, frame) in frames.iter().enumerate() {
            if k == 6 {
                let state = whole.state();
                let named: Vec<(&str, &HostTensor)> = state.iter().map(|(k, t)| (*k, t)).collect();
                facetalk_tensor::write_safetensors(&path, &named, Default::default()).unwrap();
                let file = TensorFile::open(&path).unwrap();
                resumed.restore(&file).unwrap();
            }
            let (a, _) = whole.track(frame);
            if k >= 6 {
                let (b, _) = resumed.track(frame);
                assert_eq!(a.positions, b.positions, "frame {k}");
            }
        }

        // A state of another template is refused, naming the tensor.
        let mut other = CorrespondenceTracker::new(
            whole.template.clone(),
            vec![(0.0, [0.0; 3]); whole.template.positions.len()],
            0.5,
            1,
            CorrespondenceConfig::default(),
            whole.spacing,
        );
        let file = TensorFile::open(&path).unwrap();
        let error = other.restore(&file).unwrap_err().to_string();
        assert!(error.contains("`x`") && error.contains("[0, 3]"), "{error}");

        // A value that is not finite is refused, naming the tensor.
        let mut state = whole.state();
        state[1].1.data[4] = f32::NAN;
        let named: Vec<(&str, &HostTensor)> = state.iter().map(|(k, t)| (*k, t)).collect();
        facetalk_tensor::write_safetensors(&path, &named, Default::default()).unwrap();
        let file = TensorFile::open(&path).unwrap();
        let error = resumed.restore(&file).unwrap_err().to_string();
        assert!(
            error.contains("`anchor`") && error.contains("not finite"),
            "{error}"
        );
    }

    #[test]
    fn a_fold_is_counted_and_filled_from_the_neighbours() {
        // A deformation whose Jacobian folds space near x = 0: offset_x = -2 x exp(-x^2/s^2)
        // (d/dx = -2 at 0, det(I + J) < 0), hyper 0.
        struct Fold;
        impl BackwardFrame for Fold {
            fn n_hyper(&self) -> usize {
                1
            }
            fn deform(&self, p: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>) {
                let s2 = 0.01f32;
                let mut out = Vec::new();
                let mut jac = Vec::new();
                for p in p.chunks_exact(3) {
                    let g = (-p[0] * p[0] / s2).exp();
                    out.extend([-2.0 * p[0] * g, 0.0, 0.0, 0.0]);
                    let d = -2.0 * g * (1.0 - 2.0 * p[0] * p[0] / s2);
                    jac.extend([d, 0.0, 0.0]);
                    jac.extend([0.0; 9]);
                }
                (out, jacobian.then_some(jac))
            }
            fn canonical_sdf(&self, q: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>) {
                Sphere { t: 0.0 }.canonical_sdf(q, gradient)
            }
        }
        let mut tracker = tracker();
        let (mesh, stats) = tracker.track(&Fold);
        assert!(
            stats.failed > 0 && stats.failed < stats.active / 4,
            "{stats:?}"
        );
        assert_eq!(mesh.positions.len(), tracker.template.positions.len());
        assert!(mesh.positions.iter().flatten().all(|v| v.is_finite()));
        // The failed start from the template in the next frame; the rest are tracked.
        let failed = stats.failed;
        let (_, stats) = tracker.track(&Fold);
        assert_eq!(stats.from_template, failed, "{stats:?}");
    }

    #[test]
    fn a_vertex_far_from_its_last_place_or_folding_a_face_is_rejected() {
        let mut tracker = tracker();
        let (mesh, _) = tracker.track(&Sphere { t: 0.5 });
        let last = tracker.last.clone().expect("a frame was tracked");
        assert!(
            tracker
                .discontinuous(&mesh.positions, Some(&last), &last.normals)
                .is_empty()
        );
        let n = tracker.x.len();
        let (far, folded) = (0, n / 2);
        let (v_far, v_folded) = (
            tracker.active[far] as usize,
            tracker.active[folded] as usize,
        );
        let mut positions = mesh.positions.clone();
        // 9 cells away (the limit is 8), tangentially; the other pulled through the sphere.
        let h = tracker.spacing;
        let p = positions[v_far];
        let t = tangents(p.map(|c| c / norm(p)))[0];
        positions[v_far] = [0, 1, 2].map(|a| p[a] + 9.0 * h * t[a]);
        tracker.x[far] = positions[v_far];
        positions[v_folded] = positions[v_folded].map(|c| -c);
        tracker.x[folded] = positions[v_folded];
        let found = tracker.discontinuous(&positions, Some(&last), &last.normals);
        assert!(found.contains(&far) && found.contains(&folded), "{found:?}");
        // Besides them, only the corners of the faces they turned over.
        let neighbours = |v: usize| {
            tracker.adjacency[tracker.offsets[v] as usize..tracker.offsets[v + 1] as usize]
                .iter()
                .map(|&u| tracker.slot[u as usize] as usize)
                .collect::<Vec<_>>()
        };
        let (near_far, near_folded) = (neighbours(v_far), neighbours(v_folded));
        assert!(
            found.iter().all(|i| [far, folded].contains(i)
                || near_far.contains(i)
                || near_folded.contains(i)),
            "{found:?}"
        );
        // In a first frame only faces count, against the template's.
        tracker.x[far] = mesh.positions[v_far];
        positions[v_far] = mesh.positions[v_far];
        let found = tracker.discontinuous(&positions, None, &tracker.template_face_normals);
        assert!(
            found.contains(&folded) && !found.contains(&far),
            "{found:?}"
        );
    }

    #[test]
    fn faces_left_turned_over_keep_their_corners_where_they_were() {
        let mut tracker = tracker();
        let (mesh, _) = tracker.track(&Sphere { t: 0.5 });
        let last = tracker.last.clone().expect("a frame was tracked");
        let folded = tracker.x.len() / 2;
        let v = tracker.active[folded] as usize;
        // Pulled through the sphere, and its neighbours pushed 0.3 cells along their normal.
        let mut positions = mesh.positions.clone();
        positions[v] = positions[v].map(|c| -c);
        let ring: Vec<usize> = tracker.adjacency
            [tracker.offsets[v] as usize..tracker.offsets[v + 1] as usize]
            .iter()
            .map(|&u| u as usize)
            .collect();
        let h = tracker.spacing;
        for &u in &ring {
            let p = positions[u];
            positions[u] = p.map(|c| c * (1.0 + 0.3 * h / norm(p)));
        }
        let held = tracker.hold_turned_over(&mut positions, &last, &last.normals);
        assert!(held.contains(&folded), "{held:?}");
        let mut still = vec![false; tracker.x.len()];
        tracker.turned_over(&positions, &last.normals, &mut still);
        assert!(still.iter().all(|s| !s), "no face turned over");
        assert_eq!(positions[v], last.positions[v]);
        // Only the folded vertex and the ring around it were held.
        assert!(
            held.iter()
                .all(|&i| i == folded || ring.contains(&(tracker.active[i] as usize))),
            "{held:?}"
        );
        assert!(held.iter().all(|&i| tracker.jacobian[i].is_none()));
    }

    #[test]
    fn a_tracked_vertex_that_cannot_follow_is_solved_again_from_the_template() {
        // Everything 75 cells away: more than the iterations' steps of at most 8 cells reach.
        struct Jump;
        impl BackwardFrame for Jump {
            fn n_hyper(&self) -> usize {
                1
            }
            fn deform(&self, p: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>) {
                let n = p.len() / 3;
                let out = (0..n).flat_map(|_| [3.0, 0.0, 0.0, 0.0]).collect();
                (out, jacobian.then(|| vec![0.0; n * 12]))
            }
            fn canonical_sdf(&self, q: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>) {
                Sphere { t: 0.0 }.canonical_sdf(q, gradient)
            }
        }
        let mut tracker = tracker();
        assert_eq!(tracker.track(&Sphere { t: 0.0 }).1.failed, 0);
        let (mesh, stats) = tracker.track(&Jump);
        assert_eq!(stats.restarted, stats.active, "{stats:?}");
        assert_eq!(stats.failed, stats.active, "{stats:?}");
        assert!(mesh.positions.iter().flatten().all(|v| v.is_finite()));
    }
}
