//! Original NPHM / DPHM / MonoNPHM checkpoints (`torch.save` zip-pickles, docs/head-models.md)
//! turned into the head-model layout the loader reads: the state dicts' own key names prefixed
//! `id.` / `ex.`, `mean_anchors`, and metadata `variant` plus a JSON `config` with what the
//! weights cannot tell (`nneigh`, `blend_std`, `n_hyper`), without Python.
//!
//! Checkpoint layouts (docs/head-models.md): backward models (DPHM `models/training.py`) hold
//! `id_decoder` and `ex_decoder` in one file with `latent_codes`; the forward NPHM keeps its
//! identity and expression spaces in two files, each with `decoder_state_dict` and
//! `latent_codes_state_dict`. Mean anchors are in no checkpoint: they come from the original
//! repositories' `assets/anchors_39.npy`.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use facetalk_tensor::torch::read_state_dict;
use facetalk_tensor::{HostTensor, TensorFile, read_npy};
use yaml_rust2::{Yaml, YamlLoader};

use crate::{NphmError, Result};

/// What `configs.yaml` sets and the weights cannot tell.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Settings {
    pub nneigh: Option<usize>,
    pub blend_std: Option<f64>,
    pub n_hyper: Option<usize>,
}

/// A converted model and the latent code tables of its training set, where the checkpoint has
/// them (rows are training subjects / expressions).
#[derive(Debug)]
pub struct Converted {
    pub file: TensorFile,
    pub identity_codes: Option<HostTensor>,
    pub expression_codes: Option<HostTensor>,
}

fn not_a_model(path: &Path, message: impl Into<String>) -> NphmError {
    NphmError::NotAModel {
        path: path.into(),
        message: message.into(),
    }
}

/// Reads `nneigh`, `blend_std` and `n_hyper` wherever they sit in the YAML tree (DPHM puts
/// them under `decoder:`; older configs spell K `num_neighbors`).
pub fn read_settings(path: &Path) -> Result<Settings> {
    let text =
        std::fs::read_to_string(path).map_err(|e| facetalk_tensor::TensorError::io(path, e))?;
    let docs = YamlLoader::load_from_str(&text).map_err(|e| NphmError::Config {
        path: path.into(),
        message: e.to_string(),
    })?;
    let find = |names: &[&str]| docs.iter().find_map(|d| find_key(d, names));
    let count = |names: &[&str]| -> Result<Option<usize>> {
        match find(names) {
            None => Ok(None),
            Some(Yaml::Integer(i)) if *i >= 0 => Ok(Some(*i as usize)),
            Some(other) => Err(NphmError::Config {
                path: path.into(),
                message: format!("`{}` must be a count, found {other:?}", names[0]),
            }),
        }
    };
    let blend_std =
        match find(&["blend_std"]) {
            None => None,
            Some(y) => Some(y.as_f64().or(y.as_i64().map(|i| i as f64)).ok_or_else(|| {
                NphmError::Config {
                    path: path.into(),
                    message: format!("`blend_std` must be a number, found {y:?}"),
                }
            })?),
        };
    Ok(Settings {
        nneigh: count(&["nneigh", "num_neighbors", "n_neighbors"])?,
        blend_std,
        n_hyper: count(&["n_hyper"])?,
    })
}

/// The first scalar under any of `names`, depth first.
fn find_key<'y>(tree: &'y Yaml, names: &[&str]) -> Option<&'y Yaml> {
    let Yaml::Hash(map) = tree else { return None };
    for name in names {
        if let Some(v) = map.get(&Yaml::String((*name).into()))
            && !matches!(v, Yaml::Hash(_))
        {
            return Some(v);
        }
    }
    map.values().find_map(|v| find_key(v, names))
}

fn read_anchors(path: &Path) -> Result<HostTensor> {
    let anchors = read_npy(path)?;
    match anchors.shape.as_slice() {
        [_, 3] => Ok(anchors),
        other => Err(not_a_model(
            path,
            format!("mean anchors must be [n, 3], found {other:?}"),
        )),
    }
}

/// A backward model (DPHM, MonoNPHM geometry) from its checkpoint, `configs.yaml` and anchors.
pub fn backward(checkpoint: &Path, config: Option<&Path>, anchors: &Path) -> Result<Converted> {
    let mut settings = match config {
        Some(c) => read_settings(c)?,
        None => Settings::default(),
    };
    // DPHM's `construct_n3dmm` forces 2 hyper coordinates when the config has none.
    settings.n_hyper = settings.n_hyper.or(Some(2));
    let ids = read_state_dict(checkpoint, Some("id_decoder"))?
        .into_iter()
        // Geometry only: MonoNPHM's colour branch is not part of the SDF.
        .filter(|(k, _)| !k.starts_with("aggr_app.") && !k.starts_with("communcation_bottleneck"))
        .collect();
    let exs = read_state_dict(checkpoint, Some("ex_decoder"))?;
    let mut codes = read_state_dict(checkpoint, Some("latent_codes")).unwrap_or_default();
    let file = assemble(checkpoint, "backward", ids, exs, anchors, settings)?;
    Ok(Converted {
        file,
        identity_codes: codes.remove("codebook.geo.embedding.weight"),
        expression_codes: codes.remove("codebook.exp.embedding.weight"),
    })
}

