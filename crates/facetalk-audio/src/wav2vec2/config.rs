//! The subset of the Hugging Face `Wav2Vec2Config` (`config.json`) that inference reads.
//! Field names are the Python ones, so the file is read as published.

use serde::{Deserialize, Serialize};

/// Normalisation of the convolutional feature encoder (`feat_extract_norm`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatExtractNorm {
    /// GroupNorm with one group per channel, first conv layer only (wav2vec2-base).
    Group,
    /// LayerNorm over channels after every conv layer (wav2vec2-large / lv60).
    Layer,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wav2Vec2Config {
    #[serde(default = "d::hidden_size")]
    pub hidden_size: usize,
    #[serde(default = "d::num_hidden_layers")]
    pub num_hidden_layers: usize,
    #[serde(default = "d::num_attention_heads")]
    pub num_attention_heads: usize,
    #[serde(default = "d::intermediate_size")]
    pub intermediate_size: usize,
    #[serde(default = "d::conv_dim")]
    pub conv_dim: Vec<usize>,
    #[serde(default = "d::conv_kernel")]
    pub conv_kernel: Vec<usize>,
    #[serde(default = "d::conv_stride")]
    pub conv_stride: Vec<usize>,
    #[serde(default)]
    pub conv_bias: bool,
    #[serde(default = "d::num_conv_pos_embeddings")]
    pub num_conv_pos_embeddings: usize,
    #[serde(default = "d::num_conv_pos_embedding_groups")]
    pub num_conv_pos_embedding_groups: usize,
    #[serde(default = "d::feat_extract_norm")]
    pub feat_extract_norm: FeatExtractNorm,
    /// `true`: pre-LN encoder with a final LayerNorm (large); `false`: post-LN (base).
    #[serde(default)]
    pub do_stable_layer_norm: bool,
    #[serde(default = "d::layer_norm_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "d::gelu")]
    pub hidden_act: String,
    #[serde(default = "d::gelu")]
    pub feat_extract_activation: String,
}

/// Defaults of `transformers.Wav2Vec2Config` (= facebook/wav2vec2-base).
mod d {
    use super::FeatExtractNorm;
    pub fn hidden_size() -> usize {
        768
    }
    pub fn num_hidden_layers() -> usize {
        12
    }
    pub fn num_attention_heads() -> usize {
        12
    }
    pub fn intermediate_size() -> usize {
        3072
    }
    pub fn conv_dim() -> Vec<usize> {
        vec![512; 7]
    }
    pub fn conv_kernel() -> Vec<usize> {
        vec![10, 3, 3, 3, 3, 2, 2]
    }
    pub fn conv_stride() -> Vec<usize> {
        vec![5, 2, 2, 2, 2, 2, 2]
    }
    pub fn num_conv_pos_embeddings() -> usize {
        128
    }
    pub fn num_conv_pos_embedding_groups() -> usize {
        16
    }
    pub fn feat_extract_norm() -> FeatExtractNorm {
        FeatExtractNorm::Group
    }
    pub fn layer_norm_eps() -> f64 {
        1e-5
    }
    pub fn gelu() -> String {
        "gelu".into()
    }
}

impl Default for Wav2Vec2Config {
    fn default() -> Self {
        serde_json::from_str("{}").expect("every field has a default")
    }
}

impl Wav2Vec2Config {
    /// facebook/wav2vec2-base(-960h).
    pub fn base() -> Self {
        Self::default()
    }

    pub fn from_json(text: &str) -> Result<Self, String> {
        let cfg: Self = serde_json::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the invariants the model relies on, so a bad file fails here and not in a kernel.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.conv_dim.len();
        if n == 0 || self.conv_kernel.len() != n || self.conv_stride.len() != n {
            return Err(format!(
                "conv_dim, conv_kernel and conv_stride must have the same non-zero length \
                 (found {}, {}, {})",
                n,
                self.conv_kernel.len(),
                self.conv_stride.len()
            ));
        }
        if self.conv_kernel.contains(&0) || self.conv_stride.contains(&0) {
            return Err("conv kernels and strides must be positive".into());
        }
        if self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(format!(
                "hidden_size {} is not divisible by num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        let g = self.num_conv_pos_embedding_groups;
        if g == 0 || !self.hidden_size.is_multiple_of(g) {
            return Err(format!(
                "hidden_size {} is not divisible by num_conv_pos_embedding_groups {g}",
                self.hidden_size
            ));
        }
        for (key, act) in [
            ("hidden_act", &self.hidden_act),
            ("feat_extract_activation", &self.feat_extract_activation),
        ] {
            if act != "gelu" {
                return Err(format!(
                    "{key} `{act}` is not supported (only exact `gelu`)"
                ));
            }
        }
        Ok(())
    }

    /// Samples between consecutive output frames (320 for every published model: 20 ms).
    pub fn hop_samples(&self) -> usize {
        self.conv_stride.iter().product()
    }

    /// Samples that one output frame sees (400: 25 ms).
    pub fn receptive_field(&self) -> usize {
        self.conv_kernel
            .iter()
            .zip(&self.conv_stride)
            .rev()
            .fold(1, |field, (k, s)| (field - 1) * s + k)
    }

    /// Output frames of the feature encoder for `samples` input samples
    /// (HF `_get_feat_extract_output_lengths`).
    pub fn num_frames(&self, samples: usize) -> usize {
        self.conv_kernel
            .iter()
            .zip(&self.conv_stride)
            .fold(
                samples,
                |len, (k, s)| {
                    if len < *k { 0 } else { (len - k) / s + 1 }
                },
            )
    }

    /// The encoder's native frame rate for 16 kHz input (50 Hz).
    pub fn native_fps(&self) -> f64 {
        crate::WAV2VEC2_RATE as f64 / self.hop_samples() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_frame_arithmetic_matches_hf() {
        let c = Wav2Vec2Config::base();
        assert_eq!(c.receptive_field(), 400);
        assert_eq!(c.hop_samples(), 320);
        assert_eq!(c.native_fps(), 50.0);
        for (n, t) in [(16000, 49), (48000, 149), (160000, 499), (399, 0), (400, 1)] {
            assert_eq!(c.num_frames(n), t, "{n} samples");
        }
    }

    #[test]
    fn bad_configs_are_rejected() {
        let e = Wav2Vec2Config::from_json(r#"{"hidden_size": 30, "num_attention_heads": 4}"#);
        assert!(e.unwrap_err().contains("divisible"));
        let e = Wav2Vec2Config::from_json(r#"{"conv_kernel": [10, 3]}"#);
        assert!(e.unwrap_err().contains("same non-zero length"));
        let e = Wav2Vec2Config::from_json(r#"{"hidden_act": "relu"}"#);
        assert!(e.unwrap_err().contains("relu"));
    }
}
