//! Lip sync of one clip: the mouth opening per frame and its jitter; against a truth sequence
//! of the same frames, the correlation of the openings and the lip vertex error; against
//! phoneme timings, how often the lips close at p / b / m; over samples of the same audio, the
//! diversity by face region.

use std::collections::BTreeMap;
use std::ops::Range;

use facetalk_mesh::Mesh;
use facetalk_nphm::parametric::JAW_OPEN;
use facetalk_synth::articulation::articulate;
use facetalk_tensor::HostTensor;
use serde::{Deserialize, Serialize};

use crate::diversity::{diversity, relative_diversity};
use crate::error::{EvalError, Result};
use crate::mouth::{
    MouthWindow, jitter, lip_vertex_error_mm, lip_vertices, mouth_opening_mm, pearson,
};
use crate::surface::distances_to_mesh;

/// `metrics.json` of `facetalk evaluate`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClipMetrics {
    pub fps: f64,
    pub frames: usize,
    pub mouth_opening_mm: Vec<f32>,
    /// Mean absolute and RMS change of the opening between frames (mm per frame).
    pub jitter_mm: [f32; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<TruthMetrics>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bilabial_closure: Option<Closure>,
    /// Against the phoneme timings alone, for recordings without truth meshes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timings: Option<TimingMetrics>,
    /// Paper Eq. 20 over samples of the same audio, overall (`all`) and per face region, with
    /// each one's relative diversity (`NAME_relative`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diversity: Option<BTreeMap<String, f32>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TruthMetrics {
    pub mouth_opening_mm: Vec<f32>,
    /// Pearson correlation of the two openings.
    pub correlation: f32,
    /// FaceFormer's lip vertex error (mm), where the two share a topology.
    pub lip_vertex_error_mm: Option<f32>,
    pub jitter_mm: [f32; 2],
    /// The whole surface against the truth's, frame by frame (vertices to vertices); absent
    /// in files written before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface: Option<SurfaceMetrics>,
}

/// Chamfer distance (mm; each mesh's vertices to the other's triangles) and normal consistency
/// (nearest vertices) of each frame's mesh against the truth's.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SurfaceMetrics {
    pub chamfer_mm: Vec<f32>,
    pub normal_consistency: Vec<f32>,
    pub mean_chamfer_mm: f32,
    pub max_chamfer_mm: f32,
    pub mean_normal_consistency: f32,
}

impl SurfaceMetrics {
    pub fn measure(meshes: &[Mesh], truth: &[Mesh], mm: f32) -> Self {
        let (chamfer_mm, normal_consistency): (Vec<f32>, Vec<f32>) = meshes
            .iter()
            .zip(truth)
            .map(|(m, t)| {
                let c = crate::surface::chamfer(
                    &m.positions,
                    &t.positions,
                    Some((&m.normals, &t.normals)),
                );
                // Distances to the other's triangles where there are any (vertex to vertex
                // counts the vertex spacing as error).
                let chamfer = if m.faces.is_empty() || t.faces.is_empty() {
                    c.mean
                } else {
                    let mean = |v: Vec<f32>| {
                        v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64
                    };
                    let there = mean(distances_to_mesh(&m.positions, &t.positions, &t.faces));
                    let back = mean(distances_to_mesh(&t.positions, &m.positions, &m.faces));
                    0.5 * (there + back)
                };
                (
                    (chamfer / mm as f64) as f32,
                    c.normal_consistency.unwrap_or(f64::NAN) as f32,
                )
            })
            .unzip();
        let n = chamfer_mm.len().max(1) as f32;
        Self {
            mean_chamfer_mm: chamfer_mm.iter().sum::<f32>() / n,
            max_chamfer_mm: chamfer_mm.iter().copied().fold(0.0, f32::max),
            mean_normal_consistency: normal_consistency.iter().sum::<f32>() / n,
            chamfer_mm,
            normal_consistency,
        }
    }
}

