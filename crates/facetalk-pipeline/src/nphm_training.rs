//! Training a backward NPHM on `synth` datasets (`facetalk train-nphm`): every subject's
//! identity and every frame's expression as the synthetic world made them, the truth sampled
//! from its parametric head ([`facetalk_nphm::train`]); checkpointed and resumable, the loss of
//! every step in `loss.csv`, the model written where every `--nphm` reads it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::Device;
use facetalk_nphm::train::{NphmRunConfig, NphmTrainer, TrainingSubject};
use facetalk_tensor::{HostTensor, TensorFile};

use crate::codes::{CodeKind, ExpressionSequence, read_code, write_code};
use crate::error::{Context, PipelineError, Result};
use crate::fingerprint::{self, Fingerprint};
use crate::progress::{Progress, Stage};

/// The model file, the codes and the identities a run writes at the end.
pub const MODEL_FILE: &str = "nphm.safetensors";
pub const IDENTITIES_DIR: &str = "identities";
pub const SEQUENCES_DIR: &str = "sequences";

/// A training run into a folder.
#[derive(Debug, Clone)]
pub struct NphmTrainJob {
    /// `facetalk synth` datasets (folders with `head.safetensors` and `subject_*/`).
    pub datasets: Vec<PathBuf>,
    pub run: NphmRunConfig,
    /// Output folder: nphm.safetensors, identities/ and sequences/ at the end;
    /// checkpoint.safetensors and loss.csv while training.
    pub output: PathBuf,
    pub overwrite: bool,
    pub device: Device,
}

/// A subject of a dataset, with the files it was read from.
#[derive(Debug)]
struct Subject {
    dir: PathBuf,
    data: TrainingSubject,
    sequences: Vec<(PathBuf, usize)>,
}

