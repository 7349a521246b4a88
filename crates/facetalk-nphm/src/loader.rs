//! Head models from our safetensors layout (original key names with `id.` / `ex.` prefixes,
//! `mean_anchors`, JSON `config` metadata), and full-size models with random weights.
//!
//! The variant is told from the key names, every dimension from the tensor shapes; only K
//! (`nneigh`), `blend_std` and `n_hyper` come from the metadata (defaults 8, 4.0, 2). Keys
//! outside `id.`, `ex.` and `mean_anchors` (inputs, reference outputs, code tables) are ignored.

use burn::prelude::*;
use facetalk_tensor::{HostTensor, Init, ParamSource, TensorFile};
use serde::Deserialize;

use crate::anchors::AnchorMlp;
use crate::config::Architecture;
use crate::deep_sdf::DeepSdf;
use crate::deformation::DeformationNetwork;
use crate::ensemble::{DenseEnsemble, KnnEnsemble};
use crate::error::{NphmError, Result};
use crate::head::{EvalOptions, ModelInfo, MouthGeometry, Variant};
use crate::model::{BackwardNphm, ForwardNphm, NphmModel};

/// `(in, out)` of each linear layer of a DeepSDF MLP with a skip before layer `skip`.
fn layer_shapes(
    d_in: usize,
    hidden: usize,
    layers: usize,
    skip: Option<usize>,
    legacy: bool,
    d_out: usize,
) -> Vec<(usize, usize)> {
    (0..layers)
        .map(|i| {
            let input = match (i, skip) {
                (0, _) => d_in,
                (i, Some(s)) if i == s && !legacy => hidden + d_in,
                _ => hidden,
            };
            let output = match skip {
                _ if i + 1 == layers => d_out,
                Some(s) if legacy && i + 1 == s => hidden - d_in,
                _ => hidden,
            };
            (input, output)
        })
        .collect()
}

/// The `variant` key of the `config` metadata: set for the parametric head only.
#[derive(Debug, Deserialize)]
struct VariantTag {
    variant: Option<String>,
}

/// Metadata `config` keys the weights cannot tell.
#[derive(Debug, Default, Deserialize)]
struct MetadataConfig {
    nneigh: Option<usize>,
    blend_std: Option<f64>,
    n_hyper: Option<usize>,
    /// Written by `train-nphm`: the mouth of the space the model was learned in.
    mouth: Option<MouthGeometry>,
}

fn metadata_config(file: &TensorFile) -> Result<MetadataConfig> {
    match file.metadata.get("config") {
        Some(text) => serde_json::from_str(text).map_err(|e| NphmError::Config {
            path: file.path.clone(),
            message: e.to_string(),
        }),
        None => Ok(MetadataConfig::default()),
    }
}

fn shape<'f>(file: &'f TensorFile, key: &str) -> Result<&'f [usize]> {
    file.tensors
        .get(key)
        .map(|t| t.shape.as_slice())
        .ok_or_else(|| NphmError::NotAModel {
            path: file.path.clone(),
            message: format!("no tensor `{key}`"),
        })
}

fn count_layers(file: &TensorFile, key: impl Fn(usize) -> String) -> usize {
    (0..)
        .take_while(|&i| file.tensors.contains_key(&key(i)))
        .count()
}

