//! Meshes of a head model, frame by frame (paper Sec. 6, "Sequence Generation").
//!
//! Backward models: per frame, the posed SDF with the expression deformation scaled by the
//! facial smoothing weight w(x) (Eq. 15; offsets and hyper coordinates alike), meshed coarse to
//! fine. Where w(x) is below `reuse_below`, the deformation is dropped and the identity-only SDF
//! F_id([x, 0]) is used: it does not change between frames, so it is cached per grid point.
//! Between keyframes only the cells the surface crosses are evaluated, found by tracking it from
//! the previous frame ([`crate::tracking`]).
//! Or, the default for backward models on the CPU, correspondence tracking
//! ([`crate::correspondence`]): the identity's canonical surface meshed once, simplified to a
//! vertex budget, and each of its vertices found again in every frame, so every frame shares
//! its faces.
//! Forward models: the canonical mesh once per identity, then each frame moves its vertices by
//! w(v) x E(v) (constant topology: every frame shares the faces).

use burn::prelude::*;
use facetalk_nphm::{ExpressionState, HeadModel, HostPosedSdf, IdentityState, NphmError};
use facetalk_tensor::{HostTensor, TensorFile};
use serde::{Deserialize, Serialize};

use crate::{
    BackwardFrame, CorrespondenceConfig, CorrespondenceStats, CorrespondenceTracker,
    FacialSmoothing, Grid, Mesh, MeshError, NarrowBand, crossing_cells, evaluate_narrow_band,
    evaluate_tracked, marching_cubes, simplify,
};

/// How the frames of a backward model are meshed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Tracking {
    /// One template, the identity's canonical surface, whose vertices are found again in every
    /// frame ([`crate::correspondence`]): one topology for every frame and every format. Needs
    /// the model on host slices (the CPU); elsewhere meshing falls back to `isosurface`.
    #[default]
    Correspondence,
    /// Marching cubes of every frame, each with its own topology; between keyframes only the
    /// cells near the previous frame's surface are evaluated ([`crate::tracking`]).
    Isosurface,
}

impl Tracking {
    pub fn name(self) -> &'static str {
        match self {
            Self::Correspondence => "correspondence",
            Self::Isosurface => "isosurface",
        }
    }
}

// Left out of the settings' serialisation at its default, so fingerprints of earlier runs hold.
fn is_true(b: &bool) -> bool {
    *b
}

/// Settings of head meshing (`configs/mesh.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadMeshConfig {
    pub grid: Grid,
    pub band: NarrowBand,
    /// Facial smoothing; `None`: derived from the identity's anchors ([`smoothing_from_anchors`])
    /// where the model wants it ([`HeadModel::wants_facial_smoothing`]), else none.
    pub smoothing: Option<FacialSmoothing>,
    /// false: no facial smoothing even where the model wants it, the deformation at full
    /// weight everywhere (the paper's "without smoothing" ablation, Table 2).
    #[serde(skip_serializing_if = "is_true")]
    pub facial_smoothing: bool,
    /// Backward models: below this smoothing weight the identity-only SDF is reused (0: never).
    pub reuse_below: f32,
    /// Backward models: frames 0, N, 2N, ... are keyframes, meshed coarse to fine; the frames
    /// between follow the previous frame's surface (or are meshed coarse to fine where tracking
    /// loses it). 1: every frame coarse to fine; 0: only the first frame. The schedule is by
    /// frame index, so a run resumed from a keyframe meshes what an uninterrupted run does.
    /// Under correspondence tracking the vertices follow through keyframes (only the first
    /// frame starts from the template); a keyframe is where the tracker's state is saved, so a
    /// run resumed there continues as the uninterrupted one did ([`HeadMesher::tracking_state`]).
    pub keyframe_every: usize,
    /// Backward models: correspondence tracking (one topology) or per-frame isosurfaces.
    pub track: Tracking,
    pub correspondence: CorrespondenceConfig,
}

impl HeadMeshConfig {
    /// The keyframe at or before `frame`: where meshing must start to mesh `frame` as an
    /// uninterrupted run does.
    pub fn keyframe_before(&self, frame: usize) -> usize {
        match self.keyframe_every {
            0 => 0,
            every => frame - frame % every,
        }
    }
}

