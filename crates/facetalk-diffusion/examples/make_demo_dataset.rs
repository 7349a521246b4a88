//! Builds the training set of the bundled demo diffusion model (see scripts/make_demo_diffusion.sh).
//!
//! For every `NAME.features.safetensors` in a folder (demo-encoder features at 24 fps), writes
//! `NAME.codes.safetensors`: expression codes whose first half is a fixed nonlinear function of
//! the same frame's features (standing in for the mouth) and whose second half holds blink-like
//! pulses at random times (the eyes), plus `manifest.toml` listing them (the last one held out).
//!
//! Usage: make_demo_dataset DIR EXPRESSION_DIM

use std::collections::BTreeMap;
use std::path::PathBuf;

use facetalk_core::{HostTensor, SeededRng, TensorFile, write_safetensors};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: make_demo_dataset DIR EXPRESSION_DIM")?,
    );
    let dim: usize = args.next().ok_or("missing EXPRESSION_DIM")?.parse()?;
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with(".features.safetensors"))
        .collect();
    inputs.sort();
    if inputs.is_empty() {
        return Err(format!("no *.features.safetensors in {}", dir.display()).into());
    }
    let features: Vec<HostTensor> = inputs
        .iter()
        .map(|p| Ok(TensorFile::open(p)?.tensors["features"].clone()))
        .collect::<Result<_, Box<dyn std::error::Error>>>()?;
    let hidden = features[0].shape[1];
    // Per-dimension statistics over all frames, so the mix sees unit-scale inputs.
    let frames: usize = features.iter().map(|f| f.shape[0]).sum();
    let mut mean = vec![0.0f64; hidden];
    let mut sq = vec![0.0f64; hidden];
    for f in &features {
        for row in f.data.chunks_exact(hidden) {
            for (j, &v) in row.iter().enumerate() {
                mean[j] += v as f64 / frames as f64;
                sq[j] += (v as f64).powi(2) / frames as f64;
            }
        }
    }
    let std: Vec<f64> = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| (q - m * m).max(1e-12).sqrt())
        .collect();
    let mut rng = SeededRng::new(2024);
    let mouth = dim / 2;
    let mix = rng.normal_vec(mouth * hidden, 1.5 / (hidden as f64).sqrt());
    let mut manifest = String::from("# Demo training set (scripts/make_demo_diffusion.sh).\n");
    for (i, (path, f)) in inputs.iter().zip(&features).enumerate() {
        let n = f.shape[0];
        let mut codes = vec![0.0f32; n * dim];
        for t in 0..n {
            let row = &f.data[t * hidden..(t + 1) * hidden];
            for j in 0..mouth {
                let s: f64 = (0..hidden)
                    .map(|k| mix[j * hidden + k] as f64 * (row[k] as f64 - mean[k]) / std[k])
                    .sum();
                codes[t * dim + j] = (0.4 * s.tanh()) as f32;
            }
        }
        for j in mouth..dim {
            let mut c = rng.uniform() * 40.0;
            while c < n as f64 {
                for t in 0..n {
                    let z = (t as f64 - c) / 2.0;
                    codes[t * dim + j] += (0.5 * (-z * z).exp()) as f32;
                }
                c += 30.0 + 50.0 * rng.uniform();
            }
        }
        let name = path
            .file_name()
            .and_then(|s| s.to_str())
            .and_then(|s| s.strip_suffix(".features.safetensors"))
            .ok_or("bad name")?
            .to_string();
        let out = dir.join(format!("{name}.codes.safetensors"));
        let metadata = BTreeMap::from([
            ("fps".to_string(), "24".to_string()),
            (
                "model".into(),
                "bundled demo head model (random weights)".into(),
            ),
        ]);
        write_safetensors(
            &out,
            &[("expression", &HostTensor::new(vec![n, dim], codes))],
            metadata,
        )?;
        manifest.push_str(&format!(
            "\n[[sequence]]\ncodes = \"{name}.codes.safetensors\"\nfeatures = \"{name}.features.safetensors\"\n{}",
            if i + 1 == inputs.len() { "validation = true\n" } else { "" }
        ));
    }
    std::fs::write(dir.join("manifest.toml"), manifest)?;
    println!(
        "{} sequences, {frames} frames, codes of {dim}",
        inputs.len()
    );
    Ok(())
}