/// The released forward NPHM from its identity and expression checkpoints and anchors.
pub fn forward(identity: &Path, expression: &Path, anchors: &Path) -> Result<Converted> {
    let ids = read_state_dict(identity, Some("decoder_state_dict"))?;
    let exs = read_state_dict(expression, Some("decoder_state_dict"))?;
    let table = |path: &Path| {
        read_state_dict(path, Some("latent_codes_state_dict"))
            .ok()
            .and_then(|mut t| t.remove("weight"))
    };
    let settings = Settings {
        n_hyper: Some(0),
        ..Settings::default()
    };
    let file = assemble(identity, "forward", ids, exs, anchors, settings)?;
    Ok(Converted {
        file,
        identity_codes: table(identity),
        expression_codes: table(expression),
    })
}

fn assemble(
    path: &Path,
    variant: &str,
    ids: BTreeMap<String, HostTensor>,
    exs: BTreeMap<String, HostTensor>,
    anchors: &Path,
    settings: Settings,
) -> Result<TensorFile> {
    let anchors = read_anchors(anchors)?;
    let mut config = serde_json::Map::new();
    config.insert("variant".into(), variant.into());
    if let Some(k) = settings.nneigh {
        config.insert("nneigh".into(), k.into());
    }
    if let Some(s) = settings.blend_std {
        config.insert("blend_std".into(), s.into());
    }
    if let Some(h) = settings.n_hyper {
        config.insert("n_hyper".into(), h.into());
    }
    let mut tensors = HashMap::new();
    tensors.insert("mean_anchors".to_string(), anchors);
    tensors.extend(ids.into_iter().map(|(k, v)| (format!("id.{k}"), v)));
    tensors.extend(exs.into_iter().map(|(k, v)| (format!("ex.{k}"), v)));
    let metadata = HashMap::from([
        ("variant".to_string(), variant.to_string()),
        (
            "config".to_string(),
            serde_json::Value::Object(config).to_string(),
        ),
    ]);
    let file = TensorFile {
        path: path.into(),
        tensors,
        metadata,
    };
    // Fail here, naming the checkpoint, rather than later in the loader.
    crate::loader::infer_architecture(&file)?;
    Ok(file)
}

/// `configs.yaml` and `anchors_*.npy` beside a checkpoint: in its folder or the folder above
/// (DPHM's `nphm_backward/{configs.yaml, checkpoints/checkpoint_epoch_6000.tar}`).
pub fn find_beside(checkpoint: &Path) -> (Option<PathBuf>, Option<PathBuf>) {
    let dirs: Vec<&Path> = checkpoint
        .parent()
        .into_iter()
        .flat_map(|d| [Some(d), d.parent()])
        .flatten()
        .collect();
    let config = dirs
        .iter()
        .map(|d| d.join("configs.yaml"))
        .find(|p| p.is_file());
    let anchors = dirs.iter().find_map(|d| {
        let mut found: Vec<PathBuf> = std::fs::read_dir(d)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("anchors_") && n.ends_with(".npy"))
            })
            .collect();
        found.sort();
        found.into_iter().next()
    });
    (config, anchors)
}

/// A backward checkpoint given where a head model is expected (`--nphm`, `facetalk info`),
/// with its config and anchors found beside it.
pub fn open_checkpoint(checkpoint: &Path) -> Result<TensorFile> {
    let (config, anchors) = find_beside(checkpoint);
    let anchors = anchors.ok_or_else(|| {
        not_a_model(
            checkpoint,
            "a torch checkpoint needs the mean anchors the original code ships (assets/anchors_39.npy): \
             put an anchors_*.npy beside the checkpoint or in the folder above, or convert it once with \
             `facetalk convert-nphm`",
        )
    })?;
    if !facetalk_tensor::torch::top_level_entries(checkpoint)?
        .iter()
        .any(|(k, _)| k == "id_decoder")
    {
        return Err(not_a_model(
            checkpoint,
            "no `id_decoder`: a forward NPHM keeps identity and expression in two checkpoints; \
             combine them with `facetalk convert-nphm forward`",
        ));
    }
    Ok(backward(checkpoint, config.as_deref(), &anchors)?.file)
}
