//! A folder of measured clips summarised: per clip the mean over its measured samples, then the
//! mean over clips, closures pooled (`facetalk evaluate --dataset`).
//!
//! The folder holds one sub-folder per clip with `metrics.0.json`, `metrics.1.json`, ... (one
//! per measured sample; the diversity is read from `metrics.0.json`), as
//! `scripts/evaluate_demo.sh` writes them.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::error::{EvalError, Result};
use crate::lipsync::ClipMetrics;

/// One clip over its measured samples.
#[derive(Debug, Clone, Serialize)]
pub struct ClipSummary {
    pub clip: String,
    /// Mean over samples of the correlation with the truth (`None`: measured without one).
    pub correlation: Option<f64>,
    /// The same against the phoneme timings alone (`None`: measured without timings).
    pub timing_correlation: Option<f64>,
    /// Pooled over samples.
    pub closed: usize,
    pub bilabials: usize,
    pub lip_vertex_error_mm: Option<f64>,
    pub diversity_mouth: Option<f64>,
    pub diversity_upper_face: Option<f64>,
    /// Mean absolute change of the opening between frames.
    pub jitter_mm: f64,
    pub relative_diversity_mouth: Option<f64>,
    pub relative_diversity_upper_face: Option<f64>,
}

/// Means over clips (closures pooled), and the clips.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub correlation: Option<f64>,
    pub timing_correlation: Option<f64>,
    pub lip_vertex_error_mm: Option<f64>,
    pub diversity_mouth: Option<f64>,
    pub diversity_upper_face: Option<f64>,
    pub jitter_mm: f64,
    pub relative_diversity_mouth: Option<f64>,
    pub relative_diversity_upper_face: Option<f64>,
    pub clips: usize,
    pub samples_measured: usize,
    pub closed: usize,
    pub bilabials: usize,
    pub per_clip: Vec<ClipSummary>,
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// `Some` mean where every item has a value, else `None`.
fn mean_all(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Option<Vec<f64>> = values.collect();
    mean(v?.into_iter())
}

fn read(path: &Path) -> Result<ClipMetrics> {
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.into(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| EvalError::Metrics {
        path: path.into(),
        message: e.to_string(),
    })
}

impl ClipSummary {
    /// Samples `metrics.0.json` .. `metrics.{measured-1}.json` of the clip folder `dir`.
    pub fn read(dir: &Path, measured: usize) -> Result<Self> {
        let metrics = (0..measured)
            .map(|k| read(&dir.join(format!("metrics.{k}.json"))))
            .collect::<Result<Vec<_>>>()?;
        let d = metrics[0].diversity.clone().unwrap_or_default();
        let get = |k: &str| d.get(k).copied().map(f64::from);
        let closures = metrics.iter().filter_map(|m| m.bilabial_closure.as_ref());
        Ok(Self {
            clip: dir
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            correlation: mean_all(
                metrics
                    .iter()
                    .map(|m| m.truth.as_ref().map(|t| f64::from(t.correlation))),
            ),
            timing_correlation: mean_all(
                metrics
                    .iter()
                    .map(|m| m.timings.as_ref().map(|t| f64::from(t.correlation))),
            ),
            closed: closures.clone().map(|c| c.closed).sum(),
            bilabials: closures.map(|c| c.bilabials).sum(),
            lip_vertex_error_mm: mean_all(metrics.iter().map(|m| {
                m.truth
                    .as_ref()
                    .and_then(|t| t.lip_vertex_error_mm.map(f64::from))
            })),
            diversity_mouth: get("mouth"),
            diversity_upper_face: get("upper_face"),
            jitter_mm: mean(metrics.iter().map(|m| f64::from(m.jitter_mm[0]))).unwrap_or(0.0),
            relative_diversity_mouth: get("mouth_relative"),
            relative_diversity_upper_face: get("upper_face_relative"),
        })
    }
}

