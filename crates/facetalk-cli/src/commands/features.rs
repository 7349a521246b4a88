//! `facetalk features`: speech -> wav2vec 2.0 features at the animation frame rate.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use facetalk_audio::{FrameRate, Wav2Vec2, WindowConfig, load_wav_16k};
use facetalk_core::{DeviceChoice, write_safetensors};

use crate::demo;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV: PCM 8/16/24/32-bit or 32-bit float, any rate and channel count).
    pub input: PathBuf,
    /// Hugging Face wav2vec 2.0 folder (`config.json` + `model.safetensors`), e.g. a download of
    /// facebook/wav2vec2-base-960h. Default: the bundled demo encoder (random weights).
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    /// Output frame rate: N = round(seconds * fps) frames.
    #[arg(long, default_value_t = 24.0, conflicts_with_all = ["frames", "native"])]
    pub fps: f64,
    /// Exactly this many output frames (e.g. the length of a motion sequence).
    #[arg(long, conflicts_with = "native")]
    pub frames: Option<usize>,
    /// The encoder's native rate (50 Hz), no resampling of the features.
    #[arg(long)]
    pub native: bool,
    /// Longest audio encoded in one attention pass; longer clips use overlapping windows.
    #[arg(long, default_value_t = WindowConfig::default().window_s)]
    pub window_s: f64,
    /// Overlap of consecutive windows, seconds.
    #[arg(long, default_value_t = WindowConfig::default().overlap_s)]
    pub overlap_s: f64,
    /// Compute device.
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
    /// Output file: tensor `features` [N, hidden] (f32) with metadata.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if !(args.fps.is_finite() && args.fps > 0.0) {
        anyhow::bail!("--fps must be a positive number, got {}", args.fps);
    }
    if args.window_s <= 0.0 || args.overlap_s < 0.0 {
        anyhow::bail!("--window-s must be positive and --overlap-s non-negative");
    }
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
        (false, None) => FrameRate::Fps(args.fps),
    };
    let window = WindowConfig {
        window_s: args.window_s,
        overlap_s: args.overlap_s,
    };
    tracing::info!(
        input = %args.input.display(),
        seconds = format!("{:.2}", wav.duration_s()),
        "encoding"
    );
    let started = Instant::now();
    let features = encoder
        .encode(&wav, rate, &window)
        .with_context(|| format!("encoding {}", args.input.display()))?;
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
