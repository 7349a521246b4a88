//! `facetalk sample`: speech (or its features) to expression-code sequences with a trained
//! diffusion model.

use std::path::PathBuf;

use anyhow::Result;
use facetalk_pipeline::demo;
use facetalk_pipeline::job::numbered;
use facetalk_tensor::TensorFile;

use crate::args::{DeviceArgs, PrecisionArgs, SamplerArgs};
use crate::bars::Bars;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV). Not needed with --features.
    #[arg(required_unless_present = "features")]
    pub audio: Option<PathBuf>,
    /// Diffusion model (`model.safetensors` or `checkpoint.safetensors` of a `facetalk train`
    /// run) [default: the bundled demo].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// wav2vec 2.0 folder: must be the encoder the model was trained with [default: the
    /// bundled demo].
    #[arg(long)]
    pub wav2vec2: Option<PathBuf>,
    #[command(flatten)]
    pub precision: PrecisionArgs,
    /// Precomputed features (`facetalk features`, tensor `features` [N, hidden]) instead of audio.
    #[arg(long, conflicts_with_all = ["audio", "wav2vec2"])]
    pub features: Option<PathBuf>,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Output: tensor `expression` [N, d_exp]; with --samples K > 1, OUT.0.safetensors ... .
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    args.sampler.validate()?;
    let device = args.device.device()?;
    let model = demo::diffusion_or_bundled(args.model.as_deref(), &device)?;
    let precision = args.precision.precision;
    let bars = Bars::default();
    let (features, source) = match (&args.features, &args.audio) {
        (Some(path), _) => (TensorFile::open(path)?.frames("features")?.clone(), path),
        (None, Some(wav)) => {
            let encoder = demo::encoder_or_bundled(args.wav2vec2.as_deref(), &device)?
                .with_precision(precision)?;
            encoder.check_serves(&model.model)?;
            (encoder.features_for(&model.model, wav, &bars)?, wav)
        }
        (None, None) => anyhow::bail!("give an audio file or --features"),
    };
    let config = args
        .sampler
        .overrides()
        .apply(&model.model.config.sampling, precision);
    let samples = args.sampler.samples;
    let producer = format!("facetalk {} sample", env!("CARGO_PKG_VERSION"));
    let source = source.display().to_string();
    let codes = model.sample(
        &features, &source, &config, samples, &producer, &device, &bars,
    )?;
    // OUT itself for one sample, OUT.0.safetensors ... for several.
    for (k, sequence) in codes.iter().enumerate() {
        let path = match samples {
            1 => args.output.clone(),
            _ => numbered(&args.output, k),
        };
        sequence.write(&path)?;
    }
    tracing::info!(samples, output = %args.output.display(), "expression codes written");
    Ok(())
}