impl Default for HeadMeshConfig {
    fn default() -> Self {
        Self {
            grid: Grid::default(),
            band: NarrowBand::default(),
            smoothing: None,
            facial_smoothing: true,
            reuse_below: 1e-5,
            keyframe_every: 24,
            track: Tracking::default(),
            correspondence: CorrespondenceConfig::default(),
        }
    }
}

/// A default control centre and spread from an identity's anchors: the centroid of the frontal
/// half of the anchors (z above their median; the face looks along +z) on the mid-sagittal
/// plane, and per axis 1.5 x the largest distance of a frontal anchor from it. A face anchor then
/// has weight >= ~0.8, so chin, lips, eyes and brows keep their motion, while the weight falls
/// to ~0 over the neck and the back of the head.
pub fn smoothing_from_anchors(anchors: &[[f32; 3]]) -> FacialSmoothing {
    let mut z: Vec<f32> = anchors.iter().map(|a| a[2]).collect();
    z.sort_by(f32::total_cmp);
    let median = z[z.len() / 2];
    let front: Vec<&[f32; 3]> = anchors.iter().filter(|a| a[2] >= median).collect();
    let n = front.len() as f32;
    let mut center = [0.0f32; 3];
    for a in &front {
        for i in 0..3 {
            center[i] += a[i] / n;
        }
    }
    center[0] = 0.0;
    let sigma = [0, 1, 2].map(|i| {
        1.5 * front
            .iter()
            .map(|a| (a[i] - center[i]).abs())
            .fold(0.0f32, f32::max)
            .max(1e-3)
    });
    FacialSmoothing { center, sigma }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 after convert")
}

/// Meshes one identity over a sequence of frames.
pub struct HeadMesher<'m, M: HeadModel> {
    model: &'m M,
    identity: IdentityState,
    /// Backward NPHMs on the CPU: both networks on host slices, copied out once.
    host: Option<HostPosedSdf>,
    config: HeadMeshConfig,
    smoothing: Option<FacialSmoothing>,
    device: Device,
    /// Identity-only SDF per grid point (NaN: not computed yet), backward models.
    identity_sdf: Vec<f32>,
    /// Forward models: the canonical mesh, extracted once.
    canonical: Option<Mesh>,
    /// Backward models: the cells the last frame's surface crossed, and the index of the next
    /// frame.
    crossing: Vec<usize>,
    next_frame: usize,
    /// Backward models under correspondence tracking: the template and its vertices (made at
    /// the first frame), and whether the next frame starts from the template.
    correspondence: Option<CorrespondenceTracker>,
    restart: bool,
}

/// A backward NPHM under one expression code, on host slices, as correspondence tracking
/// queries it.
struct HostFrame<'a> {
    model: &'a HostPosedSdf,
    code: &'a [f32],
}

impl BackwardFrame for HostFrame<'_> {
    fn n_hyper(&self) -> usize {
        self.model.n_hyper()
    }

    fn deform(&self, points: &[f32], jacobian: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        if jacobian {
            let (out, j) = self.model.deform_with_jacobian(points, self.code);
            (out, Some(j))
        } else {
            let frame = vec![0; points.len() / 3];
            (self.model.deform(points, &frame, self.code), None)
        }
    }

    fn canonical_sdf(&self, queries: &[f32], gradient: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        if gradient {
            let (sdf, g) = self.model.canonical_sdf_with_gradient(queries);
            (sdf, Some(g))
        } else {
            (self.model.canonical_sdf(queries), None)
        }
    }
}

/// Per-frame cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStats {
    /// Points the full model (deformation + identity) was evaluated at.
    pub deformed_queries: usize,
    /// Identity-only queries (cached afterwards).
    pub identity_queries: usize,
    pub grid_points: usize,
    /// The frame followed the previous frame's surface or vertices (not a keyframe).
    pub tracked: bool,
    /// Correspondence tracking's account of the frame.
    pub correspondence: Option<CorrespondenceStats>,
}

