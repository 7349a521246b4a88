//! Expression codes fitted to captured point-cloud sequences (paper Sec. 5): the training data
//! of the diffusion model. One sequence folder, or every sequence folder of a dataset (a shard
//! of them), each claimed by fingerprint and checkpointed per window, so a rerun resumes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_eval::CodeError;
use facetalk_fitting::{FitConfig, Frame, Landmarks, Similarity, fit_sequence, read_sequence};
use facetalk_nphm::{HeadModel, IdentityState, NphmModel};
use facetalk_tensor::{HostTensor, atomic_write};
use serde::Serialize;

use crate::codes::{CodeKind, ExpressionSequence};
use crate::error::{PipelineError, Result};
use crate::fingerprint::{self, Claim, Fingerprint};
use crate::models::Head;
use crate::progress::{Progress, Stage};

/// A fit of one sequence folder or of a dataset folder of them.
#[derive(Debug, Clone)]
pub struct FitJob {
    /// A sequence folder (per-frame `.ply` / `.npy`, `landmarks.safetensors` where detected),
    /// or a dataset folder of such folders.
    pub sequences: PathBuf,
    pub nphm: PathBuf,
    /// Identity code file of the recorded person.
    pub identity: PathBuf,
    /// `CODES.safetensors` for one sequence, a folder for a dataset.
    pub output: PathBuf,
    pub config: FitConfig,
    /// Into NPHM units.
    pub transform: Option<Similarity>,
    /// Only sequences i, i + n, ... of a dataset.
    pub shard: Option<(usize, usize)>,
    /// Recorded in the output.
    pub fps: f64,
    pub overwrite: bool,
    /// What the codes files name as their producer.
    pub producer: String,
}

#[derive(Serialize)]
struct FrameReport {
    frame: u64,
    points: usize,
    /// Mean |SDF| at all the frame's points with the fitted code.
    mean_abs_sdf: f32,
    code_norm: f32,
}

fn has_frames(dir: &Path) -> Result<bool> {
    let entries = std::fs::read_dir(dir).map_err(|e| PipelineError::io(dir, e))?;
    for entry in entries {
        let p = entry.map_err(|e| PipelineError::io(dir, e))?.path();
        if p.is_file() && matches!(p.extension().and_then(|e| e.to_str()), Some("ply" | "npy")) {
            return Ok(true);
        }
    }
    Ok(false)
}

