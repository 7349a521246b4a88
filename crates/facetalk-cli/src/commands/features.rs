//! `facetalk features`: speech -> wav2vec 2.0 features at the animation frame rate.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use facetalk_audio::{AudioConfig, FrameRate};
use facetalk_tensor::{load_toml, write_safetensors};

use crate::args::{DeviceArgs, PrecisionArgs};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV: PCM 8/16/24/32-bit or 32-bit float, any rate and channel count).
    pub input: PathBuf,
    /// Hugging Face wav2vec 2.0 folder (`config.json` + `model.safetensors`), e.g. a download of
    /// facebook/wav2vec2-base-960h. Default: the bundled demo encoder (trained on synthetic speech, docs/demo.md).
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    #[command(flatten)]
    pub precision: PrecisionArgs,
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
    #[command(flatten)]
    pub device: DeviceArgs,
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
    if !(config.window.window_s > 0.0
        && config.window.overlap_s >= 0.0
        && config.window.overlap_s < config.window.window_s)
    {
        anyhow::bail!(
            "the window must be positive and the overlap non-negative and shorter, got {} s \
             and {} s",
            config.window.window_s,
            config.window.overlap_s
        );
    }
    Ok(config)
}

pub fn run(args: Args) -> Result<()> {
    let config = settings(&args)?;
    let device = args.device.device()?;
    let encoder = facetalk_pipeline::demo::encoder_or_bundled(args.wav2vec2.as_deref(), &device)?
        .with_precision(args.precision.precision)?;
    let rate = match (args.native, args.frames) {
        (true, _) => FrameRate::Native,
        (false, Some(n)) => FrameRate::Frames(n),
        (false, None) => FrameRate::Fps(config.fps),
    };
    let started = Instant::now();
    let (features, duration_s) =
        encoder.encode(&args.input, rate, &config.window, &Bars::default())?;
    let n = features.shape[0];
    let fps = match rate {
        FrameRate::Native => encoder.model.config.native_fps(),
        FrameRate::Fps(f) => f,
        FrameRate::Frames(n) => n as f64 / duration_s,
    };
    let metadata = BTreeMap::from([
        ("fps".into(), format!("{fps}")),
        ("frames".into(), n.to_string()),
        ("source".into(), args.input.display().to_string()),
        ("model".into(), encoder.name()),
        ("hidden_size".into(), features.shape[1].to_string()),
        ("precision".into(), args.precision.precision.to_string()),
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
