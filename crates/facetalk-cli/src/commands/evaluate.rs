//! `facetalk evaluate`: lip-sync metrics of a mesh sequence (docs/evaluation.md): the mouth
//! opening per frame, and against a truth sequence and phoneme timings, correlation, bilabial
//! closure, lip vertex error and jitter.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use facetalk_core::HostTensor;
use facetalk_mesh::metrics::{
    MouthWindow, jitter, lip_vertex_error_mm, lip_vertices, mouth_opening_mm, pearson,
};
use facetalk_mesh::{Mesh, sequence_files};
use facetalk_nphm::parametric::{BLINK_LEFT, EXPRESSION_PARAMETERS, JAW_OPEN};
use serde::Serialize;

use facetalk_pipeline::ExpressionSequence;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// An `animate` / `mesh` output folder (per-frame meshes or topology.obj + animation.pc2).
    pub animation: PathBuf,
    /// Phoneme timings, `start_ms<TAB>phoneme` per line (espeak-ng mnemonics, as `synth` writes).
    #[arg(long)]
    pub phonemes: Option<PathBuf>,
    /// The truth as a mesh sequence of the same frames (e.g. `facetalk mesh` of a synthetic
    /// sequence's truth.safetensors).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Frames per second [default: the `fps` of the folder's codes.safetensors, else 24].
    #[arg(long)]
    pub fps: Option<f64>,
    /// Lips count as closed at a bilabial when the opening falls to this (mm).
    #[arg(long, default_value_t = 1.5)]
    pub closed_mm: f32,
    /// Expression codes sampled for the same audio with different seeds (e.g. `animate
    /// --samples 5`'s sample_k/codes.safetensors): adds the diversity score of paper Eq. 20,
    /// overall and, for the parametric head's parameters, for the mouth and the upper face.
    #[arg(long, num_args = 2..)]
    pub samples: Vec<PathBuf>,
    /// Output JSON.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Eq. 20 over the codes of `paths`, by parameter group, and each group's relative diversity.
fn diversity(paths: &[PathBuf]) -> Result<BTreeMap<String, f32>> {
    let codes: Vec<HostTensor> = paths
        .iter()
        .map(|p| Ok(ExpressionSequence::read(p)?.codes))
        .collect::<Result<_>>()?;
    let d = codes[0].shape[1];
    let mut groups = vec![("all".to_string(), 0..d)];
    if d == EXPRESSION_PARAMETERS.len() {
        // The parametric head: jaw and lips, then lids and brows.
        groups.push(("mouth".into(), JAW_OPEN..BLINK_LEFT));
        groups.push(("upper_face".into(), BLINK_LEFT..d));
    }
    let mut out = BTreeMap::new();
    for (name, dims) in groups {
        let score = facetalk_diffusion::diversity(&codes, dims.clone()).with_context(|| {
            format!(
                "--samples: need two or more code files of one shape, found {:?}",
                codes.iter().map(|c| c.shape.clone()).collect::<Vec<_>>()
            )
        })?;
        if let Some(relative) = facetalk_diffusion::relative_diversity(&codes, dims) {
            out.insert(format!("{name}_relative"), relative);
        }
        out.insert(name, score);
    }
    Ok(out)
}

#[derive(Serialize)]
struct Metrics {
    fps: f64,
    frames: usize,
    mouth_opening_mm: Vec<f32>,
    /// Mean absolute and RMS change of the opening between frames (mm per frame).
    jitter_mm: [f32; 2],
    #[serde(skip_serializing_if = "Option::is_none")]
    truth: Option<TruthMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bilabial_closure: Option<Closure>,
    /// Paper Eq. 20 over `--samples`, per parameter group.
    #[serde(skip_serializing_if = "Option::is_none")]
    diversity: Option<BTreeMap<String, f32>>,
}

#[derive(Serialize)]
struct TruthMetrics {
    mouth_opening_mm: Vec<f32>,
    /// Pearson correlation of the two openings.
    correlation: f32,
    /// FaceFormer's lip vertex error (mm), where the two share a topology.
    lip_vertex_error_mm: Option<f32>,
    jitter_mm: [f32; 2],
}

#[derive(Serialize)]
struct Closure {
    threshold_mm: f32,
    bilabials: usize,
    closed: usize,
    fraction: f32,
    /// The same on the truth sequence, where given.
    #[serde(skip_serializing_if = "Option::is_none")]
    truth_fraction: Option<f32>,
}