/// The mouth opening measured against the jaw opening the synthetic world's articulation rule
/// gives the phoneme timings ([`timing_opening`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TimingMetrics {
    /// The rule's jaw opening per frame (0 closed, 1 an open vowel).
    pub jaw_open: Vec<f32>,
    /// Pearson correlation of the measured opening with it.
    pub correlation: f32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Closure {
    pub threshold_mm: f32,
    pub bilabials: usize,
    pub closed: usize,
    pub fraction: f32,
    /// The same on the truth sequence, where given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_fraction: Option<f32>,
}

/// `(start_ms, end_ms)` of every p / b / m in phoneme timings (`(start_ms, phoneme)` rows, as
/// `facetalk_synth::read_phonemes` reads them; the last phoneme lasts 80 ms).
pub fn bilabials(rows: &[(u32, String)]) -> Vec<(f64, f64)> {
    rows.iter()
        .enumerate()
        .filter(|(_, (_, p))| matches!(p.as_str(), "p" | "b" | "m"))
        .map(|(i, (start, _))| {
            let end = rows.get(i + 1).map_or(*start + 80, |r| r.0);
            (f64::from(*start), f64::from(end))
        })
        .collect()
}

/// The jaw opening the articulation rule (`facetalk_synth::articulation`) gives phoneme timings,
/// per frame of a clip of `frames` at `fps`: vowels open the jaw, p / b / m and pauses close
/// it, other consonants half-way, with the rule's coarticulation. It scores a recording that
/// has timings but no truth meshes (a forced alignment of a person's speech): the correlation
/// is scale-free, so the rule's units do not matter.
pub fn timing_opening(rows: &[(u32, String)], frames: usize, fps: f64) -> Vec<f32> {
    // The seed only draws blinks and brows, not the mouth.
    articulate(rows, frames as f64 / fps, fps, 0)
        .iter()
        .map(|p| p[JAW_OPEN])
        .collect()
}

/// How many of `spans` (ms) the opening reaches `closed_mm` within, over the spans' frames.
pub fn closed_at(opening: &[f32], spans: &[(f64, f64)], fps: f64, closed_mm: f32) -> usize {
    spans
        .iter()
        .filter(|(s, e)| {
            let first = (s * fps / 1000.0).floor() as usize;
            let last = ((e * fps / 1000.0).ceil() as usize).max(first + 1);
            opening
                .get(first.min(opening.len())..last.min(opening.len()))
                .is_some_and(|w| w.iter().any(|&o| o <= closed_mm))
        })
        .count()
}