impl<'m, M: HeadModel> HeadMesher<'m, M> {
    pub fn new(
        model: &'m M,
        identity: IdentityState,
        config: HeadMeshConfig,
        device: &Device,
    ) -> Result<Self, MeshError> {
        config.grid.validate()?;
        let anchors: Vec<[f32; 3]> = host(identity.anchors.clone())
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let smoothing = config
            .smoothing
            .or_else(|| {
                model
                    .wants_facial_smoothing()
                    .then(|| smoothing_from_anchors(&anchors))
            })
            .filter(|_| config.facial_smoothing);
        let host = model.host_posed_sdf(&identity)?;
        let variant = model.info().variant;
        if !variant.constant_topology()
            && config.track == Tracking::Correspondence
            && host.is_none()
        {
            tracing::warn!(
                "correspondence tracking needs the model on host slices (the CPU): meshing \
                 each frame's isosurface instead"
            );
        }
        Ok(Self {
            model,
            identity,
            host,
            config,
            smoothing,
            device: device.clone(),
            identity_sdf: Vec::new(),
            canonical: None,
            crossing: Vec::new(),
            next_frame: 0,
            correspondence: None,
            restart: true,
        })
    }

    /// Whether every frame shares one topology (the faces of the first): forward and
    /// parametric models, and backward models under correspondence tracking.
    pub fn constant_topology(&self) -> bool {
        self.model.info().variant.constant_topology() || self.tracks_correspondence()
    }

    fn tracks_correspondence(&self) -> bool {
        self.config.track == Tracking::Correspondence && self.host.is_some()
    }

    pub fn smoothing(&self) -> Option<FacialSmoothing> {
        self.smoothing
    }

    fn tensor(&self, points: &[[f32; 3]]) -> Tensor<2> {
        let flat: Vec<f32> = points.iter().flatten().copied().collect();
        Tensor::from_data(TensorData::new(flat, [points.len(), 3]), &self.device)
    }

    fn weights(&self, points: &[[f32; 3]]) -> Vec<f32> {
        match &self.smoothing {
            Some(s) => s.weights(&self.config.grid, points),
            None => vec![1.0; points.len()],
        }
    }

    /// Continues at frame `index`, as if the frames before it had been meshed: a keyframe, or
    /// a frame whose predecessors since [`HeadMeshConfig::keyframe_before`] follow. Under
    /// correspondence tracking that is frame 0, or a keyframe with its saved state
    /// ([`Self::seek_restored`]).
    pub fn seek(&mut self, index: usize) {
        self.next_frame = index;
        self.crossing.clear();
        self.restart = true;
    }

    /// Whether the mesher carries state across keyframes (correspondence tracking), which
    /// [`Self::tracking_state`] saves and [`Self::seek_restored`] restores.
    pub fn carries_state(&self) -> bool {
        self.tracks_correspondence()
    }

    /// The state to continue from at the next frame, as named tensors (None before the
    /// first frame, or without correspondence tracking).
    pub fn tracking_state(&self) -> Option<Vec<(&'static str, HostTensor)>> {
        self.correspondence.as_ref().map(|t| t.state())
    }

    /// Continues at frame `index` from `state`, a [`Self::tracking_state`] saved before that
    /// frame by a run of the same model, identity and config.
    pub fn seek_restored(&mut self, index: usize, state: &TensorFile) -> Result<(), MeshError> {
        if !self.tracks_correspondence() {
            self.seek(index);
            return Ok(());
        }
        if self.correspondence.is_none() {
            self.correspondence = Some(self.template()?);
        }
        self.correspondence
            .as_mut()
            .expect("made above")
            .restore(state)?;
        self.next_frame = index;
        self.restart = false;
        Ok(())
    }

    /// The mesh of the next frame (frame 0 first, or where [`Self::seek`] put it), with
    /// expression code `code`.
    pub fn frame(&mut self, code: Tensor<1>) -> Result<(Mesh, FrameStats), MeshError> {
        let result = self.frame_at(code);
        self.next_frame += 1;
        result
    }

    fn frame_at(&mut self, code: Tensor<1>) -> Result<(Mesh, FrameStats), MeshError> {
        let code_values = host(code.clone());
        let expression = self.model.expression(&self.identity, code)?;
        if self.model.info().variant.constant_topology() {
            self.forward_frame(&expression)
        } else if self.tracks_correspondence() {
            self.correspondence_frame(&code_values)
        } else {
            self.backward_frame(&expression, &code_values)
        }
    }

