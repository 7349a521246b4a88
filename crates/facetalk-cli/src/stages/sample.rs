//! Sampling expression codes with a trained diffusion model, and writing them: `sample` and
//! `animate`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::Device;
use facetalk_audio::{FrameRate, WindowConfig};
use facetalk_core::{HostTensor, Precision, write_safetensors};
use facetalk_diffusion::{DiffusionModel, SampleConfig, SamplerKind};
use indicatif::{ProgressBar, ProgressStyle};

use super::encode::Encoder;
use super::numbered;

/// The sampler flags of `sample` and `animate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SamplerArgs {
    /// ddpm (the paper's 1000 steps), ddim or dpm (DPM-Solver++(2M)) [config: sampling.sampler].
    #[arg(long)]
    pub sampler: Option<SamplerKind>,
    /// Network evaluations for ddim / dpm [config: sampling.steps].
    #[arg(long)]
    pub steps: Option<usize>,
    /// DDIM noise, 0 (deterministic) to 1 [config: sampling.eta].
    #[arg(long)]
    pub eta: Option<f64>,
    /// Classifier-free guidance weight w (paper Eq. 10): 1 conditional, > 1 stronger audio
    /// [config: sampling.guidance].
    #[arg(long)]
    pub guidance: Option<f64>,
    /// Seeds the noise: the same seed gives the same codes [config: sampling.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Sequences to draw for the same audio (diversity).
    #[arg(long, default_value_t = 1)]
    pub samples: usize,
}

impl SamplerArgs {
    /// Rejects flags no sampler can use, before any work (NaN or infinite weights, no steps).
    pub fn validate(&self) -> Result<()> {
        if self.samples == 0 {
            bail!("--samples must be at least 1");
        }
        if self.steps == Some(0) {
            bail!("--steps must be at least 1");
        }
        if let Some(w) = self.guidance
            && !w.is_finite()
        {
            bail!("--guidance must be a finite number, got {w}");
        }
        if let Some(eta) = self.eta
            && !(eta.is_finite() && eta >= 0.0)
        {
            bail!("--eta must be a finite number >= 0, got {eta}");
        }
        Ok(())
    }

    /// The model's sampling config with these flags applied, the denoiser's products in
    /// `precision` (`--precision`, shared with the encoder).
    pub fn apply(&self, base: &SampleConfig, precision: Precision) -> SampleConfig {
        let mut c = base.clone();
        c.precision = precision;
        c.sampler = self.sampler.unwrap_or(c.sampler);
        c.steps = self.steps.unwrap_or(c.steps);
        c.eta = self.eta.unwrap_or(c.eta);
        c.guidance = self.guidance.unwrap_or(c.guidance);
        c.seed = self.seed.unwrap_or(c.seed);
        c
    }
}

pub fn load_model(path: &Path, device: &Device) -> Result<DiffusionModel> {
    let model = DiffusionModel::load(path, device)
        .with_context(|| format!("loading diffusion model {}", path.display()))?;
    tracing::info!(
        step = model.step,
        expression_dim = model.config.model.expression_dim,
        head_model = model.head_model.as_deref().unwrap_or("unknown"),
        "diffusion model"
    );
    Ok(model)
}

/// Features of `wav` at the model's frame rate (the encoder checked by [`check_encoder`]).
pub fn audio_features(encoder: &Encoder, model: &DiffusionModel, wav: &Path) -> Result<HostTensor> {
    let (features, _) = encoder.encode(wav, FrameRate::Fps(model.fps), &WindowConfig::default())?;
    Ok(features)
}

/// Refuses an encoder other than the one `model` was trained on, by the hash of its weights (a
/// model written before the hash only warns on a different name). Callers check right after
/// loading the encoder, before any work.
pub fn check_encoder(encoder: &Encoder, model: &DiffusionModel) -> Result<()> {
    let Some(trained) = &model.audio_encoder else {
        return Ok(());
    };
    match &trained.sha256 {
        Some(sha) if *sha != encoder.sha256 => bail!(
            "the diffusion model was trained on the features of {} (weights sha256 {}), not of {} \
             (sha256 {}): another encoder's features give motion unrelated to the speech; pass \
             the encoder it was trained on with --wav2vec2",
            trained.name,
            &sha[..12.min(sha.len())],
            encoder.name,
            &encoder.sha256[..12]
        ),
        None if trained.name != encoder.name => tracing::warn!(
            trained_with = %trained.name, using = %encoder.name,
            "the audio encoder differs from the model's"
        ),
        _ => {}
    }
    Ok(())
}

/// OUT itself for one sample, OUT.0.safetensors ... for several.
pub fn output_paths(out: &Path, samples: usize) -> Vec<PathBuf> {
    if samples <= 1 {
        return vec![out.to_path_buf()];
    }
    (0..samples).map(|k| numbered(out, k)).collect()
}

/// Samples `args.samples` sequences with a progress bar.
pub fn sample_codes(
    model: &DiffusionModel,
    model_path: &Path,
    features: &HostTensor,
    args: &SamplerArgs,
    precision: Precision,
    device: &Device,
) -> Result<Vec<HostTensor>> {
    let config = args.apply(&model.config.sampling, precision);
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template(
            "sampling [{bar:40}] {pos}/{len} steps, {elapsed} (eta {eta})",
        )
        .expect("valid template"),
    );
    let started = Instant::now();
    let codes = model
        .sample(
            features,
            args.samples.max(1),
            &config,
            device,
            &mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            },
        )
        .with_context(|| format!("sampling with {}", model_path.display()))?;
    bar.finish_and_clear();
    let frames = features.shape[0];
    tracing::info!(
        frames,
        sampler = ?config.sampler,
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "sampled"
    );
    Ok(codes)
}

/// An expression sequence file (design: tensor `expression`, metadata fps, model, provenance).
pub fn write_codes(
    path: &Path,
    codes: &HostTensor,
    model: &DiffusionModel,
    model_path: &Path,
    source: &Path,
    args: &SamplerArgs,
    precision: Precision,
) -> Result<()> {
    let config = args.apply(&model.config.sampling, precision);
    let mut metadata = BTreeMap::from([
        ("fps".to_string(), model.fps.to_string()),
        ("frames".into(), codes.shape[0].to_string()),
        ("source".into(), source.display().to_string()),
        ("diffusion_model".into(), model_path.display().to_string()),
        (
            "sampler".into(),
            format!("{:?}", config.sampler).to_lowercase(),
        ),
        ("steps".into(), config.steps.to_string()),
        ("eta".into(), config.eta.to_string()),
        ("guidance".into(), config.guidance.to_string()),
        ("seed".into(), config.seed.to_string()),
        ("precision".into(), config.precision.to_string()),
        (
            "producer".into(),
            format!("facetalk {} sample", env!("CARGO_PKG_VERSION")),
        ),
    ]);
    if let Some(m) = &model.head_model {
        metadata.insert("model".into(), m.clone());
    }
    write_safetensors(path, &[("expression", codes)], metadata)?;
    Ok(())
}