fn sorted_dirs(parent: &Path, prefix: &str) -> Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(parent)
        .map_err(|e| PipelineError::io(parent, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    dirs.sort();
    Ok(dirs)
}

/// Every subject of `dataset` with its finished sequences.
fn read_dataset(dataset: &Path) -> Result<Vec<Subject>> {
    let head = dataset.join("head.safetensors");
    let file = TensorFile::open(&head).context(|| {
        format!(
            "{} is not a `facetalk synth` dataset (no head.safetensors)",
            dataset.display()
        )
    })?;
    let parametric = file
        .metadata
        .get("config")
        .is_some_and(|c| c.contains("\"parametric\""));
    if !parametric {
        return Err(PipelineError::Invalid(format!(
            "{}: the dataset's head is not the parametric head; train-nphm learns from the \
             synthetic world's truth",
            head.display()
        )));
    }
    let identity_dim = facetalk_nphm::parametric::IDENTITY_PARAMETERS.len();
    let expression_dim = facetalk_nphm::parametric::EXPRESSION_PARAMETERS.len();
    let mut subjects = Vec::new();
    for dir in sorted_dirs(dataset, "subject_")? {
        let identity = read_code(dir.join("identity.bin"), CodeKind::Identity, identity_dim)?;
        let mut expressions = Vec::new();
        let mut sequences = Vec::new();
        for seq in sorted_dirs(&dir, "seq_")? {
            let truth = seq.join("truth.safetensors");
            if !truth.exists() {
                tracing::warn!(sequence = %seq.display(), "unfinished sequence (no truth) skipped");
                continue;
            }
            let file = TensorFile::open(&truth)?;
            let e = file.frames("expression")?;
            if e.shape.get(1) != Some(&expression_dim) {
                return Err(PipelineError::Invalid(format!(
                    "{}: `expression` is {:?}, expected [frames, {expression_dim}]",
                    truth.display(),
                    e.shape
                )));
            }
            expressions.extend(e.data.chunks_exact(expression_dim).map(<[f32]>::to_vec));
            sequences.push((seq, e.shape[0]));
        }
        subjects.push(Subject {
            dir,
            data: TrainingSubject {
                identity,
                expressions,
            },
            sequences,
        });
    }
    if subjects.is_empty() {
        return Err(PipelineError::Invalid(format!(
            "{}: no subject_* folders",
            dataset.display()
        )));
    }
    Ok(subjects)
}

const OUTPUTS: [&str; 5] = [
    "checkpoint.safetensors",
    "loss.csv",
    MODEL_FILE,
    IDENTITIES_DIR,
    SEQUENCES_DIR,
];

impl NphmTrainJob {
    /// Trains both stages, resuming the folder's checkpoint, and writes the model, each
    /// subject's identity code and each sequence's expression codes (as `fit` writes them).
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let invalid = |part: &str, e: String| PipelineError::Invalid(format!("[{part}]: {e}"));
        self.run.model.validate().map_err(|e| invalid("model", e))?;
        self.run
            .training
            .validate()
            .map_err(|e| invalid("training", e))?;
        let mut subjects = Vec::new();
        for dataset in &self.datasets {
            subjects.extend(read_dataset(dataset)?);
        }
        let frames: usize = subjects.iter().map(|s| s.data.expressions.len()).sum();
        tracing::info!(subjects = subjects.len(), frames, "training data");
        let files: Vec<PathBuf> = subjects
            .iter()
            .flat_map(|s| {
                std::iter::once(s.dir.join("identity.bin"))
                    .chain(s.sequences.iter().map(|(d, _)| d.join("truth.safetensors")))
            })
            .collect();
        Fingerprint::default()
            .inputs(
                "truth",
                &files.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?
            .setting("settings", &self.run)?
            .claim_dir(
                &self.output,
                self.overwrite,
                |dir| OUTPUTS.iter().any(|name| dir.join(name).exists()),
                |dir| {
                    OUTPUTS
                        .iter()
                        .try_for_each(|name| fingerprint::remove(&dir.join(name)))
                },
            )?;
        let data: Vec<TrainingSubject> = subjects.iter().map(|s| s.data.clone()).collect();
        let device = self.device.clone().autodiff();
        let run = self.run.clone();
        let mut trainer = NphmTrainer::new(run.model, run.training, &data, &device)?;
        let steps = trainer.steps();
        let every = trainer.config.checkpoint_every;
        let checkpoint = self.output.join("checkpoint.safetensors");
        let loss_csv = self.output.join("loss.csv");
        if checkpoint.exists() {
            trainer
                .resume(&checkpoint)
                .context(|| format!("resuming from {}", checkpoint.display()))?;
            tracing::info!(step = trainer.step, "resumed from the run's checkpoint");
        }
        progress.update(Stage::Train, trainer.step, steps);
        let mut rows = String::new();
        while trainer.step < steps {
            let r = trainer.train_step()?;
            let terms: Vec<String> = r.terms.iter().map(|(n, v)| format!("{n}={v:.6}")).collect();
            rows.push_str(&format!(
                "{},{},{:.6},{}\n",
                trainer.step,
                r.stage.name(),
                r.loss,
                terms.join(" ")
            ));
            progress.update(Stage::Train, trainer.step, steps);
            progress.message(
                Stage::Train,
                &format!("{} stage, loss {:.4}", r.stage.name(), r.loss),
            );
            if trainer.step % every == 0 || trainer.step == steps {
                // Rows first: a checkpoint never gets ahead of its log.
                crate::encoder_training::append_lines(&loss_csv, LOSS_HEADER, &rows)?;
                rows.clear();
                trainer.save_checkpoint(&checkpoint)?;
            }
        }
        progress.finish(Stage::Train);
        self.export(&trainer, &subjects)?;
        tracing::info!(
            output = %self.output.display(),
            "model written ({MODEL_FILE}, {IDENTITIES_DIR}/, {SEQUENCES_DIR}/)"
        );
        Ok(())
    }

    fn export(&self, trainer: &NphmTrainer, subjects: &[Subject]) -> Result<()> {
        let model = trainer.exported_model();
        let extra = serde_json::json!({
            "trained_by": "facetalk train-nphm",
            "space": "parametric",
            "sizes": trainer.sizes,
        });
        facetalk_nphm::save::write(&self.output.join(MODEL_FILE), &model, extra)?;
        let identities = self.output.join(IDENTITIES_DIR);
        let sequences = self.output.join(SEQUENCES_DIR);
        for dir in [&identities, &sequences] {
            std::fs::create_dir_all(dir).map_err(|e| PipelineError::io(dir, e))?;
        }
        let codes = trainer.expression_codes();
        let d = codes.shape[1];
        let mut first = 0;
        for (s, subject) in subjects.iter().enumerate() {
            let id_name = format!("subject_{s:03}.bin");
            write_code(identities.join(&id_name), &trainer.identity_code(s))?;
            for (dir, frames) in &subject.sequences {
                let seq_name = dir.file_name().unwrap_or_default().to_string_lossy();
                let sequence = ExpressionSequence {
                    codes: HostTensor::new(
                        vec![*frames, d],
                        codes.data[first * d..(first + frames) * d].to_vec(),
                    ),
                    fps: facetalk_synth::FPS,
                    metadata: BTreeMap::from([
                        ("producer".to_string(), "facetalk train-nphm".to_string()),
                        ("source".to_string(), dir.display().to_string()),
                        ("subject".to_string(), subject.dir.display().to_string()),
                        (
                            "identity".to_string(),
                            format!("{IDENTITIES_DIR}/{id_name}"),
                        ),
                    ]),
                };
                sequence.write(sequences.join(format!("subject_{s:03}_{seq_name}.safetensors")))?;
                first += frames;
            }
        }
        Ok(())
    }
}

const LOSS_HEADER: &str = "step,stage,loss,terms\n";
