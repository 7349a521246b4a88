//! Checkpoints: one safetensors file with the weights (`model.*`), their EMA (`ema.*`), Adam's
//! moments (`adam.m.*`, `adam.v.*`), the code normalisation (`normalization.mean` / `.std`) and,
//! in the metadata, the full config and the training step. Sampling reads the EMA weights.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use facetalk_tensor::{HostTensor, TensorError, TensorFile, write_safetensors};

use crate::config::DiffusionConfig;
use crate::data::AudioEncoderId;
use crate::{DiffusionError, Result};

/// Metadata keys of the audio encoder a model was trained on.
const AUDIO_ENCODER: &str = "audio_encoder";
const AUDIO_ENCODER_SHA256: &str = "audio_encoder_sha256";

pub const FORMAT: &str = "facetalk-diffusion";
pub const FORMAT_VERSION: &str = "1";

/// Per-dimension statistics of the training codes: the model works on (codes - mean) / std.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalization {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normalization {
    /// Mean and standard deviation over every frame of `sequences` ([N, d] each); a dimension
    /// that never moves gets std 1 (it would otherwise divide by zero).
    pub fn fit<'a>(sequences: impl Iterator<Item = &'a HostTensor>) -> Self {
        let mut sum: Vec<f64> = Vec::new();
        let mut sq: Vec<f64> = Vec::new();
        let mut count = 0usize;
        for s in sequences {
            let d = s.shape[1];
            if sum.is_empty() {
                sum = vec![0.0; d];
                sq = vec![0.0; d];
            }
            for row in s.data.chunks_exact(d) {
                for (j, &v) in row.iter().enumerate() {
                    sum[j] += v as f64;
                    sq[j] += (v as f64) * (v as f64);
                }
            }
            count += s.shape[0];
        }
        let n = count.max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| {
                let var = (q / n - m * m).max(0.0);
                if var > 1e-12 { var.sqrt() as f32 } else { 1.0 }
            })
            .collect();
        Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }

    pub fn normalize(&self, codes: &mut [f32]) {
        let d = self.mean.len();
        for (i, v) in codes.iter_mut().enumerate() {
            *v = (*v - self.mean[i % d]) / self.std[i % d];
        }
    }

    pub fn denormalize(&self, codes: &mut [f32]) {
        let d = self.mean.len();
        for (i, v) in codes.iter_mut().enumerate() {
            *v = *v * self.std[i % d] + self.mean[i % d];
        }
    }
}

/// Everything a training run needs to continue exactly, and a sampler needs to run.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub config: DiffusionConfig,
    /// Optimiser steps taken.
    pub step: usize,
    pub weights: BTreeMap<String, HostTensor>,
    pub ema: BTreeMap<String, HostTensor>,
    pub adam_m: BTreeMap<String, HostTensor>,
    pub adam_v: BTreeMap<String, HostTensor>,
    pub normalization: Normalization,
    pub head_model: Option<String>,
    pub audio_encoder: Option<AudioEncoderId>,
    pub fps: f64,
    /// The file it was read from, named in errors; `None` for a run's state in memory.
    pub source: Option<PathBuf>,
}

const GROUPS: [&str; 4] = ["model.", "ema.", "adam.m.", "adam.v."];

