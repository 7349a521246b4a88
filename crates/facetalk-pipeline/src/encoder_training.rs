//! Training a wav2vec 2.0 encoder as a frame-level phoneme classifier on phoneme-timed speech
//! (a `synth` dataset): checkpointed, resumable, the held-out frame accuracy logged at every
//! checkpoint, written in the Hugging Face layout every `--wav2vec2` flag reads (docs/audio.md).

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::prelude::Device;
use facetalk_audio::load_wav_16k;
use facetalk_audio::wav2vec2::{EncoderRunConfig, EncoderTrainer, LabelledUtterance, PhonemeVocab};

use crate::error::{Context, PipelineError, Result};
use crate::fingerprint::{self, Fingerprint};
use crate::progress::{Progress, Stage};
use crate::speech::{phoneme_timings, utterances_under};

/// An encoder training run into a folder.
#[derive(Debug, Clone)]
pub struct EncoderTrainJob {
    /// Folders searched for utterances: every folder below them with `audio.wav` and
    /// `phonemes.tsv`.
    pub data: Vec<PathBuf>,
    /// Held-out speech, searched alike: its frame accuracy at every checkpoint.
    pub validate: Vec<PathBuf>,
    /// Validated by [`EncoderTrainJob::run`].
    pub run: EncoderRunConfig,
    /// Output folder: config.json, model.safetensors and vocab.json at the end;
    /// checkpoint.safetensors, loss.csv and validation.csv while training.
    pub output: PathBuf,
    pub overwrite: bool,
    pub device: Device,
}

impl EncoderTrainJob {
    /// Trains to `run.training.steps`, resuming the folder's checkpoint, and exports the
    /// encoder.
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let invalid = |part: &str, e: String| PipelineError::Invalid(format!("[{part}]: {e}"));
        self.run.model.validate().map_err(|e| invalid("model", e))?;
        self.run
            .training
            .validate()
            .map_err(|e| invalid("training", e))?;
        let run = &self.run;
        let dirs = utterances_under(&self.data)?;
        let timings = phoneme_timings(&dirs)?;
        let vocab = PhonemeVocab::from_symbols(timings.iter().flatten().map(|(_, p)| p.as_str()));
        let (utterances, seconds) = load_utterances(&dirs, &timings, |samples, phonemes| {
            LabelledUtterance::new(samples, phonemes, &vocab)
        })?;
        let held_out = if self.validate.is_empty() {
            Vec::new()
        } else {
            let dirs = utterances_under(&self.validate)?;
            load_utterances(&dirs, &phoneme_timings(&dirs)?, |samples, phonemes| {
                LabelledUtterance::held_out(samples, phonemes, &vocab)
            })?
            .0
        };
        tracing::info!(
            utterances = utterances.len(),
            minutes = format!("{:.1}", seconds / 60.0),
            phonemes = vocab.symbols.len(),
            "training data"
        );
        let files: Vec<PathBuf> = dirs
            .iter()
            .flat_map(|d| [d.join("audio.wav"), d.join("phonemes.tsv")])
            .collect();
        // The schedule's length may grow between runs: a larger --steps trains on, and adding the
        // old length as a warm restart describes the continued run.
        let mut settings = run.clone();
        settings.training.steps = 0;
        settings.training.warm_restarts.clear();
        Fingerprint::default()
            .inputs(
                "utterances",
                &files.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?
            .setting("settings", &settings)?
            .claim_dir(
                &self.output,
                self.overwrite,
                |dir| {
                    dir.join("checkpoint.safetensors").exists()
                        || dir.join("model.safetensors").exists()
                },
                |dir| {
                    [
                        "checkpoint.safetensors",
                        "loss.csv",
                        "validation.csv",
                        "config.json",
                        "model.safetensors",
                        "vocab.json",
                    ]
                    .iter()
                    .try_for_each(|name| fingerprint::remove(&dir.join(name)))
                },
            )?;
        let device = self.device.clone().autodiff();
        let run = self.run.clone();
        let steps = run.training.steps;
        let every = run.training.checkpoint_every;
        let mut trainer = EncoderTrainer::new(run.model, run.training, vocab, &device)?;
        let checkpoint = self.output.join("checkpoint.safetensors");
        let loss_csv = self.output.join("loss.csv");
        let validation_csv = self.output.join("validation.csv");
        if checkpoint.exists() {
            trainer
                .resume(&checkpoint)
                .context(|| format!("resuming from {}", checkpoint.display()))?;
            tracing::info!(step = trainer.step, "resumed from the run's checkpoint");
        } else {
            std::fs::write(&loss_csv, LOSS_HEADER).map_err(|e| PipelineError::io(&loss_csv, e))?;
        }
        progress.update(Stage::Train, trainer.step, steps);
        let mut rows = String::new();
        while trainer.step < steps {
            let r = trainer.train_step(&utterances)?;
            rows.push_str(&format!(
                "{},{:.5},{:.4}\n",
                trainer.step, r.loss, r.accuracy
            ));
            progress.update(Stage::Train, trainer.step, steps);
            let text = format!("loss {:.3}, accuracy {:.2}", r.loss, r.accuracy);
            progress.message(Stage::Train, &text);
            if trainer.step % every == 0 || trainer.step == steps {
                // Rows first: a checkpoint never gets ahead of its log.
                append_lines(&loss_csv, LOSS_HEADER, &rows)?;
                rows.clear();
                trainer.save_checkpoint(&checkpoint)?;
                if !held_out.is_empty() {
                    let a = trainer.accuracy(&held_out);
                    tracing::info!(
                        step = trainer.step,
                        accuracy = format!("{:.4}", a.fraction()),
                        frames = a.frames,
                        "held-out frame accuracy"
                    );
                    append_lines(
                        &validation_csv,
                        "step,accuracy,frames\n",
                        &format!("{},{:.4},{}\n", trainer.step, a.fraction(), a.frames),
                    )?;
                }
            }
        }
        progress.finish(Stage::Train);
        trainer.export(&self.output)?;
        tracing::info!(
            step = trainer.step,
            output = %self.output.display(),
            "encoder written (config.json, model.safetensors, vocab.json)"
        );
        Ok(())
    }
}

/// Each folder's audio labelled by `label`, and the seconds of speech in all.
fn load_utterances(
    dirs: &[PathBuf],
    timings: &[Vec<(u32, String)>],
    label: impl Fn(&[f32], &[(u32, String)]) -> facetalk_audio::Result<LabelledUtterance>,
) -> Result<(Vec<LabelledUtterance>, f64)> {
    let mut utterances = Vec::with_capacity(dirs.len());
    let mut seconds = 0.0;
    for (dir, phonemes) in dirs.iter().zip(timings) {
        let wav = load_wav_16k(dir.join("audio.wav"))?;
        seconds += wav.duration_s();
        utterances.push(
            label(&wav.samples, phonemes).context(|| format!("labelling {}", dir.display()))?,
        );
    }
    Ok((utterances, seconds))
}

const LOSS_HEADER: &str = "step,loss,accuracy\n";

/// Appends `lines` to `path`, writing `header` first when the file is new.
pub(crate) fn append_lines(path: &Path, header: &str, lines: &str) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| PipelineError::io(path, e))?;
    let text = if new {
        format!("{header}{lines}")
    } else {
        lines.to_string()
    };
    f.write_all(text.as_bytes())
        .map_err(|e| PipelineError::io(path, e))
}