impl Summary {
    /// Every clip folder of `dir` with `metrics.0.json`, in name order, `measured` samples each
    /// (`None`: as many as the first clip has).
    pub fn read(dir: &Path, measured: Option<usize>) -> Result<Self> {
        if measured == Some(0) {
            return Err(EvalError::Invalid(
                "at least one sample must be measured".into(),
            ));
        }
        let entries = std::fs::read_dir(dir).map_err(|source| EvalError::Io {
            path: dir.into(),
            source,
        })?;
        let mut clips: Vec<_> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("metrics.0.json").exists())
            .collect();
        clips.sort();
        if clips.is_empty() {
            return Err(EvalError::Invalid(format!(
                "{}: no clip folders with metrics.0.json",
                dir.display()
            )));
        }
        let measured = measured.unwrap_or_else(|| {
            (0..)
                .take_while(|k| clips[0].join(format!("metrics.{k}.json")).exists())
                .count()
        });
        let per_clip = clips
            .iter()
            .map(|c| ClipSummary::read(c, measured))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self::of(per_clip, measured))
    }

    pub fn of(per_clip: Vec<ClipSummary>, measured: usize) -> Self {
        let over = |f: fn(&ClipSummary) -> f64| mean(per_clip.iter().map(f)).unwrap_or(0.0);
        Self {
            correlation: mean_all(per_clip.iter().map(|c| c.correlation)),
            timing_correlation: mean_all(per_clip.iter().map(|c| c.timing_correlation)),
            lip_vertex_error_mm: mean_all(per_clip.iter().map(|c| c.lip_vertex_error_mm)),
            diversity_mouth: mean_all(per_clip.iter().map(|c| c.diversity_mouth)),
            diversity_upper_face: mean_all(per_clip.iter().map(|c| c.diversity_upper_face)),
            jitter_mm: over(|c| c.jitter_mm),
            relative_diversity_mouth: mean_all(per_clip.iter().map(|c| c.relative_diversity_mouth)),
            relative_diversity_upper_face: mean_all(
                per_clip.iter().map(|c| c.relative_diversity_upper_face),
            ),
            clips: per_clip.len(),
            samples_measured: measured,
            closed: per_clip.iter().map(|c| c.closed).sum(),
            bilabials: per_clip.iter().map(|c| c.bilabials).sum(),
            per_clip,
        }
    }

    /// One line per clip and the mean, as a Markdown table.
    pub fn table(&self) -> String {
        let opt = |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
        #[allow(clippy::too_many_arguments)]
        fn row(
            out: &mut String,
            name: &str,
            correlation: String,
            closure: String,
            lve: String,
            c: [Option<f64>; 5],
            timing: String,
        ) {
            // Diversity per region: "-" where the head model names no face regions.
            let f =
                |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
            let _ = writeln!(
                out,
                "{name} | {correlation} | {closure} | {lve} | {} | {} | {} | {} / {} | {timing}",
                f(c[0], 3),
                f(c[1], 3),
                f(c[2], 2),
                f(c[3], 2),
                f(c[4], 2)
            );
        }
        let mut out = format!("{} sample(s) measured per clip\n", self.samples_measured);
        out.push_str(
            "clip | correlation | closure | LVE mm | diversity mouth | diversity upper face | \
             jitter mm | relative diversity mouth / upper face | correlation with the timings\n",
        );
        for c in &self.per_clip {
            let cols = [
                c.diversity_mouth,
                c.diversity_upper_face,
                Some(c.jitter_mm),
                c.relative_diversity_mouth,
                c.relative_diversity_upper_face,
            ];
            let closure = format!("{}/{}", c.closed, c.bilabials);
            let lve = opt(c.lip_vertex_error_mm, 2);
            let timing = opt(c.timing_correlation, 3);
            row(
                &mut out,
                &c.clip,
                opt(c.correlation, 3),
                closure,
                lve,
                cols,
                timing,
            );
        }
        let cols = [
            self.diversity_mouth,
            self.diversity_upper_face,
            Some(self.jitter_mm),
            self.relative_diversity_mouth,
            self.relative_diversity_upper_face,
        ];
        let percent = 100.0 * self.closed as f64 / self.bilabials.max(1) as f64;
        let closure = format!("{}/{} ({percent:.0} %)", self.closed, self.bilabials);
        let lve = opt(self.lip_vertex_error_mm, 2);
        row(
            &mut out,
            "mean",
            opt(self.correlation, 3),
            closure,
            lve,
            cols,
            opt(self.timing_correlation, 3),
        );
        out
    }
}