/// Reads the architecture from a file's key names and shapes (docs/head-models.md).
pub fn infer_architecture(file: &TensorFile) -> Result<Architecture> {
    let not_a_model = |message: String| NphmError::NotAModel {
        path: file.path.clone(),
        message,
    };
    let variant = if file
        .tensors
        .contains_key("id.ensembled_deep_sdf.lin0.weight")
    {
        Variant::Forward
    } else if file
        .tensors
        .contains_key("id.deepSDFensemble.layers.0.layers.0.weight")
    {
        Variant::Backward
    } else {
        return Err(not_a_model(
            "no identity network (`id.ensembled_deep_sdf.*` or `id.deepSDFensemble.*`)".into(),
        ));
    };
    let meta = metadata_config(file)?;
    let anchors = shape(file, "mean_anchors")?;
    let n_anchors = match anchors {
        [n, 3] => *n,
        other => {
            return Err(not_a_model(format!(
                "`mean_anchors` has shape {other:?}, expected [n_anchors, 3]"
            )));
        }
    };
    let pos0 = shape(file, "id.mlp_pos.0.weight")?;
    let [pos_mlp_dim, lat_glob] = pos0
        .try_into()
        .map_err(|_| not_a_model(format!("`id.mlp_pos.0.weight` has shape {pos0:?}")))?;
    let ex0 = shape(file, "ex.defDeepSDF.lin0.weight")?;
    let [ex_hidden, ex_d_in] = ex0
        .try_into()
        .map_err(|_| not_a_model(format!("`ex.defDeepSDF.lin0.weight` has shape {ex0:?}")))?;
    let ex_layers = count_layers(file, |i| format!("ex.defDeepSDF.lin{i}.weight"));
    let ex_skip = (ex_layers - 1) / 2;
    let ex_legacy_skip = ex_skip > 0
        && shape(file, &format!("ex.defDeepSDF.lin{}.weight", ex_skip - 1))?[0] != ex_hidden;
    let ex_out = shape(file, &format!("ex.defDeepSDF.lin{}.weight", ex_layers - 1))?[0];
    let compressed_dim = shape(file, "ex.compressor.0.weight")?[0];
    let n_hyper_weights = ex_out
        .checked_sub(3)
        .ok_or_else(|| not_a_model(format!("deformation output width {ex_out} < 3")))?;
    let n_hyper = meta.n_hyper.unwrap_or(n_hyper_weights);
    let (slots, id_hidden, member_d_in, id_layers) = match variant {
        Variant::Forward => {
            let s = shape(file, "id.ensembled_deep_sdf.lin0.weight")?;
            let [slots, hidden, d_in] = s.try_into().map_err(|_| {
                not_a_model(format!(
                    "`id.ensembled_deep_sdf.lin0.weight` has shape {s:?}"
                ))
            })?;
            (
                slots,
                hidden,
                d_in,
                count_layers(file, |i| format!("id.ensembled_deep_sdf.lin{i}.weight")),
            )
        }
        Variant::Backward | Variant::Parametric => {
            let s = shape(file, "id.deepSDFensemble.layers.0.layers.0.weight")?;
            let [hidden, d_in] = s
                .try_into()
                .map_err(|_| not_a_model(format!("member layer 0 has shape {s:?}")))?;
            let types = count_layers(file, |t| {
                format!("id.deepSDFensemble.layers.{t}.layers.0.weight")
            });
            let layers = count_layers(file, |i| {
                format!("id.deepSDFensemble.layers.0.layers.{}.weight", 2 * i)
            });
            (types, hidden, d_in, layers)
        }
    };
    let n_symm = (n_anchors + 1)
        .checked_sub(slots)
        .ok_or_else(|| not_a_model(format!("{slots} member MLPs for {n_anchors} anchors")))?;
    let non_local = match variant {
        Variant::Forward => 3 + lat_glob,
        Variant::Backward | Variant::Parametric => lat_glob + 3 + n_hyper,
    };
    let lat_loc = member_d_in
        .checked_sub(non_local)
        .ok_or_else(|| not_a_model(format!("member input width {member_d_in} is too small")))?;
    let expression_dim = ex_d_in
        .checked_sub(3 + compressed_dim)
        .ok_or_else(|| not_a_model(format!("deformation input width {ex_d_in} is too small")))?;
    Ok(Architecture {
        variant,
        n_anchors,
        n_symm,
        lat_glob,
        lat_loc,
        pos_mlp_dim,
        id_hidden,
        id_layers,
        expression_dim,
        compressed_dim,
        ex_hidden,
        ex_layers,
        ex_legacy_skip,
        n_hyper,
        neighbours: meta.nneigh.unwrap_or(8),
        blend_std: meta.blend_std.unwrap_or(4.0),
    })
}

fn deep_sdf(
    params: &mut ParamSource,
    key: impl Fn(usize) -> String,
    shapes: &[(usize, usize)],
    skip: Option<usize>,
) -> DeepSdf {
    DeepSdf {
        layers: shapes
            .iter()
            .enumerate()
            .map(|(i, &(d_in, d_out))| params.linear(&key(i), d_in, d_out))
            .collect(),
        skip,
    }
}

/// The forward model's `EnsembledLinear` layers: `[slot, out, in]` tensors, split per slot.
fn dense_slots(
    params: &mut ParamSource,
    a: &Architecture,
    shapes: &[(usize, usize)],
) -> Vec<DeepSdf> {
    let slots = a.slots();
    let layers: Vec<(HostTensor, HostTensor)> = shapes
        .iter()
        .enumerate()
        .map(|(i, &(d_in, d_out))| {
            let key = format!("id.ensembled_deep_sdf.lin{i}");
            (
                params.host(
                    &format!("{key}.weight"),
                    &[slots, d_out, d_in],
                    Init::FanIn(d_in),
                ),
                params.host(&format!("{key}.bias"), &[slots, d_out], Init::Zeros),
            )
        })
        .collect();
    (0..slots)
        .map(|s| DeepSdf {
            layers: layers
                .iter()
                .zip(shapes)
                .map(|((w, b), &(d_in, d_out))| {
                    facetalk_tensor::params::linear_from_torch(
                        &w.data[s * d_out * d_in..(s + 1) * d_out * d_in],
                        &b.data[s * d_out..(s + 1) * d_out],
                        d_in,
                        d_out,
                        &params.device,
                    )
                })
                .collect(),
            skip: a.member_skip(),
        })
        .collect()
}

