//! Where a model's parameters come from while it is built: a checkpoint file, or seeded random
//! values (benchmarks, demo assets, parameter-count tests).
//!
//! A model builder asks for every parameter by its checkpoint key, in the checkpoint's (torch)
//! layout, with the shape its config implies. From a file, every missing or mis-shaped key is
//! recorded, so one error can list them all; a random source records what it generated, so the
//! model can be written in the checkpoint layout.

use std::collections::{BTreeMap, BTreeSet};

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;

use crate::{HostTensor, SeededRng, TensorError, TensorFile};

/// How a random parameter is initialised (ignored when reading a file).
#[derive(Debug, Clone, Copy)]
pub enum Init {
    Ones,
    Zeros,
    /// N(0, 1/fan_in): keeps activations of order one through a deep stack.
    FanIn(usize),
}

enum Source<'a> {
    File {
        file: &'a TensorFile,
        prefix: String,
        used: BTreeSet<String>,
        problems: Vec<String>,
    },
    Random {
        rng: SeededRng,
        record: BTreeMap<String, HostTensor>,
    },
}

pub struct ParamSource<'a> {
    source: Source<'a>,
    pub device: Device,
}

impl<'a> ParamSource<'a> {
    /// Reads keys `prefix + key` from `file`.
    pub fn file(file: &'a TensorFile, prefix: impl Into<String>, device: &Device) -> Self {
        Self {
            source: Source::File {
                file,
                prefix: prefix.into(),
                used: BTreeSet::new(),
                problems: Vec::new(),
            },
            device: device.clone(),
        }
    }

    pub fn random(seed: u64, device: &Device) -> Self {
        Self {
            source: Source::Random {
                rng: SeededRng::new(seed),
                record: BTreeMap::new(),
            },
            device: device.clone(),
        }
    }

    /// Whether the file holds `key` (to choose between spellings of a key); `None` for a
    /// random source.
    pub fn file_has(&self, key: &str) -> Option<bool> {
        match &self.source {
            Source::File { file, prefix, .. } => {
                Some(file.tensors.contains_key(&format!("{prefix}{key}")))
            }
            Source::Random { .. } => None,
        }
    }

    /// Counts a key as consumed without reading it (an alternative spelling already read).
    pub fn mark_used(&mut self, key: &str) {
        if let Source::File { prefix, used, .. } = &mut self.source {
            used.insert(format!("{prefix}{key}"));
        }
    }

    /// The parameter `key` with exactly `shape`. On a problem it is recorded and zeros are
    /// returned, so building goes on and every problem is reported at once.
    pub fn host(&mut self, key: &str, shape: &[usize], init: Init) -> HostTensor {
        let numel = shape.iter().product();
        match &mut self.source {
            Source::File {
                file,
                prefix,
                used,
                problems,
            } => {
                let full = format!("{prefix}{key}");
                match file.tensors.get(&full) {
                    Some(t) if t.shape == shape => {
                        used.insert(full);
                        return t.clone();
                    }
                    Some(t) => {
                        used.insert(full.clone());
                        problems.push(format!(
                            "  {full}: expected shape {shape:?}, found {:?}",
                            t.shape
                        ));
                    }
                    None => problems.push(format!("  {full}: missing (expected shape {shape:?})")),
                }
                HostTensor::new(shape.to_vec(), vec![0.0; numel])
            }
            Source::Random { rng, record } => {
                let data = match init {
                    Init::Ones => vec![1.0; numel],
                    Init::Zeros => vec![0.0; numel],
                    Init::FanIn(fan_in) => {
                        rng.normal_vec(numel, 1.0 / (fan_in.max(1) as f64).sqrt())
                    }
                };
                let t = HostTensor::new(shape.to_vec(), data);
                record.insert(key.to_string(), t.clone());
                t
            }
        }
    }

    /// Records a generated tensor that the model does not read directly (random source only),
    /// e.g. one half of a reparametrised weight.
    pub fn record(&mut self, key: &str, t: HostTensor) {
        if let Source::Random { record, .. } = &mut self.source {
            record.insert(key.to_string(), t);
        }
    }

    pub fn tensor<const D: usize>(
        &mut self,
        key: &str,
        shape: [usize; D],
        init: Init,
    ) -> Tensor<D> {
        let t = self.host(key, &shape, init);
        Tensor::from_data(TensorData::new(t.data, shape), &self.device)
    }

    /// A torch `nn.Linear` (`{prefix}.weight` [out, in], `{prefix}.bias` [out]) as Burn's
    /// `Linear` (weight [in, out]).
    pub fn linear(&mut self, prefix: &str, d_in: usize, d_out: usize) -> Linear {
        let w = self.host(
            &format!("{prefix}.weight"),
            &[d_out, d_in],
            Init::FanIn(d_in),
        );
        let bias = self.host(&format!("{prefix}.bias"), &[d_out], Init::Zeros);
        linear_from_torch(&w.data, &bias.data, d_in, d_out, &self.device)
    }

    /// Every problem of a file's weights in one error: the keys missing or mis-shaped so far,
    /// and the keys under `prefixes` that were never read. `Ok` for a random source.
    pub fn finish(self, prefixes: &[&str]) -> Result<(), TensorError> {
        let Source::File {
            file,
            prefix,
            used,
            mut problems,
        } = self.source
        else {
            return Ok(());
        };
        let mut unexpected: Vec<&String> = file
            .tensors
            .keys()
            .filter(|k| {
                k.strip_prefix(prefix.as_str())
                    .is_some_and(|rest| prefixes.iter().any(|p| rest.starts_with(p)))
                    && !used.contains(*k)
            })
            .collect();
        unexpected.sort();
        problems.extend(unexpected.into_iter().map(|k| {
            format!(
                "  {k}: unexpected (shape {:?}); do the config and the weights match?",
                file.tensors[k].shape
            )
        }));
        if problems.is_empty() {
            Ok(())
        } else {
            Err(TensorError::Weights {
                path: file.path.clone(),
                problems,
            })
        }
    }

    /// Everything a random source generated, by checkpoint key.
    pub fn into_record(self) -> BTreeMap<String, HostTensor> {
        match self.source {
            Source::Random { record, .. } => record,
            Source::File { .. } => BTreeMap::new(),
        }
    }
}

/// Burn `Linear` from torch-layout weight `[out, in]` (row-major) and bias `[out]`.
pub fn linear_from_torch(
    weight: &[f32],
    bias: &[f32],
    d_in: usize,
    d_out: usize,
    device: &Device,
) -> Linear {
    let mut transposed = vec![0.0; d_in * d_out];
    for o in 0..d_out {
        for i in 0..d_in {
            transposed[i * d_out + o] = weight[o * d_in + i];
        }
    }
    Linear {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(transposed, [d_in, d_out]),
            device,
        )),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(bias.to_vec(), [d_out]),
            device,
        ))),
    }
}
