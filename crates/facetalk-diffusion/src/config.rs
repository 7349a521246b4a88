//! Every number of the diffusion stage (`configs/diffusion.toml`); defaults from the paper, and
//! where it is silent, the choice recorded next to the field.

use facetalk_kernels::Precision;
use serde::{Deserialize, Serialize};

/// The denoiser G (paper Sec. 4, suppl. B).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenoiserConfig {
    /// NPHM expression-code dimension.
    pub expression_dim: usize,
    /// Width of the per-frame audio features (wav2vec 2.0 hidden size).
    pub audio_dim: usize,
    /// Latent width of the decoder.
    pub d_model: usize,
    pub n_layers: usize,
    pub n_heads: usize,
    /// Width of each block's feed-forward layer.
    pub d_ff: usize,
    /// On each sub-layer output and inside the feed-forward (not stated by the paper; EDGE 0.1).
    pub dropout: f64,
    /// Motion positions are not stated by the paper. Self-attention scores get an ALiBi bias
    /// `-slope_h * floor((i - j) / period)` (FaceFormer's periodic form): it depends only on the
    /// distance, so a model trained on 48-frame clips applies unchanged to any length.
    pub alibi_period: usize,
    /// The expression-audio alignment mask of Eq. 7: frame i's cross-attention sees audio frame
    /// i only. `false` is the paper's ablation without it: every frame attends to the whole
    /// clip's audio, through the query and key projections (and LN_2) that the aligned form
    /// does not need. Such a model trains and samples on Burn ops (the host passes implement
    /// the aligned form).
    pub alignment_mask: bool,
}

impl Default for DenoiserConfig {
    fn default() -> Self {
        Self {
            expression_dim: 200,
            audio_dim: 768,
            d_model: 256,
            n_layers: 4,
            n_heads: 8,
            d_ff: 1024,
            dropout: 0.1,
            alibi_period: 1,
            alignment_mask: true,
        }
    }
}

/// The noise schedule (paper Eq. 3): cosine, as Nichol & Dhariwal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    pub timesteps: usize,
    pub cosine_s: f64,
    pub max_beta: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            timesteps: 1000,
            cosine_s: 0.008,
            max_beta: 0.999,
        }
    }
}

/// Training (paper Sec. 4 and 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Frames per training clip (2 s at 24 fps).
    pub clip_frames: usize,
    /// Clips per step (not stated by the paper).
    pub batch_size: usize,
    pub steps: usize,
    pub learning_rate: f64,
    /// PyTorch's Adam epsilon (Burn's default is 1e-5).
    pub adam_epsilon: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    /// Probability of replacing a clip's audio by the null condition (classifier-free guidance).
    pub null_audio_probability: f64,
    /// Expression augmentation (Eq. 8): the codes of a clip are scaled by r ~ U(a, b). The paper
    /// gives no bounds; [0.8, 1.2] is symmetric around 1, so the mean amplitude of the training
    /// motion is unchanged, and +-20 % stays within the spread of speaking styles.
    pub augment_min: f64,
    pub augment_max: f64,
    /// Gaussian noise added to every audio feature of a training clip, in units of that
    /// feature's standard deviation over the training sequences (not in the paper, which
    /// trains on a fixed encoder's features of many real voices: 0). On a synthetic corpus of
    /// few voices it keeps the denoiser from leaning on feature detail that other voices do not
    /// reproduce.
    pub audio_noise: f64,
    /// Weight of a velocity term beside Eq. 4: the mean squared error of x0_hat's
    /// frame-to-frame differences against x0's, as MDM (Tevet et al. 2023) trains motion
    /// diffusion and FaceFormer-style models train speech-driven faces. Not in the paper: 0.
    pub velocity_weight: f64,
    /// EMA decay per step, with the usual warm-up min(decay, (1 + step) / (10 + step)) so early
    /// checkpoints are usable; sampling uses the EMA weights.
    pub ema_decay: f64,
    /// Steps between checkpoints (and validation).
    pub checkpoint_every: usize,
    /// Steps between loss-log lines.
    pub log_every: usize,
    /// Validation clips per held-out sequence (fixed noise, fixed timesteps).
    pub validation_clips: usize,
    /// Share of sequences held out when the manifest marks none (every k-th sequence).
    pub validation_fraction: f64,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            clip_frames: 48,
            batch_size: 32,
            steps: 100_000,
            learning_rate: 1e-4,
            adam_epsilon: 1e-8,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            null_audio_probability: 0.25,
            augment_min: 0.8,
            augment_max: 1.2,
            audio_noise: 0.0,
            velocity_weight: 0.0,
            ema_decay: 0.9999,
            checkpoint_every: 1000,
            log_every: 50,
            validation_clips: 4,
            validation_fraction: 0.1,
            seed: 0,
        }
    }
}

/// Which reverse process turns noise into codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// Ancestral sampling over all T steps (paper Eq. 9).
    Ddpm,
    /// DDIM over a subset of the original timesteps.
    Ddim,
    /// DPM-Solver++(2M) with the data (x0) prediction.
    Dpm,
}

impl std::str::FromStr for SamplerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ddpm" => Ok(Self::Ddpm),
            "ddim" => Ok(Self::Ddim),
            "dpm" | "dpm++" | "dpmsolver" => Ok(Self::Dpm),
            other => Err(format!("unknown sampler `{other}` (ddpm, ddim, dpm)")),
        }
    }
}

/// Sampling (paper Eq. 9-10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleConfig {
    pub sampler: SamplerKind,
    /// Network evaluations for DDIM and DPM-Solver++ (DDPM always uses all T).
    pub steps: usize,
    /// DDIM noise: 0 deterministic, 1 DDPM-like.
    pub eta: f64,
    /// Classifier-free guidance weight w (Eq. 10): 1 is purely conditional, 0 ignores the audio.
    pub guidance: f64,
    /// Longest sequence denoised in one pass; longer ones use overlapping windows that share
    /// one noisy state, blended at every step.
    pub window_frames: usize,
    pub overlap_frames: usize,
    /// Windows per network call (bounds memory on long audio).
    pub windows_per_batch: usize,
    pub seed: u64,
    /// The denoiser's matrix products (the CPU's host path only): bf16 rounds their operands,
    /// as PyTorch's CPU autocast does. A choice of the run (`--precision`), like the device,
    /// not of the model: never in config files or checkpoints.
    #[serde(skip)]
    pub precision: Precision,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self {
            sampler: SamplerKind::Ddim,
            steps: 50,
            eta: 0.0,
            guidance: 1.0,
            window_frames: 240,
            overlap_frames: 48,
            windows_per_batch: 8,
            seed: 0,
            precision: Precision::F32,
        }
    }
}

/// `configs/diffusion.toml`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffusionConfig {
    pub model: DenoiserConfig,
    pub schedule: ScheduleConfig,
    pub training: TrainConfig,
    pub sampling: SampleConfig,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_is_the_default() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/diffusion.toml");
        let config: DiffusionConfig = facetalk_tensor::load_toml(path).unwrap();
        assert_eq!(config, DiffusionConfig::default());
    }

    #[test]
    fn the_demo_config_parses() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/demo-diffusion.toml"
        );
        let config: DiffusionConfig = facetalk_tensor::load_toml(path).unwrap();
        // The parametric head's 8 parameters, the demo encoder's 64 channels.
        assert_eq!(config.model.expression_dim, 8);
        assert_eq!(config.model.audio_dim, 64);
    }
}