impl FitJob {
    /// (sequence folder, codes file) pairs of this job.
    fn sequences(&self) -> Result<Vec<(PathBuf, PathBuf)>> {
        let invalid = |m: String| Err(PipelineError::Invalid(m));
        if has_frames(&self.sequences)? {
            if self.shard.is_some_and(|(_, n)| n > 1) {
                let dir = self.sequences.display();
                return invalid(format!(
                    "{dir}: --shard needs a dataset folder of sequence folders"
                ));
            }
            return Ok(vec![(self.sequences.clone(), self.output.clone())]);
        }
        let entries = std::fs::read_dir(&self.sequences)
            .map_err(|e| PipelineError::io(&self.sequences, e))?;
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            return invalid(format!(
                "{}: no point clouds (frame_*.ply / .npy) and no sequence folders of them",
                self.sequences.display()
            ));
        }
        let (i, n) = self.shard.unwrap_or((0, 1));
        Ok(dirs
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i)
            .map(|(_, d)| {
                let name = d.file_name().map(|s| s.to_string_lossy().into_owned());
                let out = self
                    .output
                    .join(format!("{}.safetensors", name.unwrap_or_default()));
                (d, out)
            })
            .collect())
    }

    /// Fits every sequence not fitted yet; returns how many were fitted now.
    pub fn run(&self, progress: &dyn Progress) -> Result<usize> {
        self.config
            .validate()
            .map_err(|e| PipelineError::Invalid(format!("fitting config: {e}")))?;
        let jobs = self.sequences()?;
        // The fit differentiates through the model; the reports evaluate it plainly.
        let plain_device = Device::flex();
        let device = plain_device.clone().autodiff();
        let loaded = Head::load(&self.nphm, &device)?;
        let identity_code = loaded.code(&self.identity, CodeKind::Identity, &device)?;
        let model = loaded.model.valid();
        let identity = model.identity(identity_code)?;
        let plain = Head::load(&self.nphm, &plain_device)?;
        let plain_code = plain.code(&self.identity, CodeKind::Identity, &plain_device)?;
        let plain_identity = plain.model.identity(plain_code)?;
        let mut fitted = 0;
        for (dir, out) in jobs {
            let frames = read_sequence(&dir, self.transform.as_ref())?;
            let checkpoint = out.with_extension("fit.json");
            let outputs = [
                out.clone(),
                checkpoint.clone(),
                out.with_extension("report.json"),
                out.with_extension("truth.json"),
            ];
            let claim = self.fingerprint(&frames, &dir)?.claim(
                &out,
                &out.with_extension("fingerprint.json"),
                self.overwrite,
                || outputs[..2].iter().any(|p| p.exists()),
                || outputs.iter().try_for_each(|p| fingerprint::remove(p)),
            )?;
            if claim == Claim::Resume && out.exists() {
                tracing::info!(output = %out.display(), "already fitted, skipped");
                continue;
            }
            let landmarks = match Landmarks::find(&dir, self.transform.as_ref())? {
                Some(l) if self.config.lambda_landmarks > 0.0 => {
                    let targets = l.targets(&frames, model.landmark_names())?;
                    tracing::info!(sequence = %dir.display(), landmarks = l.names.len(), "landmark term on");
                    Some(targets)
                }
                _ => None,
            };
            let iterations = self.config.iterations;
            let total = self.config.windows(frames.len()).len() * iterations;
            let codes = fit_sequence(
                &model,
                &identity,
                &frames,
                landmarks.as_ref(),
                &self.config,
                &device,
                Some(&checkpoint),
                |k, n, it, loss| {
                    let text = format!("{} window {}/{n} loss {loss:.4}", dir.display(), k + 1);
                    progress.update(Stage::Fit, k * iterations + it, total);
                    progress.message(Stage::Fit, &text);
                },
            )?;
            progress.finish(Stage::Fit);
            self.write_outputs(&plain.model, &plain_identity, &frames, &codes, &dir, &out)?;
            tracing::info!(sequence = %dir.display(), frames = frames.len(), output = %out.display(), "fitted");
            fitted += 1;
        }
        Ok(fitted)
    }

    /// Everything that determines a sequence's codes: its frames and landmarks by content, the
    /// models and the settings.
    fn fingerprint(&self, frames: &[Frame], dir: &Path) -> Result<Fingerprint> {
        let paths: Vec<&Path> = frames.iter().map(|f| f.path.as_path()).collect();
        let mut print = Fingerprint::default()
            .inputs("frames", &paths)?
            .input("head model", &self.nphm)?
            .input("identity", &self.identity)?;
        let landmarks = dir.join(facetalk_fitting::landmarks::FILE);
        if landmarks.exists() {
            print = print.input("landmarks", &landmarks)?;
        }
        print
            .setting("fitting settings", &self.config)?
            .setting("transform", &self.transform)?
            .setting("fps", &self.fps)
    }

    /// The codes, a per-frame report (mean |SDF| at the points) and, beside a synthetic
    /// sequence's `truth.safetensors`, the error against the true codes.
    fn write_outputs(
        &self,
        model: &NphmModel,
        identity: &IdentityState,
        frames: &[Frame],
        codes: &[Vec<f32>],
        dir: &Path,
        out: &Path,
    ) -> Result<()> {
        let device = identity.code.device();
        let d = codes[0].len();
        let mut report = Vec::with_capacity(frames.len());
        for (frame, code) in frames.iter().zip(codes) {
            let ex = model.expression(
                identity,
                Tensor::from_data(TensorData::new(code.clone(), [d]), &device),
            )?;
            let flat: Vec<f32> = frame.points.iter().flatten().copied().collect();
            let x = Tensor::<2>::from_data(TensorData::new(flat, [frame.points.len(), 3]), &device);
            let mean_abs_sdf = model
                .posed_sdf(x, identity, &ex)?
                .abs()
                .mean()
                .into_scalar::<f32>();
            report.push(FrameReport {
                frame: frame.number,
                points: frame.points.len(),
                mean_abs_sdf,
                code_norm: code.iter().map(|v| v * v).sum::<f32>().sqrt(),
            });
        }
        let numbers: Vec<String> = frames.iter().map(|f| f.number.to_string()).collect();
        let metadata = BTreeMap::from([
            ("model".into(), self.nphm.display().to_string()),
            ("source".into(), dir.display().to_string()),
            ("frames".into(), numbers.join(",")),
            ("producer".into(), self.producer.clone()),
        ]);
        write_json(&out.with_extension("report.json"), &report)?;
        let truth = dir.join("truth.safetensors");
        // The truth is in the parametric head's named parameters: a learned code space
        // (entangled, unnamed) has nothing to compare it with.
        if truth.exists() && model.expression_names().is_none() {
            tracing::info!(sequence = %dir.display(), "truth.safetensors left out: the model's codes are not named parameters");
        } else if truth.exists() {
            let file = facetalk_tensor::TensorFile::open(&truth)?;
            let error = CodeError::measure(
                codes,
                file.get("expression", &[codes.len(), d])?,
                model.expression_names(),
            )
            .map_err(|e| PipelineError::Invalid(format!("{}: {e}", truth.display())))?;
            write_json(&out.with_extension("truth.json"), &error)?;
            let by_parameter: Vec<String> = error
                .parameters
                .iter()
                .zip(&error.mean_absolute_error)
                .map(|(n, e)| format!("{n} {e:.3}"))
                .collect();
            tracing::info!(sequence = %dir.display(), "error against the truth: {}", by_parameter.join(", "));
        }
        let sequence = ExpressionSequence {
            codes: HostTensor::new(vec![codes.len(), d], codes.concat()),
            fps: self.fps,
            metadata,
        };
        Ok(sequence.write(out)?)
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let json = serde_json::to_vec_pretty(value).expect("reports serialize");
    Ok(atomic_write(path, |w| std::io::Write::write_all(w, &json))?)
}
