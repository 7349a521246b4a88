//! Sampling expression codes for speech: the run's overrides of a model's sampling config, and
//! the provenance an expression sequence records.

use std::collections::BTreeMap;

use facetalk_diffusion::{SampleConfig, SamplerKind};
use facetalk_kernels::Precision;

use crate::error::{PipelineError, Result};

/// A run's changes to the sampling config a diffusion model carries (`None`: the model's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SamplerOverrides {
    pub sampler: Option<SamplerKind>,
    pub steps: Option<usize>,
    pub eta: Option<f64>,
    pub guidance: Option<f64>,
    pub seed: Option<u64>,
}

impl SamplerOverrides {
    /// Rejects values no sampler can use, before any work (NaN or infinite weights, no steps).
    pub fn validate(&self) -> Result<()> {
        let invalid = |m: String| Err(PipelineError::Invalid(m));
        if self.steps == Some(0) {
            return invalid("--steps must be at least 1".into());
        }
        if let Some(w) = self.guidance
            && !w.is_finite()
        {
            return invalid(format!("--guidance must be a finite number, got {w}"));
        }
        if let Some(eta) = self.eta
            && !(eta.is_finite() && eta >= 0.0)
        {
            return invalid(format!("--eta must be a finite number >= 0, got {eta}"));
        }
        Ok(())
    }

    /// `base` (a model's sampling config) with these overrides applied, the denoiser's
    /// products in `precision`.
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

/// What an expression sequence sampled from `source` by the diffusion model `model` records
/// (docs/formats.md); `producer` names the command or program.
pub fn provenance(
    source: &str,
    model: &str,
    head_model: Option<&str>,
    config: &SampleConfig,
    producer: &str,
) -> BTreeMap<String, String> {
    let mut metadata = BTreeMap::from([
        ("source".to_string(), source.to_string()),
        ("diffusion_model".into(), model.to_string()),
        (
            "sampler".into(),
            format!("{:?}", config.sampler).to_lowercase(),
        ),
        ("steps".into(), config.steps.to_string()),
        ("eta".into(), config.eta.to_string()),
        ("guidance".into(), config.guidance.to_string()),
        ("seed".into(), config.seed.to_string()),
        ("precision".into(), config.precision.to_string()),
        ("producer".into(), producer.to_string()),
    ]);
    if let Some(m) = head_model {
        metadata.insert("model".into(), m.to_string());
    }
    metadata
}
