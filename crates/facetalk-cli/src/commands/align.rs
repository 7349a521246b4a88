//! `facetalk align`: phoneme timings of a recording with a known text (forced alignment,
//! `facetalk_pipeline::speech::align`), in the `phonemes.tsv` format `synth` writes.

use std::path::PathBuf;

use anyhow::{Context, Result};
use facetalk_eval::{BoundaryErrors, matched_errors_ms};
use facetalk_pipeline::demo;
use facetalk_pipeline::speech::{AlignOptions, SpokenText, align};

use crate::args::DeviceArgs;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV, any rate and channel count).
    pub audio: PathBuf,
    /// What is said in it; espeak-ng turns it into the phonemes to place.
    #[arg(long)]
    pub text: String,
    /// The espeak-ng voice whose pronunciation the text gets (its accent: en-us, en-gb,
    /// en-gb-scotland, ...).
    #[arg(long, default_value = "en-us")]
    pub voice: String,
    /// A phoneme-trained encoder (a `train-encoder` output) [default: the bundled demo's].
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    /// The rate the encoder was trained at (its training config's `fps`).
    #[arg(long, default_value_t = AlignOptions::default().fps)]
    pub fps: f64,
    /// The grid the phonemes are placed on, ms.
    #[arg(long, default_value_t = AlignOptions::default().resolution_ms)]
    pub resolution_ms: f64,
    /// The shortest a phoneme may last, ms.
    #[arg(long, default_value_t = AlignOptions::default().min_phoneme_ms)]
    pub min_phoneme_ms: f64,
    /// The shortest a pause may last where there is one (pauses may be skipped), ms.
    #[arg(long, default_value_t = AlignOptions::default().min_pause_ms)]
    pub min_pause_ms: f64,
    /// Known timings (e.g. a `synth` clip's phonemes.tsv, or a hand-labelled reference): prints
    /// how far the aligned starts of the phonemes both name are from them (median, 90th
    /// percentile, largest).
    #[arg(long)]
    pub compare: Option<PathBuf>,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Output: `start_ms<TAB>phoneme` per line.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let (encoder, head) =
        demo::phoneme_encoder_or_bundled(args.wav2vec2.as_deref(), &args.device.device()?)?;
    let text = SpokenText::new(&args.text, &args.voice)
        .with_context(|| format!("phonemes of {:?} in voice {}", args.text, args.voice))?;
    let options = AlignOptions {
        fps: args.fps,
        resolution_ms: args.resolution_ms,
        min_phoneme_ms: args.min_phoneme_ms,
        min_pause_ms: args.min_pause_ms,
    };
    let rows = align(&encoder, &head, &args.audio, &text, &options)?;
    let tsv: String = rows.iter().map(|(ms, p)| format!("{ms}\t{p}\n")).collect();
    facetalk_tensor::atomic_write(&args.output, |w| {
        std::io::Write::write_all(w, tsv.as_bytes())
    })?;
    tracing::info!(
        phonemes = rows.len(),
        output = %args.output.display(),
        "aligned"
    );
    if let Some(truth) = &args.compare {
        // The phonemes both name, in order: a reference may come from another phoneme set.
        let errors = matched_errors_ms(&rows, &facetalk_synth::read_phonemes(truth)?);
        let e = BoundaryErrors::of(&errors);
        println!(
            "{} phonemes matched: start error median {:.0} ms, 90th percentile {:.0} ms, \
             largest {:.0} ms",
            e.phonemes, e.median_ms, e.p90_ms, e.max_ms
        );
    }
    Ok(())
}