/// Builds a head model of architecture `a` from `params`.
fn build(params: &mut ParamSource, a: &Architecture, options: EvalOptions) -> NphmModel {
    let p = a.pos_mlp_dim;
    let n3 = 3 * a.n_anchors;
    let mean = params.host("mean_anchors", &[a.n_anchors, 3], Init::FanIn(100));
    let anchor_mlp = AnchorMlp {
        layers: vec![
            params.linear("id.mlp_pos.0", a.lat_glob, p),
            params.linear("id.mlp_pos.2", p, p),
            params.linear("id.mlp_pos.4", p, n3),
        ],
        mean_anchors: mean.data,
    };
    let member_shapes = layer_shapes(
        a.member_d_in(),
        a.id_hidden,
        a.id_layers,
        a.member_skip(),
        true,
        1,
    );
    let ex_skip = Some((a.ex_layers - 1) / 2);
    let ex_shapes = layer_shapes(
        a.ex_d_in(),
        a.ex_hidden,
        a.ex_layers,
        ex_skip,
        a.ex_legacy_skip,
        3 + a.n_hyper,
    );
    let expression_net = DeformationNetwork {
        compressor: params.linear("ex.compressor.0", a.identity_dim() + n3, a.compressed_dim),
        mlp: deep_sdf(
            params,
            |i| format!("ex.defDeepSDF.lin{i}"),
            &ex_shapes,
            ex_skip,
        ),
    };
    let mut info = ModelInfo {
        variant: a.variant,
        identity_dim: a.identity_dim(),
        expression_dim: a.expression_dim,
        n_anchors: a.n_anchors,
        n_symm: a.n_symm,
        lat_glob: a.lat_glob,
        lat_loc: a.lat_loc,
        id_hidden: a.id_hidden,
        pos_mlp_dim: a.pos_mlp_dim,
        compressed_dim: a.compressed_dim,
        ex_hidden: a.ex_hidden,
        n_hyper: a.n_hyper,
        neighbours: None,
        blend_std: None,
        identity_params: anchor_mlp.num_params(),
        expression_params: expression_net.num_params(),
        identity_macs: 0,
        expression_macs: expression_net.mlp.macs(),
    };
    match a.variant {
        Variant::Forward => {
            let identity_net = DenseEnsemble {
                slots: dense_slots(params, a, &member_shapes),
                n_symm: a.n_symm,
                lat_glob: a.lat_glob,
                lat_loc: a.lat_loc,
            };
            info.identity_params += identity_net.num_params();
            info.identity_macs = (a.n_anchors + 1) * identity_net.slots[0].macs();
            NphmModel::Forward(ForwardNphm {
                anchor_mlp,
                identity_net,
                expression_net,
                info,
                options,
                mouth: None,
            })
        }
        Variant::Backward | Variant::Parametric => {
            let identity_net = KnnEnsemble {
                types: (0..a.slots())
                    .map(|t| {
                        deep_sdf(
                            params,
                            |i| format!("id.deepSDFensemble.layers.{t}.layers.{}", 2 * i),
                            &member_shapes,
                            None,
                        )
                    })
                    .collect(),
                n_symm: a.n_symm,
                lat_glob: a.lat_glob,
                lat_loc: a.lat_loc,
                neighbours: a.neighbours,
                blend_std: a.blend_std,
            };
            info.identity_params += identity_net.num_params();
            info.identity_macs = (a.neighbours + 1) * identity_net.types[0].macs();
            info.neighbours = Some(a.neighbours);
            info.blend_std = Some(a.blend_std);
            NphmModel::Backward(BackwardNphm {
                anchor_mlp,
                identity_net,
                expression_net,
                info,
                options,
                mouth: None,
            })
        }
    }
}

pub fn from_tensor_file(file: &TensorFile, device: &Device) -> Result<NphmModel> {
    if let Some(config) = file.metadata.get("config")
        && serde_json::from_str::<VariantTag>(config)
            .is_ok_and(|t| t.variant.as_deref() == Some("parametric"))
    {
        return Ok(NphmModel::Parametric(crate::parametric::from_file_config(
            file, config, device,
        )?));
    }
    let arch = infer_architecture(file)?;
    let mut params = ParamSource::file(file, "", device);
    let mut model = build(&mut params, &arch, EvalOptions::default());
    params.finish(&["id.", "ex.", "mean_anchors"])?;
    let mouth = metadata_config(file)?.mouth;
    match &mut model {
        NphmModel::Forward(m) => m.mouth = mouth,
        NphmModel::Backward(m) => m.mouth = mouth,
        NphmModel::Parametric(_) => {}
    }
    Ok(model)
}

/// A model of architecture `a` with seeded random weights (benchmarks and size checks).
pub fn random(a: &Architecture, seed: u64, device: &Device) -> NphmModel {
    build(
        &mut ParamSource::random(seed, device),
        a,
        EvalOptions::default(),
    )
}