impl ClipMetrics {
    /// Measures `meshes` at `fps`; with `truth` (a sequence of the same frames) and `phonemes`
    /// timings where given. Lips count as closed at a bilabial at `closed_mm` or less.
    pub fn measure(
        meshes: &[Mesh],
        window: &MouthWindow,
        fps: f64,
        truth: Option<&[Mesh]>,
        phonemes: Option<&[(u32, String)]>,
        closed_mm: f32,
    ) -> Result<Self> {
        if meshes.is_empty() {
            return Err(EvalError::Invalid("the sequence has no frames".into()));
        }
        if !(closed_mm.is_finite() && closed_mm >= 0.0) {
            return Err(EvalError::Invalid(format!(
                "the closure threshold must be a non-negative number of mm, got {closed_mm}"
            )));
        }
        let opening: Vec<f32> = meshes.iter().map(|m| mouth_opening_mm(m, window)).collect();
        let (j_abs, j_rms) = jitter(&opening);
        let truth = match truth {
            None => None,
            Some(t) if t.len() != meshes.len() => {
                return Err(EvalError::Invalid(format!(
                    "the sequence has {} frames, its truth {}",
                    meshes.len(),
                    t.len()
                )));
            }
            Some(t) => {
                let t_open: Vec<f32> = t.iter().map(|m| mouth_opening_mm(m, window)).collect();
                let same_topology = t[0].positions.len() == meshes[0].positions.len()
                    && t[0].faces == meshes[0].faces;
                let lve = same_topology
                    .then(|| lip_vertex_error_mm(meshes, t, &lip_vertices(&t[0], window), window));
                let (a, r) = jitter(&t_open);
                Some(TruthMetrics {
                    correlation: pearson(&opening, &t_open),
                    mouth_opening_mm: t_open,
                    lip_vertex_error_mm: lve,
                    jitter_mm: [a, r],
                    surface: Some(SurfaceMetrics::measure(meshes, t, window.mm)),
                })
            }
        };
        let bilabial_closure = phonemes.map(|rows| {
            let spans = bilabials(rows);
            let closed = closed_at(&opening, &spans, fps, closed_mm);
            let n = spans.len();
            Closure {
                threshold_mm: closed_mm,
                bilabials: n,
                closed,
                fraction: if n == 0 {
                    0.0
                } else {
                    closed as f32 / n as f32
                },
                truth_fraction: truth.as_ref().map(|t| {
                    closed_at(&t.mouth_opening_mm, &spans, fps, closed_mm) as f32 / n.max(1) as f32
                }),
            }
        });
        let timings = phonemes.map(|rows| {
            let jaw_open = timing_opening(rows, opening.len(), fps);
            TimingMetrics {
                correlation: pearson(&opening, &jaw_open),
                jaw_open,
            }
        });
        Ok(Self {
            fps,
            frames: meshes.len(),
            timings,
            mouth_opening_mm: opening,
            jitter_mm: [j_abs, j_rms],
            truth,
            bilabial_closure,
            diversity: None,
        })
    }
}

/// Eq. 20 over `samples` (K >= 2 code sequences of one audio, one shape) overall and over each
/// of `regions`, with each one's relative diversity (`NAME_relative`).
pub fn diversity_by_region(
    samples: &[HostTensor],
    regions: &[(&str, Range<usize>)],
) -> Result<BTreeMap<String, f32>> {
    let d = samples
        .first()
        .map_or(0, |c| c.shape.get(1).copied().unwrap_or(0));
    let mut out = BTreeMap::new();
    let all = [("all", 0..d)];
    for (name, dims) in all.iter().chain(regions) {
        let score = diversity(samples, dims.clone()).ok_or_else(|| {
            EvalError::Invalid(format!(
                "diversity needs two or more code sequences of one shape, found {:?}",
                samples.iter().map(|c| c.shape.clone()).collect::<Vec<_>>()
            ))
        })?;
        if let Some(relative) = relative_diversity(samples, dims.clone()) {
            out.insert(format!("{name}_relative"), relative);
        }
        out.insert(name.to_string(), score);
    }
    Ok(out)
}

/// Where the face regions of [`vertex_diversity_by_region`] lie, from the mouth centre (mm):
/// the mouth within MOUTH_RADIUS_MM of it; the upper face (eyes, lids, brows) from
/// UPPER_FACE_MM.0 to UPPER_FACE_MM.1 above it, no further behind it than UPPER_FACE_BEHIND_MM
/// and within UPPER_FACE_HALF_WIDTH_MM of the midline.
const MOUTH_RADIUS_MM: f32 = 25.0;
const UPPER_FACE_MM: (f32, f32) = (45.0, 110.0);
const UPPER_FACE_BEHIND_MM: f32 = 40.0;
const UPPER_FACE_HALF_WIDTH_MM: f32 = 60.0;