impl Checkpoint {
    /// A weights error naming the file the checkpoint came from.
    pub fn weights_error(&self, problems: Vec<String>) -> DiffusionError {
        TensorError::Weights {
            path: self
                .source
                .clone()
                .unwrap_or_else(|| "the training run's state in memory".into()),
            problems,
        }
        .into()
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let mut named: Vec<(String, &HostTensor)> = Vec::new();
        for (prefix, group) in
            GROUPS
                .iter()
                .zip([&self.weights, &self.ema, &self.adam_m, &self.adam_v])
        {
            named.extend(group.iter().map(|(k, v)| (format!("{prefix}{k}"), v)));
        }
        let d = self.normalization.mean.len();
        let mean = HostTensor::new(vec![d], self.normalization.mean.clone());
        let std = HostTensor::new(vec![d], self.normalization.std.clone());
        named.push(("normalization.mean".into(), &mean));
        named.push(("normalization.std".into(), &std));
        let refs: Vec<(&str, &HostTensor)> = named.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        let mut metadata = BTreeMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("format_version".into(), FORMAT_VERSION.into()),
            (
                "config".into(),
                serde_json::to_string(&self.config).expect("config serialises"),
            ),
            ("step".into(), self.step.to_string()),
            ("fps".into(), self.fps.to_string()),
        ]);
        if let Some(m) = &self.head_model {
            metadata.insert("head_model".into(), m.clone());
        }
        if let Some(e) = &self.audio_encoder {
            metadata.insert(AUDIO_ENCODER.into(), e.name.clone());
            if let Some(sha) = &e.sha256 {
                metadata.insert(AUDIO_ENCODER_SHA256.into(), sha.clone());
            }
        }
        write_safetensors(path, &refs, metadata)?;
        Ok(())
    }

    /// What sampling needs: the EMA weights, normalisation and config (no optimiser state;
    /// not resumable).
    pub fn for_sampling(&self) -> Self {
        Self {
            weights: BTreeMap::new(),
            adam_m: BTreeMap::new(),
            adam_v: BTreeMap::new(),
            ..self.clone()
        }
    }

    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_file(&TensorFile::open(path)?)
    }

    /// Parses a checkpoint already read (from disk or embedded bytes).
    pub fn from_file(file: &TensorFile) -> Result<Self> {
        let path = file.path.as_path();
        let bad = |message: String| DiffusionError::Checkpoint {
            path: path.into(),
            message,
        };
        if file.metadata.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(bad(format!(
                "metadata `format` is {:?}, expected \"{FORMAT}\" (written by `facetalk train`)",
                file.metadata.get("format")
            )));
        }
        let config: DiffusionConfig = serde_json::from_str(
            file.metadata
                .get("config")
                .ok_or_else(|| bad("no `config` in the metadata".into()))?,
        )
        .map_err(|e| bad(format!("metadata `config`: {e}")))?;
        let step = file
            .metadata
            .get("step")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("no readable `step` in the metadata".into()))?;
        let fps = file
            .metadata
            .get("fps")
            .and_then(|s| s.parse().ok())
            .unwrap_or(24.0);
        let mut groups: [BTreeMap<String, HostTensor>; 4] = Default::default();
        let mut norm: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
        for (key, t) in &file.tensors {
            if let Some(which) = key.strip_prefix("normalization.") {
                norm.insert(if which == "mean" { "mean" } else { "std" }, t.data.clone());
                continue;
            }
            let Some((g, rest)) = GROUPS
                .iter()
                .enumerate()
                .find_map(|(g, p)| key.strip_prefix(p).map(|rest| (g, rest)))
            else {
                return Err(bad(format!("unexpected tensor `{key}`")));
            };
            groups[g].insert(rest.to_string(), t.clone());
        }
        let d = config.model.expression_dim;
        let (Some(mean), Some(std)) = (norm.remove("mean"), norm.remove("std")) else {
            return Err(bad("no `normalization.mean` / `normalization.std`".into()));
        };
        if mean.len() != d || std.len() != d {
            return Err(bad(format!(
                "normalization has {} / {} values, the model's expression_dim is {d}",
                mean.len(),
                std.len()
            )));
        }
        let [weights, ema, adam_m, adam_v] = groups;
        Ok(Self {
            config,
            step,
            weights,
            ema,
            adam_m,
            adam_v,
            normalization: Normalization { mean, std },
            head_model: file.metadata.get("head_model").cloned(),
            audio_encoder: file.metadata.get(AUDIO_ENCODER).map(|name| AudioEncoderId {
                name: name.clone(),
                sha256: file.metadata.get(AUDIO_ENCODER_SHA256).cloned(),
            }),
            fps,
            source: Some(file.path.clone()),
        })
    }
}
