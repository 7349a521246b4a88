//! `facetalk synth`: a synthetic capture dataset with ground truth: phoneme-timed speech, the
//! parametric head animated by the articulation rule, and NeRSemble-style scans per frame
//! (docs/synthetic.md).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use facetalk_nphm::{HeadModel, ParametricHead};
use facetalk_synth::{CaptureConfig, CorpusSpec, capture, sequence_dir, subject_identity};
use indicatif::{ProgressBar, ProgressStyle};

use facetalk_pipeline::fingerprint::{self, Fingerprint};

use crate::args::OverwriteArgs;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Corpus spec (TOML: sentences, voices, rates, pitches; configs/corpus.toml).
    pub corpus: PathBuf,
    /// Output dataset folder. Rerunning with the same spec and flags keeps the finished
    /// sequences (more --subjects extends the dataset); another dataset's folder is refused.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    /// Subjects, each with its own identity and slice of the corpus.
    #[arg(long, default_value_t = 2)]
    pub subjects: usize,
    /// Seed of identities, blinks and scan sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sentences per subject (default: the spec's `per_subject`).
    #[arg(long)]
    pub sentences: Option<usize>,
    /// Points per scan.
    #[arg(long, default_value_t = CaptureConfig::default().points)]
    pub points: usize,
    /// Grid resolution of the canonical mesh the scans are sampled on.
    #[arg(long, default_value_t = CaptureConfig::default().resolution)]
    pub resolution: usize,
    /// Noise of the detected landmarks, per coordinate (mm).
    #[arg(long, default_value_t = CaptureConfig::default().landmark_noise_mm)]
    pub landmark_noise_mm: f32,
    /// Noise of the scan points along the surface normal (mm; 0: exact surface points).
    #[arg(long, default_value_t = CaptureConfig::default().noise_mm)]
    pub noise_mm: f32,
    /// Fraction of each scan's points replaced by outliers near the head.
    #[arg(long, default_value_t = CaptureConfig::default().outliers)]
    pub outliers: f32,
}

pub fn run(args: Args) -> Result<()> {
    let mut spec = CorpusSpec::load(&args.corpus)?;
    if let Some(n) = args.sentences {
        if n == 0 {
            bail!("--sentences must be at least 1");
        }
        spec.per_subject = n;
    }
    if args.subjects == 0 {
        bail!("--subjects must be at least 1");
    }
    if args.points == 0 || !(16..=1024).contains(&args.resolution) {
        bail!("--points must be positive and --resolution in 16..=1024");
    }
    if !(args.landmark_noise_mm.is_finite() && args.landmark_noise_mm >= 0.0) {
        bail!("--landmark-noise-mm must be finite and >= 0");
    }
    if !(args.noise_mm >= 0.0 && args.landmark_noise_mm >= 0.0) {
        bail!("--noise-mm and --landmark-noise-mm must be 0 or more");
    }
    if !(0.0..1.0).contains(&args.outliers) {
        bail!("--outliers must be a fraction in 0..1");
    }
    let capture = CaptureConfig {
        points: args.points,
        resolution: args.resolution,
        landmark_noise_mm: args.landmark_noise_mm,
        noise_mm: args.noise_mm,
        outliers: args.outliers,
        ..CaptureConfig::default()
    };
    // Everything a sequence depends on; the subject count is left out: each subject's data
    // depends on its index alone, so more subjects extend a dataset.
    Fingerprint::default()
        .input("corpus spec", &args.corpus)?
        .setting("seed", &args.seed)?
        .setting("sentences per subject", &spec.per_subject)?
        .setting("capture", &capture)?
        .setting(
            "articulation rule",
            &facetalk_synth::articulation::RULE_VERSION,
        )?
        .claim_dir(
            &args.output,
            args.overwrite.overwrite,
            |dir| dir.join("head.safetensors").exists(),
            clear_dataset,
        )?;
    let device = Device::flex();
    let head = ParametricHead::new(&device);
    let texts = spec.texts();
    let total = args.subjects * spec.per_subject;
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template("synth {bar:30} {pos}/{len} sequences {elapsed} / {eta}")
            .expect("static template"),
    );
    let mut frames = 0;
    let mut seconds = 0.0;
    for s in 0..args.subjects {
        let params = subject_identity(args.seed, s);
        facetalk_synth::write_subject(&args.output, s, &params, &device)
            .with_context(|| format!("writing subject {s} to {}", args.output.display()))?;
        let identity = head.identity(Tensor::from_data(
            TensorData::new(params.clone(), [params.len()]),
            &device,
        ))?;
        let canonical = capture::canonical_mesh(&head, &identity, capture.resolution, &device)?;
        for (k, item) in spec.subject_items(&texts, s).iter().enumerate() {
            let dir = sequence_dir(&args.output, s, k);
            let seed = args.seed ^ ((s as u64) << 32 | k as u64).wrapping_mul(0x9e3779b97f4a7c15);
            let seq = facetalk_synth::synthesize_sequence(
                &head, &identity, &params, &canonical, item, &dir, &capture, seed, &device,
            )
            .with_context(|| format!("{}: {:?} ({})", dir.display(), item.text, item.voice.name))?;
            frames += seq.frames;
            seconds += seq.seconds;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    tracing::info!(
        sequences = total,
        frames,
        audio_s = format!("{seconds:.1}"),
        "dataset written to {}",
        args.output.display()
    );
    Ok(())
}

/// Removes a dataset's files from `dir`: the model file and the subject folders.
fn clear_dataset(dir: &std::path::Path) -> Result<()> {
    fingerprint::remove(&dir.join("head.safetensors"))?;
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?;
    for entry in entries.filter_map(|e| e.ok()) {
        if entry.file_name().to_string_lossy().starts_with("subject_") {
            fingerprint::remove(&entry.path())?;
        }
    }
    Ok(())
}