fn read_meshes(dir: &Path) -> Result<Vec<Mesh>> {
    let files = sequence_files(dir)?;
    let all: Vec<usize> = (0..files.len()?).collect();
    Ok(files.read(&all)?)
}

fn frame_rate(dir: &Path) -> Option<f64> {
    let file = facetalk_core::TensorFile::open(dir.join("codes.safetensors")).ok()?;
    file.metadata.get("fps")?.parse().ok()
}

/// `(start_ms, end_ms)` of every p / b / m in a timings file.
fn bilabials(path: &Path) -> Result<Vec<(f64, f64)>> {
    let rows = facetalk_synth::read_phonemes(path)?;
    Ok(rows
        .iter()
        .enumerate()
        .filter(|(_, (_, p))| matches!(p.as_str(), "p" | "b" | "m"))
        .map(|(i, (start, _))| {
            let end = rows.get(i + 1).map_or(*start + 80, |r| r.0);
            (f64::from(*start), f64::from(end))
        })
        .collect())
}

/// Bilabials at which the opening reaches `closed_mm` within the phoneme's frames.
fn closure(opening: &[f32], spans: &[(f64, f64)], fps: f64, closed_mm: f32) -> usize {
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

pub fn run(args: Args) -> Result<()> {
    if !(args.closed_mm.is_finite() && args.closed_mm >= 0.0) {
        bail!("--closed-mm must be a non-negative number");
    }
    let fps = args
        .fps
        .or_else(|| frame_rate(&args.animation))
        .unwrap_or(24.0);
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps must be positive");
    }
    let window = MouthWindow::default();
    let meshes = read_meshes(&args.animation)?;
    if meshes.is_empty() {
        bail!("{}: the sequence has no frames", args.animation.display());
    }
    let opening: Vec<f32> = meshes
        .iter()
        .map(|m| mouth_opening_mm(m, &window))
        .collect();
    let (j_abs, j_rms) = jitter(&opening);
    let truth = match &args.truth {
        None => None,
        Some(dir) => {
            let t = read_meshes(dir)?;
            if t.len() != meshes.len() {
                bail!(
                    "{} has {} frames, {} has {}",
                    args.animation.display(),
                    meshes.len(),
                    dir.display(),
                    t.len()
                );
            }
            let t_open: Vec<f32> = t.iter().map(|m| mouth_opening_mm(m, &window)).collect();
            let same_topology =
                t[0].positions.len() == meshes[0].positions.len() && t[0].faces == meshes[0].faces;
            let lve = same_topology
                .then(|| lip_vertex_error_mm(&meshes, &t, &lip_vertices(&t[0], &window)));
            let (a, r) = jitter(&t_open);
            Some(TruthMetrics {
                correlation: pearson(&opening, &t_open),
                mouth_opening_mm: t_open,
                lip_vertex_error_mm: lve,
                jitter_mm: [a, r],
            })
        }
    };
    let bilabial_closure = match &args.phonemes {
        None => None,
        Some(p) => {
            let spans = bilabials(p)?;
            let closed = closure(&opening, &spans, fps, args.closed_mm);
            let n = spans.len();
            Some(Closure {
                threshold_mm: args.closed_mm,
                bilabials: n,
                closed,
                fraction: if n == 0 {
                    0.0
                } else {
                    closed as f32 / n as f32
                },
                truth_fraction: truth.as_ref().map(|t| {
                    closure(&t.mouth_opening_mm, &spans, fps, args.closed_mm) as f32
                        / n.max(1) as f32
                }),
            })
        }
    };
    let diversity = (!args.samples.is_empty())
        .then(|| diversity(&args.samples))
        .transpose()?;
    if let Some(d) = &diversity {
        tracing::info!(?d, "diversity (Eq. 20)");
    }
    let metrics = Metrics {
        diversity,
        fps,
        frames: meshes.len(),
        mouth_opening_mm: opening,
        jitter_mm: [j_abs, j_rms],
        truth,
        bilabial_closure,
    };
    if let Some(t) = &metrics.truth {
        tracing::info!(
            correlation = format!("{:.3}", t.correlation),
            lve_mm = ?t.lip_vertex_error_mm,
            "against the truth"
        );
    }
    if let Some(c) = &metrics.bilabial_closure {
        tracing::info!(
            closed = c.closed,
            bilabials = c.bilabials,
            "bilabial closure"
        );
    }
    let json = serde_json::to_vec_pretty(&metrics)?;
    facetalk_core::atomic_write(&args.output, |w| std::io::Write::write_all(w, &json))?;
    Ok(())
}
