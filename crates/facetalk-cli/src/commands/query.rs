//! `facetalk query`: evaluate a head model at given points.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Result, bail};
use facetalk_nphm::{EvalOptions, HeadModel, Variant};
use facetalk_tensor::{HostTensor, read_npy, write_safetensors};

use facetalk_pipeline::{CodeKind, Head};

use crate::args::{DeviceArgs, HeadArgs};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub head: HeadArgs,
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
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Output: `anchors`, `offsets`, `sdf` and (backward) `hyper`.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let device = args.device.device()?;
    let head = Head::load(&args.head.nphm, &device)?;
    let id_code = head.code(&args.head.id, CodeKind::Identity, &device)?;
    let ex_code = head.code(&args.expression, CodeKind::Expression, &device)?;
    let mut model = head.model;
    let mut options = model.options();
    options.chunk_points = args.chunk_points.max(1);
    options.forward_eval_quirk = args.eval_quirk;
    if args.exact {
        options.member_weight_threshold = 0.0;
    }
    model.set_options(options);
    let info = model.info().clone();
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
        Variant::Backward | Variant::Parametric => {
            model.posed_sdf(points, &identity, &expression)?
        }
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
        Variant::Backward | Variant::Parametric => "posed SDF at the points",
        Variant::Forward => "canonical SDF at the points",
    };
    let metadata = BTreeMap::from([
        ("variant".into(), info.variant.name().into()),
        ("sdf".into(), sdf_meaning.into()),
        ("model".into(), args.head.nphm.display().to_string()),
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