/// Eq. 20 over mesh sequences of one topology (samples of one audio; for a head model whose
/// code names no face regions, e.g. a learned NPHM meshed by correspondence tracking): each
/// frame's "code" is its vertices' positions in millimetres, over the mouth and the upper face
/// (regions by the mouth geometry, see MOUTH_RADIUS_MM). Keys as [`diversity_by_region`]:
/// `all` (both regions), `mouth`, `upper_face`, each with `_relative`.
pub fn vertex_diversity_by_region(
    samples: &[Vec<Mesh>],
    mouth: &facetalk_nphm::MouthGeometry,
) -> Result<BTreeMap<String, f32>> {
    let first = samples
        .first()
        .and_then(|s| s.first())
        .ok_or_else(|| EvalError::Invalid("diversity needs sample meshes".into()))?;
    let (frames, vertices) = (samples[0].len(), first.positions.len());
    if let Some((k, s)) = samples
        .iter()
        .enumerate()
        .find(|(_, s)| s.len() != frames || s.iter().any(|m| m.positions.len() != vertices))
    {
        return Err(EvalError::Invalid(format!(
            "diversity on meshes needs one topology and the same frames in every sample: \
             sample 0 has {frames} frames of {vertices} vertices, sample {k} {} frames of {:?}",
            s.len(),
            s.first().map(|m| m.positions.len())
        )));
    }
    let c = mouth.centre;
    let mm = |p: [f32; 3]| [0, 1, 2].map(|a| (p[a] - c[a]) / mouth.mm);
    let relative: Vec<[f32; 3]> = first.positions.iter().map(|&p| mm(p)).collect();
    let in_mouth = |d: &[f32; 3]| d.iter().map(|v| v * v).sum::<f32>().sqrt() <= MOUTH_RADIUS_MM;
    let in_upper_face = |d: &[f32; 3]| {
        d[1] >= UPPER_FACE_MM.0
            && d[1] <= UPPER_FACE_MM.1
            && d[2] >= -UPPER_FACE_BEHIND_MM
            && d[0].abs() <= UPPER_FACE_HALF_WIDTH_MM
    };
    let mouth_vertices: Vec<usize> = (0..vertices).filter(|&v| in_mouth(&relative[v])).collect();
    let upper_vertices: Vec<usize> = (0..vertices)
        .filter(|&v| in_upper_face(&relative[v]))
        .collect();
    let order: Vec<usize> = mouth_vertices
        .iter()
        .chain(&upper_vertices)
        .copied()
        .collect();
    let d = 3 * order.len();
    let codes: Vec<HostTensor> = samples
        .iter()
        .map(|s| {
            let data = s
                .iter()
                .flat_map(|m| {
                    order
                        .iter()
                        .flat_map(|&v| m.positions[v].map(|x| x / mouth.mm))
                })
                .collect();
            HostTensor::new(vec![frames, d], data)
        })
        .collect();
    let m = 3 * mouth_vertices.len();
    diversity_by_region(&codes, &[("mouth", 0..m), ("upper_face", m..d)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_that_differ_at_the_brows_are_diverse_there_and_not_at_the_mouth() {
        let mouth = facetalk_nphm::MouthGeometry {
            hinge: [0.0, -0.1],
            centre: [0.0, -0.2, 0.3],
            mm: 0.004,
        };
        // Three vertices (model units): at the mouth, at a brow (80 mm above, 20 mm behind),
        // at the back of the head.
        let at = |mm: [f32; 3]| [0, 1, 2].map(|a| mouth.centre[a] + mm[a] * mouth.mm);
        let template = [
            at([5.0, 0.0, 0.0]),
            at([30.0, 80.0, -20.0]),
            at([0.0, 50.0, -150.0]),
        ];
        // The jaw moves alike in both samples; the brow rises in one of them; the back of the
        // head differs too, but lies in no region.
        let sample = |brow: f32, back: f32| -> Vec<Mesh> {
            (0..4)
                .map(|f| {
                    let t = f as f32;
                    let mut p = template;
                    p[0][1] -= 2.0 * t * mouth.mm;
                    p[1][1] += brow * t * mouth.mm;
                    p[2][0] += back * mouth.mm;
                    Mesh {
                        positions: p.to_vec(),
                        normals: Vec::new(),
                        faces: Vec::new(),
                    }
                })
                .collect()
        };
        let d = vertex_diversity_by_region(&[sample(0.0, 0.0), sample(1.0, 9.0)], &mouth).unwrap();
        assert!(d["mouth"].abs() < 1e-4, "{d:?}");
        // Per frame the brows are t mm apart (0, 1, 2, 3), both orders of the pair, over K = 2.
        assert!((d["upper_face"] - 1.5).abs() < 1e-3, "{d:?}");
        assert!((d["all"] - 1.5).abs() < 1e-3, "{d:?}");
        let other = vec![sample(0.0, 0.0)[..3].to_vec(), sample(1.0, 0.0)];
        let e = vertex_diversity_by_region(&other, &mouth)
            .unwrap_err()
            .to_string();
        assert!(e.contains("one topology and the same frames"), "{e}");
    }

    #[test]
    fn a_surface_one_millimetre_out_is_one_millimetre_away() {
        // A dense sphere of radius 0.4 (NPHM units: 1 mm = 0.004), and the same sphere 1 mm
        // larger: every vertex's nearest neighbour is about 1 mm away, normals agree.
        let sphere = |r: f32| {
            let mut rng = facetalk_tensor::SeededRng::new(3);
            let normals: Vec<[f32; 3]> = (0..40_000)
                .map(|_| {
                    let v = [rng.normal(), rng.normal(), rng.normal()].map(|x| x as f32);
                    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    v.map(|x| x / n)
                })
                .collect();
            Mesh {
                positions: normals.iter().map(|n| n.map(|x| r * x)).collect(),
                normals,
                faces: Vec::new(),
            }
        };
        let (a, b) = (sphere(0.4), sphere(0.404));
        let m = SurfaceMetrics::measure(&[a.clone(), a.clone()], &[b, a], 0.004);
        assert!((m.chamfer_mm[0] - 1.0).abs() < 0.05, "{m:?}");
        assert_eq!(m.chamfer_mm[1], 0.0);
        assert!(m.mean_normal_consistency > 0.999, "{m:?}");
        assert_eq!(m.max_chamfer_mm, m.chamfer_mm[0]);
    }

    #[test]
    fn a_bilabial_counts_as_closed_when_the_opening_shuts_within_its_frames() {
        let rows: Vec<(u32, String)> = [(0, "a"), (100, "m"), (200, "a"), (400, "p")]
            .iter()
            .map(|(t, p)| (*t, p.to_string()))
            .collect();
        let spans = bilabials(&rows);
        assert_eq!(spans, vec![(100.0, 200.0), (400.0, 480.0)]);
        // 10 fps: the m covers frames 1-1, the p frames 4-4 (its 80 ms end in frame 4).
        let mut opening = vec![5.0f32; 6];
        opening[1] = 0.5;
        assert_eq!(closed_at(&opening, &spans, 10.0, 1.5), 1);
        opening[4] = 1.5;
        assert_eq!(closed_at(&opening, &spans, 10.0, 1.5), 2);
    }

    #[test]
    fn the_timing_truth_opens_on_vowels_and_shuts_on_bilabials_and_pauses() {
        let rows: Vec<(u32, String)> = [(0, "_"), (300, "a"), (600, "m"), (900, "a"), (1200, "_")]
            .iter()
            .map(|(t, p)| (*t, p.to_string()))
            .collect();
        let jaw = timing_opening(&rows, 36, 24.0);
        assert_eq!(jaw.len(), 36);
        let at = |ms: f64| jaw[(ms * 24.0 / 1000.0) as usize];
        assert!(at(450.0) > 0.5 && at(1050.0) > 0.5, "{jaw:?}");
        assert!(
            at(750.0) < 0.2 && at(100.0) < 0.2 && at(1450.0) < 0.2,
            "{jaw:?}"
        );
        // The opening it scores: the same curve, in other units, correlates at 1.
        let mm: Vec<f32> = jaw.iter().map(|j| 12.0 * j + 0.5).collect();
        assert!((pearson(&mm, &jaw) - 1.0).abs() < 1e-5);
    }
}
