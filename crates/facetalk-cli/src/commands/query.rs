//! `facetalk query`: evaluate a head model at given points.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use facetalk_core::{CodeKind, DeviceChoice, HostTensor, read_code, read_npy, write_safetensors};
use facetalk_nphm::{EvalOptions, HeadModel, Variant};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Head model (converted safetensors, see scripts/convert_nphm.py).
    #[arg(long)]
    pub nphm: PathBuf,
    /// Identity code: `.bin` (raw f32), `.npy` or `.safetensors` (tensor `identity`).
    #[arg(long)]
    pub id: PathBuf,
    /// Expression code: `.bin`, `.npy` or `.safetensors` (tensor `expression`).
    #[arg(long)]
    pub expression: PathBuf,
    /// Query points, `.npy` [P, 3]: posed points (backward models) or canonical points (forward).
    #[arg(long)]
    pub points: PathBuf,
    /// Evaluate every ensemble member at every point (the original's cost) instead of skipping
    /// members with negligible blend weight.
    #[arg(long)]
    pub exact: bool,
    /// Forward models: reproduce the original eval-mode bug (last point of each chunk forced
    /// outside), for comparisons with the original code.
    #[arg(long)]
    pub eval_quirk: bool,
    /// Points per network call.
    #[arg(long, default_value_t = EvalOptions::default().chunk_points)]
    pub chunk_points: usize,
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
    /// Output: `anchors`, `offsets`, `sdf` and (backward) `hyper`.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let device = args.device.device();
    let mut model = facetalk_nphm::load(&args.nphm, &device)
        .with_context(|| format!("loading head model {}", args.nphm.display()))?;
    let mut options = model.options();
    options.chunk_points = args.chunk_points.max(1);
    options.forward_eval_quirk = args.eval_quirk;
    if args.exact {
        options.member_weight_threshold = 0.0;
    }
    model.set_options(options);
    let info = model.info().clone();
    let code = |path: &PathBuf, kind, len| -> Result<Tensor<1>> {
        let v = read_code(path, kind, len)?;
        Ok(Tensor::from_data(TensorData::new(v, [len]), &device))
    };
    let id_code = code(&args.id, CodeKind::Identity, info.identity_dim)?;
    let ex_code = code(&args.expression, CodeKind::Expression, info.expression_dim)?;
    let points = read_npy(&args.points)?;
    let [p, 3] = points.shape[..] else {
        bail!(
            "{}: points must have shape [P, 3], found {:?}",
            args.points.display(),
            points.shape
        );
    };
    if p == 0 {
        bail!("{}: no points", args.points.display());
    }
    let points = points.to_tensor::<2>(&device).expect("rank 2");

    let identity = model.identity(id_code)?;
    let expression = model.expression(&identity, ex_code)?;
    let deformation = model.deform(points.clone(), &expression)?;
    let sdf = match info.variant {
        Variant::Backward => model.posed_sdf(points, &identity, &expression)?,
        Variant::Forward => model.canonical_sdf(points, &identity)?,
    };
    let anchors = HostTensor::from_tensor(identity.anchors);
    let offsets = HostTensor::from_tensor(deformation.offsets);
    let sdf = HostTensor::from_tensor(sdf);
    let hyper = deformation.hyper.map(HostTensor::from_tensor);
    let mut tensors = vec![("anchors", &anchors), ("offsets", &offsets), ("sdf", &sdf)];
    if let Some(h) = &hyper {
        tensors.push(("hyper", h));
    }
    let sdf_meaning = match info.variant {
        Variant::Backward => "posed SDF at the points",
        Variant::Forward => "canonical SDF at the points",
    };
    let metadata = BTreeMap::from([
        ("variant".into(), info.variant.name().into()),
        ("sdf".into(), sdf_meaning.into()),
        ("model".into(), args.nphm.display().to_string()),
        ("points".into(), args.points.display().to_string()),
        (
            "producer".into(),
            format!("facetalk {} query", env!("CARGO_PKG_VERSION")),
        ),
    ]);
    write_safetensors(&args.output, &tensors, metadata)?;
    tracing::info!(points = p, output = %args.output.display(), "wrote query results");
    Ok(())
}
