//! `facetalk info`: what a model file holds.

use std::path::PathBuf;

use anyhow::Result;
use burn::prelude::Device;
use facetalk_nphm::parametric::{EXPRESSION_PARAMETERS, IDENTITY_PARAMETERS};
use facetalk_nphm::{HeadModel, Variant};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A converted head model (`.safetensors`).
    pub model: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let model = super::load_head_model(&args.model, &Device::flex())?;
    let i = model.info();
    if i.variant == Variant::Parametric {
        println!(
            "{}: parametric head model (analytic SDF)",
            args.model.display()
        );
        println!(
            "  identity code      {} = {}",
            i.identity_dim,
            IDENTITY_PARAMETERS.join(", ")
        );
        println!(
            "  expression code    {} = {}",
            i.expression_dim,
            EXPRESSION_PARAMETERS.join(", ")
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
