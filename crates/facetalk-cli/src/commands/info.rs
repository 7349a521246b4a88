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
        let named = model.landmark_names();
        println!(
            "  landmarks          {} (the first {} named: {})",
            i.n_anchors,
            named.len(),
            named.join(", ")
        );
        if i.variant.constant_topology() {
            println!("  meshes             one canonical mesh, vertices moved per frame");
        }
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
    let r = facetalk_pipeline::Report::read(path)?;
    println!("{}: {}", path.display(), r.producer);
    println!(
        "  {} frames at {:?} fps, {:.2} s of audio, {} sample(s)",
        r.frames, r.fps, r.audio_seconds, r.samples
    );
    let i = &r.inputs;
    for (name, input) in [
        ("audio", &i.audio),
        ("identity", &i.identity),
        ("head_model", &i.head_model),
        ("diffusion_model", &i.diffusion_model),
        ("wav2vec2", &i.wav2vec2),
    ] {
        let hash = input.sha256.as_deref().map_or("bundled".into(), |h| {
            format!("sha256 {}", &h[..h.len().min(16)])
        });
        println!("  {name:<16} {} ({hash})", input.path);
    }
    println!("  sampler          {}", serde_json::to_string(&r.sampler)?);
    println!(
        "  mesh             {}^3, {}",
        r.mesh_resolution, r.mesh_format
    );
    let stages: Vec<String> = r
        .seconds
        .iter()
        .map(|(k, v)| format!("{k} {v:.1}"))
        .collect();
    println!("  seconds          {}", stages.join(", "));
    let resumed = if r.resumed {
        " (resumed: earlier codes or frames were kept)"
    } else {
        ""
    };
    println!(
        "  real-time factor {:.2}{resumed}, peak memory {:.0} MB",
        r.real_time_factor, r.peak_memory_mb
    );
    Ok(())
}
