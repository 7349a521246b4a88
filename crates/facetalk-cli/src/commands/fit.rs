//! `facetalk fit`: expression codes for point-cloud sequences (the training data).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use facetalk_core::{HostTensor, load_toml, write_safetensors};
use facetalk_fitting::{FitConfig, Frame, Landmarks, Similarity, fit_sequence, read_sequence};
use facetalk_nphm::{HeadModel, NphmModel};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use facetalk_pipeline::fingerprint::{self, Claim, Fingerprint};
use facetalk_pipeline::{CodeKind, Head};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A sequence folder (per-frame .ply / .npy, and landmarks.safetensors where landmarks were
    /// detected), or a dataset folder of such folders.
    pub sequences: PathBuf,
    /// Head model (a backward model: it defines the posed SDF).
    #[arg(long)]
    pub nphm: PathBuf,
    /// Identity code of the recorded person.
    #[arg(long)]
    pub id: PathBuf,
    /// Output: `CODES.safetensors` for one sequence, a folder for a dataset.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Fitting settings (TOML, see configs/fitting.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Similarity into NPHM units (TOML / JSON: scale, rotation, translation).
    #[arg(long)]
    pub transform: Option<PathBuf>,
    /// Fit only sequences i, i + n, i + 2n, ... of a dataset (0-based), e.g. `--shard 3/8`.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Frame rate recorded in the output.
    #[arg(long, default_value_t = 24.0)]
    pub fps: f64,
    /// Refit sequences whose output was fitted from other frames, models or settings.
    #[arg(long)]
    pub overwrite: bool,
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("expected i/n")?;
    let (i, n): (usize, usize) = (
        i.parse().map_err(|_| "bad i")?,
        n.parse().map_err(|_| "bad n")?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: need 0 <= i < n"));
    }
    Ok((i, n))
}

#[derive(Serialize)]
struct FrameReport {
    frame: u64,
    points: usize,
    /// Mean |SDF| at all the frame's points with the fitted code.
    mean_abs_sdf: f32,
    code_norm: f32,
}

fn has_frames(dir: &Path) -> Result<bool> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = entry?.path();
        if p.is_file() && matches!(p.extension().and_then(|e| e.to_str()), Some("ply" | "npy")) {
            return Ok(true);
        }
    }
    Ok(false)
}

pub fn run(args: Args) -> Result<()> {
    let config: FitConfig = match &args.config {
        Some(p) => load_toml(p)?,
        None => FitConfig::default(),
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("fitting config: {e}"))?;
    let transform = args
        .transform
        .as_deref()
        .map(Similarity::load)
        .transpose()?;
    let jobs: Vec<(PathBuf, PathBuf)> = if has_frames(&args.sequences)? {
        if args.shard.is_some_and(|(_, n)| n > 1) {
            bail!(
                "{}: --shard needs a dataset folder of sequence folders",
                args.sequences.display()
            );
        }
        vec![(args.sequences.clone(), args.output.clone())]
    } else {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(&args.sequences)
            .with_context(|| format!("reading {}", args.sequences.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            bail!(
                "{}: no point clouds (frame_*.ply / .npy) and no sequence folders of them",
                args.sequences.display()
            );
        }
        let (i, n) = args.shard.unwrap_or((0, 1));
        dirs.into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i)
            .map(|(_, d)| {
                let name = d
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                (d, args.output.join(format!("{name}.safetensors")))
            })
            .collect()
    };
    let plain_device = Device::flex();
    let device = plain_device.clone().autodiff();
    let loaded = Head::load(&args.nphm, &device)?;
    let identity_code = loaded.code(&args.id, CodeKind::Identity, &device)?;
    let model = loaded.model.valid();
    let identity = model.identity(identity_code)?;
    let plain = Head::load(&args.nphm, &plain_device)?;
    let plain_identity =
        plain
            .model
            .identity(plain.code(&args.id, CodeKind::Identity, &plain_device)?)?;
    let plain = plain.model;

    for (dir, out) in jobs {
        let frames = read_sequence(&dir, transform.as_ref())?;
        let checkpoint = out.with_extension("fit.json");
        let outputs = [
            out.clone(),
            checkpoint.clone(),
            out.with_extension("report.json"),
            out.with_extension("truth.json"),
        ];
        let claim = fit_fingerprint(&args, &config, transform.as_ref(), &frames, &dir)?.claim(
            &out,
            &out.with_extension("fingerprint.json"),
            args.overwrite,
            || outputs[..2].iter().any(|p| p.exists()),
            || outputs.iter().try_for_each(|p| fingerprint::remove(p)),
        )?;
        if claim == Claim::Resume && out.exists() {
            tracing::info!(output = %out.display(), "already fitted, skipped");
            continue;
        }
        let landmarks = match Landmarks::find(&dir, transform.as_ref())? {
            Some(l) if config.lambda_landmarks > 0.0 => {
                let targets = l.targets(&frames, model.landmark_names())?;
                tracing::info!(sequence = %dir.display(), landmarks = l.names.len(), "landmark term on");
                Some(targets)
            }
            _ => None,
        };
        let windows = config.windows(frames.len()).len();
        let bar = ProgressBar::new((windows * config.iterations) as u64).with_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed} (eta {eta})")
                .expect("valid template"),
        );
        let codes = fit_sequence(
            &model,
            &identity,
            &frames,
            landmarks.as_ref(),
            &config,
            &device,
            Some(&checkpoint),
            |k, n, it, loss| {
                bar.set_message(format!(
                    "{} window {}/{n} loss {loss:.4}",
                    dir.display(),
                    k + 1
                ));
                bar.set_position((k * config.iterations + it) as u64);
            },
        )?;
        bar.finish_and_clear();
        write_outputs(&plain, &plain_identity, &frames, &codes, &args, &dir, &out)?;
        tracing::info!(sequence = %dir.display(), frames = frames.len(), output = %out.display(), "fitted");
    }
    Ok(())
}

