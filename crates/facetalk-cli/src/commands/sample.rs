//! `facetalk sample`: speech (or its features) to expression-code sequences with a trained
//! diffusion model.

use std::path::PathBuf;

use anyhow::{Result, bail};
use facetalk_core::DeviceChoice;

use crate::stages::encode::{Encoder, PrecisionArgs};
use crate::stages::read_frames;
use crate::stages::sample::{
    SamplerArgs, audio_features, check_encoder, load_model, output_paths, sample_codes, write_codes,
};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Speech recording (WAV). Not needed with --features.
    #[arg(required_unless_present = "features")]
    pub audio: Option<PathBuf>,
    /// Diffusion checkpoint (`checkpoint.safetensors` of a `facetalk train` run).
    #[arg(long)]
    pub model: PathBuf,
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
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    args.sampler.validate()?;
    let device = args.device.device();
    let model = load_model(&args.model, &device)?;
    let features = match (&args.features, &args.audio) {
        (Some(path), _) => read_frames(path, "features")?,
        (None, Some(wav)) => {
            let encoder =
                Encoder::load(args.wav2vec2.as_deref(), &device, args.precision.precision)?;
            check_encoder(&encoder, &model)?;
            audio_features(&encoder, &model, wav)?
        }
        (None, None) => bail!("give an audio file or --features"),
    };
    let source = args
        .features
        .as_ref()
        .or(args.audio.as_ref())
        .expect("one of them");
    let outputs = output_paths(&args.output, args.sampler.samples);
    let precision = args.precision.precision;
    let codes = sample_codes(
        &model,
        &args.model,
        &features,
        &args.sampler,
        precision,
        &device,
    )?;
    for (path, sample) in outputs.iter().zip(codes) {
        write_codes(
            path,
            &sample,
            &model,
            &args.model,
            source,
            &args.sampler,
            precision,
        )?;
    }
    tracing::info!(samples = outputs.len(), output = %outputs[0].display(), "expression codes written");
    Ok(())
}
