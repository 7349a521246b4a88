//! `facetalk train-encoder`: a wav2vec 2.0 model trained as a frame-level phoneme classifier on
//! phoneme-timed speech (a `synth` dataset), written in the Hugging Face layout that every
//! `--wav2vec2` flag reads.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use facetalk_audio::load_wav_16k;
use facetalk_audio::wav2vec2::{EncoderRunConfig, EncoderTrainer, LabelledUtterance, PhonemeVocab};
use facetalk_core::{DeviceChoice, load_toml};
use indicatif::{ProgressBar, ProgressStyle};

use facetalk_pipeline::fingerprint::{self, Fingerprint};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folders searched for utterances: every folder below them with `audio.wav` and
    /// `phonemes.tsv` (a `facetalk synth` dataset).
    #[arg(required = true)]
    pub data: Vec<PathBuf>,
    /// Architecture (`[model]`, Hugging Face config.json fields) and run (`[training]`);
    /// configs/encoder.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder: config.json, model.safetensors and vocab.json at the end;
    /// checkpoint.safetensors and loss.csv while training. Rerunning with the same data and
    /// settings resumes (a larger --steps trains on); another run's folder is refused.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Held-out speech (folders searched as for the training data): its frame accuracy is
    /// measured at every checkpoint and appended to validation.csv in the output folder.
    /// Phonemes the training speech lacks count as errors.
    #[arg(long, num_args = 1..)]
    pub validate: Vec<PathBuf>,
    /// Replace another run in the output folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Train until this many steps in all [config: training.steps]; warm restarts at or past
    /// it are dropped.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Training seed: initial weights, clips, crops and speed perturbation [config:
    /// training.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

/// The utterance folders under `roots`; an error when there are none.
fn utterances_under(roots: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    for root in roots {
        utterance_dirs(root, &mut dirs)?;
    }
    if dirs.is_empty() {
        bail!(
            "no utterances (folders with audio.wav and phonemes.tsv) under {}",
            roots
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(dirs)
}

/// Each folder's `phonemes.tsv`.
fn phoneme_timings(dirs: &[PathBuf]) -> Result<Vec<Vec<(u32, String)>>> {
    Ok(dirs
        .iter()
        .map(|d| facetalk_synth::read_phonemes(&d.join("phonemes.tsv")))
        .collect::<std::result::Result<_, _>>()?)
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
            label(&wav.samples, phonemes)
                .with_context(|| format!("labelling {}", dir.display()))?,
        );
    }
    Ok((utterances, seconds))
}

/// Every folder at or below `root` holding both files, sorted.
fn utterance_dirs(root: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if root.join("audio.wav").is_file() && root.join("phonemes.tsv").is_file() {
        out.push(root.to_path_buf());
        return Ok(());
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("reading {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for d in dirs {
        utterance_dirs(&d, out)?;
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let mut run: EncoderRunConfig = load_toml(&args.config)?;
    if let Some(steps) = args.steps {
        run.training.steps = steps;
        // A shorter run never reaches the later restarts (the ablations' one-step encoder).
        run.training.warm_restarts.retain(|&r| r < steps);
    }
    if let Some(seed) = args.seed {
        run.training.seed = seed;
    }
    run.model
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: [model]: {e}", args.config.display()))?;
    run.training
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: [training]: {e}", args.config.display()))?;
    let dirs = utterances_under(&args.data)?;
    let timings = phoneme_timings(&dirs)?;
    let vocab = PhonemeVocab::from_symbols(timings.iter().flatten().map(|(_, p)| p.as_str()));
    let (utterances, seconds) = load_utterances(&dirs, &timings, |samples, phonemes| {
        LabelledUtterance::new(samples, phonemes, &vocab)
    })?;
    let held_out = if args.validate.is_empty() {
        Vec::new()
    } else {
        let dirs = utterances_under(&args.validate)?;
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
            &args.output,
            args.overwrite,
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
    let device = args.device.device().autodiff();
    let steps = run.training.steps;
    let every = run.training.checkpoint_every;
    let mut trainer = EncoderTrainer::new(run.model, run.training, vocab, &device)?;
    let checkpoint = args.output.join("checkpoint.safetensors");
    let loss_csv = args.output.join("loss.csv");
    let validation_csv = args.output.join("validation.csv");
    if checkpoint.exists() {
        trainer
            .resume(&checkpoint)
            .with_context(|| format!("resuming from {}", checkpoint.display()))?;
        tracing::info!(step = trainer.step, "resumed from the run's checkpoint");
    } else {
        std::fs::write(&loss_csv, LOSS_HEADER)
            .with_context(|| format!("writing {}", loss_csv.display()))?;
    }
    let bar = ProgressBar::new(steps as u64).with_style(
        ProgressStyle::with_template(
            "encoder [{bar:40}] {pos}/{len} steps, {msg} {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    bar.set_position(trainer.step as u64);
    let mut rows = String::new();
    while trainer.step < steps {
        let r = trainer.train_step(&utterances)?;
        rows.push_str(&format!(
            "{},{:.5},{:.4}\n",
            trainer.step, r.loss, r.accuracy
        ));
        bar.set_position(trainer.step as u64);
        bar.set_message(format!("loss {:.3}, accuracy {:.2}", r.loss, r.accuracy));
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
    bar.finish_and_clear();
    trainer.export(&args.output)?;
    tracing::info!(
        step = trainer.step,
        output = %args.output.display(),
        "encoder written (config.json, model.safetensors, vocab.json)"
    );
    Ok(())
}

const LOSS_HEADER: &str = "step,loss,accuracy\n";

/// Appends `lines` to `path`, writing `header` first when the file is new.
fn append_lines(path: &Path, header: &str, lines: &str) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let text = if new {
        format!("{header}{lines}")
    } else {
        lines.to_string()
    };
    f.write_all(text.as_bytes())
        .with_context(|| format!("appending to {}", path.display()))
}
