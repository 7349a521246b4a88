//! A backward NPHM written in our safetensors layout ([`crate::loader`] reads it back): what
//! `facetalk train-nphm` exports, so that every `--nphm` flag takes a trained model.

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::Linear;
use facetalk_tensor::{HostTensor, write_safetensors};

use crate::deep_sdf::DeepSdf;
use crate::error::Result;
use crate::model::BackwardNphm;

/// A Burn `Linear` (weight [in, out]) as torch's `{prefix}.weight` [out, in] and `.bias`.
fn torch_linear(out: &mut BTreeMap<String, HostTensor>, prefix: &str, linear: &Linear) {
    let w = HostTensor::from_tensor(linear.weight.val());
    let [d_in, d_out] = [w.shape[0], w.shape[1]];
    let mut transposed = vec![0.0; d_in * d_out];
    for i in 0..d_in {
        for o in 0..d_out {
            transposed[o * d_in + i] = w.data[i * d_out + o];
        }
    }
    out.insert(
        format!("{prefix}.weight"),
        HostTensor::new(vec![d_out, d_in], transposed),
    );
    let bias = linear.bias.as_ref().map_or_else(
        || HostTensor::new(vec![d_out], vec![0.0; d_out]),
        |b| HostTensor::from_tensor(b.val()),
    );
    out.insert(format!("{prefix}.bias"), bias);
}

fn mlp(out: &mut BTreeMap<String, HostTensor>, mlp: &DeepSdf, key: impl Fn(usize) -> String) {
    for (i, layer) in mlp.layers.iter().enumerate() {
        torch_linear(out, &key(i), layer);
    }
}

/// Every tensor of `model` under the key the loader reads it from.
pub fn tensors(model: &BackwardNphm) -> BTreeMap<String, HostTensor> {
    let mut out = BTreeMap::new();
    let n = model.anchor_mlp.n_anchors();
    out.insert(
        "mean_anchors".to_string(),
        HostTensor::new(vec![n, 3], model.anchor_mlp.mean_anchors.clone()),
    );
    for (i, layer) in model.anchor_mlp.layers.iter().enumerate() {
        torch_linear(&mut out, &format!("id.mlp_pos.{}", 2 * i), layer);
    }
    for (t, member) in model.identity_net.types.iter().enumerate() {
        mlp(&mut out, member, |i| {
            format!("id.deepSDFensemble.layers.{t}.layers.{}", 2 * i)
        });
    }
    torch_linear(
        &mut out,
        "ex.compressor.0",
        &model.expression_net.compressor,
    );
    mlp(&mut out, &model.expression_net.mlp, |i| {
        format!("ex.defDeepSDF.lin{i}")
    });
    out
}

/// The `config` metadata the weights cannot tell (K, the blend's divisor, hyper dimensions),
/// plus `extra` entries (what trained the model).
pub fn config_metadata(model: &BackwardNphm, extra: serde_json::Value) -> String {
    let mut config = serde_json::json!({
        "nneigh": model.identity_net.neighbours,
        "blend_std": model.identity_net.blend_std,
        "n_hyper": model.info.n_hyper,
    });
    if let (Some(c), Some(mouth)) = (config.as_object_mut(), model.mouth) {
        c.insert("mouth".into(), serde_json::json!(mouth));
    }
    if let (Some(c), serde_json::Value::Object(e)) = (config.as_object_mut(), extra) {
        c.extend(e);
    }
    config.to_string()
}

/// Writes `model` to `path` atomically, with `extra` in its `config` metadata.
pub fn write(path: &Path, model: &BackwardNphm, extra: serde_json::Value) -> Result<()> {
    let tensors = tensors(model);
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let metadata = BTreeMap::from([("config".to_string(), config_metadata(model, extra))]);
    write_safetensors(path, &named, metadata)?;
    Ok(())
}