/// Everything that determines a sequence's codes: its frames and landmarks by content, the
/// models and the settings.
fn fit_fingerprint(
    args: &Args,
    config: &FitConfig,
    transform: Option<&Similarity>,
    frames: &[Frame],
    dir: &Path,
) -> Result<Fingerprint> {
    let paths: Vec<&Path> = frames.iter().map(|f| f.path.as_path()).collect();
    let mut print = Fingerprint::default()
        .inputs("frames", &paths)?
        .input("head model", &args.nphm)?
        .input("identity", &args.id)?;
    let landmarks = dir.join(facetalk_fitting::landmarks::FILE);
    if landmarks.exists() {
        print = print.input("landmarks", &landmarks)?;
    }
    Ok(print
        .setting("fitting settings", config)?
        .setting("transform", &transform)?
        .setting("fps", &args.fps)?)
}

fn write_outputs(
    model: &NphmModel,
    identity: &facetalk_nphm::IdentityState,
    frames: &[Frame],
    codes: &[Vec<f32>],
    args: &Args,
    dir: &Path,
    out: &Path,
) -> Result<()> {
    let device = identity.code.device();
    let d = codes[0].len();
    let mut report = Vec::with_capacity(frames.len());
    for (frame, code) in frames.iter().zip(codes) {
        let ex = model.expression(
            identity,
            Tensor::from_data(TensorData::new(code.clone(), [d]), &device),
        )?;
        let flat: Vec<f32> = frame.points.iter().flatten().copied().collect();
        let x = Tensor::<2>::from_data(TensorData::new(flat, [frame.points.len(), 3]), &device);
        let mean_abs_sdf = model
            .posed_sdf(x, identity, &ex)?
            .abs()
            .mean()
            .into_scalar::<f32>();
        report.push(FrameReport {
            frame: frame.number,
            points: frame.points.len(),
            mean_abs_sdf,
            code_norm: code.iter().map(|v| v * v).sum::<f32>().sqrt(),
        });
    }
    let expression = HostTensor::new(vec![codes.len(), d], codes.concat());
    let metadata = BTreeMap::from([
        ("fps".into(), args.fps.to_string()),
        ("model".into(), args.nphm.display().to_string()),
        ("source".into(), dir.display().to_string()),
        (
            "frames".into(),
            frames
                .iter()
                .map(|f| f.number.to_string())
                .collect::<Vec<_>>()
                .join(","),
        ),
        (
            "producer".into(),
            format!("facetalk {} fit", env!("CARGO_PKG_VERSION")),
        ),
    ]);
    let json = serde_json::to_vec_pretty(&report)?;
    facetalk_core::atomic_write(out.with_extension("report.json"), |w| {
        std::io::Write::write_all(w, &json)
    })?;
    if let Some(truth) = truth_error(model, dir, codes)? {
        let json = serde_json::to_vec_pretty(&truth)?;
        facetalk_core::atomic_write(out.with_extension("truth.json"), |w| {
            std::io::Write::write_all(w, &json)
        })?;
        tracing::info!(
            sequence = %dir.display(),
            "error against the truth: {}",
            truth
                .parameters
                .iter()
                .zip(&truth.mean_absolute_error)
                .map(|(n, e)| format!("{n} {e:.3}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    write_safetensors(out, &[("expression", &expression)], metadata)?;
    Ok(())
}

/// Per-parameter error of fitted codes against a synthetic sequence's truth.
#[derive(Serialize)]
struct TruthError {
    frames: usize,
    parameters: Vec<String>,
    mean_absolute_error: Vec<f32>,
    max_absolute_error: Vec<f32>,
}

/// Compares with `truth.safetensors` (`expression` [N, d]) beside the frames, as `facetalk synth`
/// writes it; `None` when there is none.
fn truth_error(model: &NphmModel, dir: &Path, codes: &[Vec<f32>]) -> Result<Option<TruthError>> {
    let path = dir.join("truth.safetensors");
    if !path.exists() {
        return Ok(None);
    }
    let file = facetalk_core::TensorFile::open(&path)?;
    let d = codes[0].len();
    let truth = file.get("expression", &[codes.len(), d])?;
    let parameters = if model.info().variant == facetalk_nphm::Variant::Parametric {
        facetalk_nphm::parametric::EXPRESSION_PARAMETERS
            .map(String::from)
            .to_vec()
    } else {
        (0..d).map(|k| format!("dim_{k}")).collect()
    };
    let mut mean = vec![0.0f32; d];
    let mut max = vec![0.0f32; d];
    for (row, code) in truth.data.chunks_exact(d).zip(codes) {
        for k in 0..d {
            let e = (row[k] - code[k]).abs();
            mean[k] += e / codes.len() as f32;
            max[k] = max[k].max(e);
        }
    }
    Ok(Some(TruthError {
        frames: codes.len(),
        parameters,
        mean_absolute_error: mean,
        max_absolute_error: max,
    }))
}
