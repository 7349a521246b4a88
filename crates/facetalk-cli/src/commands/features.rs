//! `facetalk features`: speech -> wav2vec 2.0 features at the animation frame rate.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use facetalk_audio::{AudioConfig, FrameRate, Wav2Vec2, load_wav_16k};
use facetalk_core::{DeviceChoice, load_toml, write_safetensors};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::demo;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV: PCM 8/16/24/32-bit or 32-bit float, any rate and channel count).
    pub input: PathBuf,
    /// Hugging Face wav2vec 2.0 folder (`config.json` + `model.safetensors`), e.g. a download of
    /// facebook/wav2vec2-base-960h. Default: the bundled demo encoder (random weights).
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    /// Audio settings (TOML, see configs/audio.toml); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output frame rate: N = round(seconds * fps) frames [config default: 24].
    #[arg(long, conflicts_with_all = ["frames", "native"])]
    pub fps: Option<f64>,
    /// Exactly this many output frames (e.g. the length of a motion sequence).
    #[arg(long, conflicts_with = "native")]
    pub frames: Option<usize>,
    /// The encoder's native rate (50 Hz), no resampling of the features.
    #[arg(long)]
    pub native: bool,
    /// Longest audio encoded in one attention pass, seconds; longer clips use overlapping
    /// windows [config default: 20].
    #[arg(long)]
    pub window_s: Option<f64>,
    /// Overlap of consecutive windows, seconds [config default: 4].
    #[arg(long)]
    pub overlap_s: Option<f64>,
    /// Compute device.
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
    /// Output file: tensor `features` [N, hidden] (f32) with metadata.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// The config file (or the defaults) with the command-line overrides applied.
fn settings(args: &Args) -> Result<AudioConfig> {
    let mut config: AudioConfig = match &args.config {
        Some(path) => load_toml(path)?,
        None => AudioConfig::default(),
    };
    config.fps = args.fps.unwrap_or(config.fps);
    config.window.window_s = args.window_s.unwrap_or(config.window.window_s);
    config.window.overlap_s = args.overlap_s.unwrap_or(config.window.overlap_s);
    if !(config.fps.is_finite() && config.fps > 0.0) {
        anyhow::bail!("fps must be a positive number, got {}", config.fps);
    }
    if !(config.window.window_s > 0.0 && config.window.overlap_s >= 0.0) {
        anyhow::bail!(
            "the window must be positive and the overlap non-negative, got {} s and {} s",
            config.window.window_s,
            config.window.overlap_s
        );
    }
    Ok(config)
}

pub fn run(args: Args) -> Result<()> {
    let config = settings(&args)?;
    let device = args.device.device();
    let (encoder, model_name) = match &args.wav2vec2 {
        Some(dir) => (
            Wav2Vec2::load(dir, &device)
                .with_context(|| format!("loading wav2vec 2.0 from {}", dir.display()))?,
            dir.display().to_string(),
        ),
        None => {
            tracing::warn!("no --wav2vec2 given: using the {}", demo::WAV2VEC2_NAME);
            (demo::wav2vec2(&device)?, demo::WAV2VEC2_NAME.to_string())
        }
    };
    let wav = load_wav_16k(&args.input)?;
    let rate = match (args.native, args.frames) {
        (true, _) => FrameRate::Native,
        (false, Some(n)) => FrameRate::Frames(n),
        (false, None) => FrameRate::Fps(config.fps),
    };
    tracing::info!(
        input = %args.input.display(),
        seconds = format!("{:.2}", wav.duration_s()),
        "encoding"
    );
    let started = Instant::now();
    let bar = ProgressBar::hidden();
    let features = encoder
        .encode_reporting(&wav, rate, &config.window, &mut |done, total| {
            // Only long clips get a bar; a short one is done before it would draw.
            if total > 2 && bar.is_hidden() {
                bar.set_draw_target(ProgressDrawTarget::stderr());
                bar.set_style(
                    ProgressStyle::with_template(
                        "encoding [{bar:40}] {pos}/{len} chunks, {elapsed} (eta {eta})",
                    )
                    .expect("valid template"),
                );
            }
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        })
        .with_context(|| format!("encoding {}", args.input.display()))?;
    bar.finish_and_clear();
    let n = features.shape[0];
    let fps = match rate {
        FrameRate::Native => encoder.config.native_fps(),
        FrameRate::Fps(f) => f,
        FrameRate::Frames(n) => n as f64 / wav.duration_s(),
    };
    let metadata = BTreeMap::from([
        ("fps".into(), format!("{fps}")),
        ("frames".into(), n.to_string()),
        ("source".into(), args.input.display().to_string()),
        ("model".into(), model_name),
        ("hidden_size".into(), features.shape[1].to_string()),
        (
            "producer".into(),
            format!("facetalk {} features", env!("CARGO_PKG_VERSION")),
        ),
    ]);
    write_safetensors(&args.output, &[("features", &features)], metadata)?;
    tracing::info!(
        frames = n,
        hidden = features.shape[1],
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        output = %args.output.display(),
        "wrote features"
    );
    Ok(())
}
