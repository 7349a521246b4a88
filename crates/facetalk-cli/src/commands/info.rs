//! `facetalk info`: what a model file holds.

use std::path::PathBuf;

use anyhow::Result;
use burn::prelude::Device;
use facetalk_nphm::HeadModel;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A head model (`.safetensors`, or an original backward checkpoint with its anchors beside
    /// it), any PyTorch checkpoint (lists its entries), or an `animate` run's `report.json`.
    pub model: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if args.model.extension().is_some_and(|e| e == "json") {
        return print_report(&args.model);
    }
    let model = if facetalk_tensor::torch::is_torch_file(&args.model) {
        println!("{}: PyTorch checkpoint", args.model.display());
        for (key, what) in facetalk_tensor::torch::top_level_entries(&args.model)? {
            println!("  {key:<30} {what}");
        }
        match facetalk_nphm::load(&args.model, &Device::flex()) {
            Ok(model) => model,
            // A forward NPHM half, or a checkpoint without its anchors: the listing is the answer.
            Err(e) => {
                println!("  not readable as a head model here: {e}");
                return Ok(());
            }
        }
    } else {
        facetalk_pipeline::Head::load(&args.model, &Device::flex())?.model
    };
    let i = model.info();
    if let (Some(identity), Some(expression)) = (model.identity_names(), model.expression_names()) {
        println!(
            "{}: {} head model (named parameters)",
            args.model.display(),
            i.variant.name()
        );
        println!(
            "  identity code      {} = {}",
            i.identity_dim,
            identity.join(", ")
        );
        println!(
            "  expression code    {} = {}",
            i.expression_dim,
            expression.join(", ")
        );
        println!(
            "  landmarks          {} (lip midpoints, mouth corners, face and head points)",
            i.n_anchors
        );
        println!("  meshes             one canonical mesh, vertices moved per frame");
        return Ok(());
    }
    println!(
        "{}: NPHM {} head model",
        args.model.display(),
        i.variant.name()
    );
    println!(
        "  identity code      {} = {} global + {} x {} local",
        i.identity_dim,
        i.lat_glob,
        i.n_anchors + 1,
        i.lat_loc
    );
    println!("  expression code    {}", i.expression_dim);
    println!(
        "  anchors            {} ({} symmetric pairs), anchor MLP width {}",
        i.n_anchors, i.n_symm, i.pos_mlp_dim
    );
    println!(
        "  identity network   member width {}, {} parameters",
        i.id_hidden, i.identity_params
    );
    println!(
        "  expression network width {}, compressed identity {}, {} hyper coordinates, {} parameters",
        i.ex_hidden, i.compressed_dim, i.n_hyper, i.expression_params
    );
    if let (Some(k), Some(s)) = (i.neighbours, i.blend_std) {
        println!("  blending           {k} nearest anchors + extra member, sigma = d_8 / {s}");
    }
    println!(
        "  cost per query     identity {:.2} MFLOP, deformation {:.2} MFLOP",
        2.0 * i.identity_macs as f64 / 1e6,
        2.0 * i.expression_macs as f64 / 1e6
    );
    Ok(())
}

/// An `animate` run report, in a few lines.
fn print_report(path: &std::path::Path) -> Result<()> {
    use anyhow::Context;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let r: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let field = |k: &str| {
        r.get(k)
            .with_context(|| format!("{}: not an animate report (no `{k}`)", path.display()))
    };
    println!(
        "{}: {}",
        path.display(),
        field("producer")?.as_str().unwrap_or("?")
    );
    println!(
        "  {} frames at {} fps, {:.2} s of audio, {} sample(s)",
        field("frames")?,
        field("fps")?,
        field("audio_seconds")?.as_f64().unwrap_or(0.0),
        field("samples")?
    );
    if let Some(inputs) = field("inputs")?.as_object() {
        for (name, input) in inputs {
            let hash = input["sha256"].as_str().map_or("bundled".into(), |h| {
                format!("sha256 {}", &h[..h.len().min(16)])
            });
            println!(
                "  {name:<16} {} ({hash})",
                input["path"].as_str().unwrap_or("?")
            );
        }
    }
    println!("  sampler          {}", field("sampler")?);
    println!(
        "  mesh             {}^3, {}",
        field("mesh_resolution")?,
        field("mesh_format")?.as_str().unwrap_or("?")
    );
    if let Some(stages) = field("seconds")?.as_object() {
        let parts: Vec<String> = stages
            .iter()
            .map(|(k, v)| format!("{k} {:.1}", v.as_f64().unwrap_or(0.0)))
            .collect();
        println!("  seconds          {}", parts.join(", "));
    }
    println!(
        "  real-time factor {:.2}{}, peak memory {:.0} MB",
        field("real_time_factor")?.as_f64().unwrap_or(0.0),
        if field("resumed")?.as_bool().unwrap_or(false) {
            " (resumed: earlier codes or frames were kept)"
        } else {
            ""
        },
        field("peak_memory_mb")?.as_f64().unwrap_or(0.0)
    );
    Ok(())
}
