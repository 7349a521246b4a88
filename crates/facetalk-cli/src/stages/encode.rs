//! Speech to frame-aligned wav2vec 2.0 features: `features`, `train`, `sample` and `animate`.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::Device;
use facetalk_audio::{FrameRate, Wav2Vec2, WindowConfig, load_wav_16k};
use facetalk_core::{HostTensor, Precision};
use facetalk_diffusion::AudioEncoderId;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::demo;

/// `--precision`: the number format of the frozen networks' products on the CPU.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct PrecisionArgs {
    /// The matrix products of wav2vec 2.0 and, where the command samples, of the denoiser: f32,
    /// or bf16 (operands rounded to bfloat16, sums in f32: about 1 % off f32 and faster on
    /// CPUs with AVX512-BF16; docs/benchmarks.md).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
}

/// An encoder, the name recorded in the files it helps write and the SHA-256 of its weights.
pub struct Encoder {
    pub model: Wav2Vec2,
    pub name: String,
    pub sha256: String,
}

impl Encoder {
    /// The wav2vec 2.0 folder given, or the bundled demo encoder, its products in `precision`.
    pub fn load(dir: Option<&Path>, device: &Device, precision: Precision) -> Result<Self> {
        let mut encoder = match dir {
            Some(dir) => Self {
                model: Wav2Vec2::load(dir, device)
                    .with_context(|| format!("loading wav2vec 2.0 from {}", dir.display()))?,
                name: dir.display().to_string(),
                sha256: crate::fingerprint::sha256(&dir.join("model.safetensors"))?,
            },
            None => {
                tracing::warn!("no --wav2vec2 given: using the {}", demo::WAV2VEC2_NAME);
                Self {
                    model: demo::wav2vec2(device)?,
                    name: demo::WAV2VEC2_NAME.to_string(),
                    sha256: crate::fingerprint::sha256_bytes(demo::WAV2VEC2_WEIGHTS),
                }
            }
        };
        encoder.model = encoder.model.with_precision(precision)?;
        Ok(encoder)
    }

    /// What a diffusion model trained on this encoder's features records of it.
    pub fn id(&self) -> AudioEncoderId {
        AudioEncoderId {
            name: self.name.clone(),
            sha256: Some(self.sha256.clone()),
        }
    }

    /// Features [N, hidden] of a WAV file at `rate`, with a progress bar for long clips.
    pub fn encode(
        &self,
        wav_path: &Path,
        rate: FrameRate,
        window: &WindowConfig,
    ) -> Result<(HostTensor, f64)> {
        let wav = load_wav_16k(wav_path)?;
        tracing::info!(
            input = %wav_path.display(),
            seconds = format!("{:.2}", wav.duration_s()),
            "encoding"
        );
        let bar = ProgressBar::hidden();
        let features = self
            .model
            .encode_reporting(&wav, rate, window, &mut |done, total| {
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
            .with_context(|| format!("encoding {}", wav_path.display()))?;
        bar.finish_and_clear();
        Ok((features, wav.duration_s()))
    }
}