    /// The identity's canonical surface, F_id([x, 0]) = 0, coarse to fine (the forward path's
    /// canonical mesh), simplified, as correspondence tracking's template.
    fn template(&mut self) -> Result<CorrespondenceTracker, MeshError> {
        let grid = self.config.grid;
        let mut sdf = |points: &[[f32; 3]]| self.identity_only_sdf(points);
        let (values, _) = evaluate_narrow_band(&grid, &self.config.band, &mut sdf)?;
        let canonical = marching_cubes(&grid, &values)?;
        let (template, _) = simplify(&canonical, self.config.correspondence.vertices);
        tracing::info!(
            vertices = template.positions.len(),
            from = canonical.positions.len(),
            "correspondence template: the canonical surface"
        );
        let weights = match &self.smoothing {
            Some(s) => s.weights_with_gradient(&grid, &template.positions),
            None => vec![(1.0, [0.0; 3]); template.positions.len()],
        };
        let spacing = grid.spacing().into_iter().fold(f32::INFINITY, f32::min);
        let n_hyper = self.model.info().n_hyper;
        Ok(CorrespondenceTracker::new(
            template,
            weights,
            self.config.reuse_below,
            n_hyper,
            self.config.correspondence,
            spacing,
        ))
    }

    fn correspondence_frame(&mut self, code: &[f32]) -> Result<(Mesh, FrameStats), MeshError> {
        if self.correspondence.is_none() {
            self.correspondence = Some(self.template()?);
        }
        // Only a restart starts from the template: keyframes follow too (their state saved).
        let keyframe = self.restart;
        self.restart = false;
        let host = self
            .host
            .as_ref()
            .expect("correspondence tracking runs on host slices");
        let tracker = self.correspondence.as_mut().expect("made above");
        if keyframe {
            tracker.reset();
        }
        let (mesh, stats) = tracker.track(&HostFrame { model: host, code });
        if stats.failed > 0 {
            tracing::debug!(
                frame = self.next_frame,
                failed = stats.failed,
                "correspondence: vertices moved with their neighbours"
            );
        }
        Ok((
            mesh,
            FrameStats {
                deformed_queries: stats.deformations,
                identity_queries: 0,
                grid_points: self.config.grid.len(),
                tracked: !keyframe,
                correspondence: Some(stats),
            },
        ))
    }

    /// SDF of the smoothed posed head at `points`: F_id([x + w d, w h]), `code` the
    /// expression's code.
    fn smoothed_sdf(
        &self,
        points: &[[f32; 3]],
        weights: &[f32],
        expression: &ExpressionState,
        code: &[f32],
    ) -> Result<Vec<f32>, NphmError> {
        if let Some(h) = &self.host {
            let flat: Vec<f32> = points.iter().flatten().copied().collect();
            let mut q = h.deform(&flat, &vec![0; points.len()], code);
            let width = q.len() / points.len().max(1);
            for ((row, p), &w) in q.chunks_exact_mut(width).zip(points).zip(weights) {
                row.iter_mut().for_each(|v| *v *= w);
                row[..3].iter_mut().zip(p).for_each(|(v, x)| *v += x);
            }
            return Ok(h.canonical_sdf(&q));
        }
        let x = self.tensor(points);
        let d = self.model.deform(x.clone(), expression)?;
        let w = Tensor::<1>::from_data(
            TensorData::new(weights.to_vec(), [weights.len()]),
            &self.device,
        )
        .unsqueeze_dim::<2>(1);
        let mut parts = vec![x + d.offsets * w.clone()];
        if let Some(h) = d.hyper {
            parts.push(h * w);
        }
        Ok(host(
            self.model
                .canonical_sdf(Tensor::cat(parts, 1), &self.identity)?,
        ))
    }

    fn identity_only_sdf(&self, points: &[[f32; 3]]) -> Result<Vec<f32>, NphmError> {
        let n_hyper = self.model.info().n_hyper;
        if let Some(h) = &self.host {
            let q: Vec<f32> = points
                .iter()
                .flat_map(|p| p.iter().copied().chain(std::iter::repeat_n(0.0, n_hyper)))
                .collect();
            return Ok(h.canonical_sdf(&q));
        }
        let x = self.tensor(points);
        let q = if n_hyper > 0 {
            Tensor::cat(
                vec![x, Tensor::zeros([points.len(), n_hyper], &self.device)],
                1,
            )
        } else {
            x
        };
        Ok(host(self.model.canonical_sdf(q, &self.identity)?))
    }

