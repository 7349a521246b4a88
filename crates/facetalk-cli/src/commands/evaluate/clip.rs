//! `facetalk evaluate ANIMATION_DIR`: the lip-sync metrics of one mesh sequence.

use std::path::Path;

use anyhow::{Context, Result, bail};
use facetalk_eval::lipsync::diversity_by_region;
use facetalk_eval::vertex_diversity_by_region;
use facetalk_eval::{ClipMetrics, MouthWindow};
use facetalk_mesh::{Mesh, sequence_files};
use facetalk_nphm::HeadModel;
use facetalk_pipeline::{ExpressionSequence, Head};

use super::{Args, write_json};

fn read_meshes(dir: &Path) -> Result<Vec<Mesh>> {
    let files = sequence_files(dir)?;
    let all: Vec<usize> = (0..files.len()?).collect();
    Ok(files.read(&all)?)
}

pub fn run(args: &Args) -> Result<()> {
    let animation = args
        .animation
        .as_deref()
        .expect("required without --dataset");
    let fps = args
        .fps
        .or_else(|| {
            Some(
                ExpressionSequence::read(animation.join("codes.safetensors"))
                    .ok()?
                    .fps,
            )
        })
        .unwrap_or(24.0);
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps must be positive");
    }
    let device = burn::prelude::Device::flex();
    let head = match &args.nphm {
        Some(path) => Head::load(path, &device)?,
        None => facetalk_pipeline::demo::head(&device)?,
    };
    let mouth = head.model.mouth().with_context(|| {
        format!(
            "the {} head model does not say where its mouth is",
            head.model.info().variant.name()
        )
    })?;
    let meshes = read_meshes(animation)?;
    let truth = args.truth.as_deref().map(read_meshes).transpose()?;
    let phonemes = args
        .phonemes
        .as_deref()
        .map(facetalk_synth::read_phonemes)
        .transpose()?;
    let window = MouthWindow::new(&mouth);
    let mut metrics = ClipMetrics::measure(
        &meshes,
        &window,
        fps,
        truth.as_deref(),
        phonemes.as_deref(),
        args.closed_mm,
    )
    .with_context(|| format!("measuring {}", animation.display()))?;
    if !args.samples.is_empty() {
        let codes = args
            .samples
            .iter()
            .map(|p| Ok(ExpressionSequence::read(p)?.codes))
            .collect::<Result<Vec<_>>>()?;
        let d =
            diversity_by_region(&codes, &head.model.expression_regions()).context("--samples")?;
        tracing::info!(?d, "diversity (Eq. 20)");
        metrics.diversity = Some(d);
    }
    if !args.sample_meshes.is_empty() {
        let samples = args
            .sample_meshes
            .iter()
            .map(|p| read_meshes(p).with_context(|| format!("--sample-meshes {}", p.display())))
            .collect::<Result<Vec<_>>>()?;
        let d = vertex_diversity_by_region(&samples, &mouth).context("--sample-meshes")?;
        tracing::info!(?d, "diversity on the vertices (Eq. 20)");
        metrics.diversity = Some(d);
    }
    if let Some(t) = &metrics.truth {
        tracing::info!(
            correlation = format!("{:.3}", t.correlation),
            lve_mm = ?t.lip_vertex_error_mm,
            chamfer_mm = ?t.surface.as_ref().map(|s| s.mean_chamfer_mm),
            normal_consistency = ?t.surface.as_ref().map(|s| s.mean_normal_consistency),
            "against the truth"
        );
    }
    if let Some(c) = &metrics.bilabial_closure {
        tracing::info!(
            closed = c.closed,
            bilabials = c.bilabials,
            "bilabial closure"
        );
    }
    write_json(&args.output, &metrics)
}