    fn backward_frame(
        &mut self,
        expression: &ExpressionState,
        code: &[f32],
    ) -> Result<(Mesh, FrameStats), MeshError> {
        let grid = self.config.grid;
        if self.identity_sdf.len() != grid.len() {
            self.identity_sdf = vec![f32::NAN; grid.len()];
        }
        let (mut deformed_queries, mut identity_queries) = (0, 0);
        let reuse_below = self.config.reuse_below;
        let mut cache = std::mem::take(&mut self.identity_sdf);
        let result = {
            let this = &*self;
            let mut sdf = |points: &[[f32; 3]]| -> Result<Vec<f32>, NphmError> {
                let weights = this.weights(points);
                let mut out = vec![0.0f32; points.len()];
                let (mut full, mut ident): (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
                for (n, (&w, p)) in weights.iter().zip(points).enumerate() {
                    if w >= reuse_below {
                        full.push(n);
                        continue;
                    }
                    let idx = grid.index_of(p);
                    if cache[idx].is_nan() {
                        ident.push(n);
                    } else {
                        out[n] = cache[idx];
                    }
                }
                if !full.is_empty() {
                    let pts: Vec<[f32; 3]> = full.iter().map(|&n| points[n]).collect();
                    let ws: Vec<f32> = full.iter().map(|&n| weights[n]).collect();
                    for (&n, v) in full
                        .iter()
                        .zip(this.smoothed_sdf(&pts, &ws, expression, code)?)
                    {
                        out[n] = v;
                    }
                    deformed_queries += full.len();
                }
                if !ident.is_empty() {
                    let pts: Vec<[f32; 3]> = ident.iter().map(|&n| points[n]).collect();
                    for (&n, v) in ident.iter().zip(this.identity_only_sdf(&pts)?) {
                        out[n] = v;
                        cache[grid.index_of(&points[n])] = v;
                    }
                    identity_queries += ident.len();
                }
                Ok(out)
            };
            let keyframe = this.crossing.is_empty()
                || this.config.keyframe_before(this.next_frame) == this.next_frame;
            let tracked = if keyframe {
                None
            } else {
                evaluate_tracked(&grid, &this.crossing, &mut sdf)?
            };
            match tracked {
                Some(t) => Ok((t.values, Some(t.crossing))),
                None => {
                    if !keyframe {
                        tracing::debug!(
                            "surface tracking lost the surface; meshing coarse to fine"
                        );
                    }
                    evaluate_narrow_band(&grid, &this.config.band, &mut sdf)
                        .map(|(values, _)| (values, None))
                }
            }
        };
        self.identity_sdf = cache;
        let (values, crossing): (Vec<f32>, Option<Vec<usize>>) = result?;
        let tracked = crossing.is_some();
        self.crossing = crossing.unwrap_or_else(|| crossing_cells(&grid, &values));
        let mesh = marching_cubes(&grid, &values)?;
        Ok((
            mesh,
            FrameStats {
                deformed_queries,
                identity_queries,
                grid_points: grid.len(),
                tracked,
                correspondence: None,
            },
        ))
    }

    fn forward_frame(
        &mut self,
        expression: &ExpressionState,
    ) -> Result<(Mesh, FrameStats), MeshError> {
        let grid = self.config.grid;
        let mut identity_queries = 0;
        if self.canonical.is_none() {
            let mut sdf = |points: &[[f32; 3]]| -> Result<Vec<f32>, NphmError> {
                identity_queries += points.len();
                self.identity_only_sdf(points)
            };
            let (values, _) = evaluate_narrow_band(&grid, &self.config.band, &mut sdf)?;
            self.canonical = Some(marching_cubes(&grid, &values)?);
        }
        let canonical = self.canonical.as_ref().expect("extracted above");
        let weights = self.weights(&canonical.positions);
        let d = self
            .model
            .deform(self.tensor(&canonical.positions), expression)?;
        let offsets = host(d.offsets);
        let mesh = canonical.with_positions(
            canonical
                .positions
                .iter()
                .zip(offsets.chunks_exact(3))
                .zip(&weights)
                .map(|((p, o), &w)| [p[0] + w * o[0], p[1] + w * o[1], p[2] + w * o[2]])
                .collect(),
        );
        let deformed_queries = mesh.positions.len();
        Ok((
            mesh,
            FrameStats {
                deformed_queries,
                identity_queries,
                grid_points: grid.len(),
                tracked: false,
                correspondence: None,
            },
        ))
    }
}
