//! `facetalk evaluate`: lip-sync metrics of a mesh sequence (docs/evaluation.md), the summary
//! of a folder of measured clips (`--dataset`), or an encoder's phoneme frame accuracy
//! (`--encoder`); the measuring is `facetalk_eval`'s.

mod clip;
mod encoder;

use std::path::{Path, PathBuf};

use anyhow::Result;
use facetalk_eval::Summary;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// An `animate` / `mesh` output folder (per-frame meshes or topology.obj + animation.pc2).
    #[arg(required_unless_present_any = ["dataset", "encoder"])]
    pub animation: Option<PathBuf>,
    /// Summarise a folder of measured clips instead: one sub-folder per clip with
    /// metrics.0.json, metrics.1.json, ... (one per sample, as scripts/evaluate_demo.sh writes
    /// them); prints a table and writes the means per clip and overall.
    #[arg(long, conflicts_with_all = ["animation", "phonemes", "truth", "samples", "sample_meshes", "encoder"])]
    pub dataset: Option<PathBuf>,
    /// With --dataset: samples measured per clip [default: as many as the first clip has].
    #[arg(long, requires = "dataset")]
    pub measured: Option<usize>,
    /// The frame accuracy of this encoder's phoneme classifier (a `train-encoder` output) on
    /// the speech under each --speech folder instead, at --fps [24].
    #[arg(long, requires = "speech", conflicts_with_all = ["animation", "phonemes", "truth", "samples", "sample_meshes"])]
    pub encoder: Option<PathBuf>,
    /// With --encoder: folders searched for utterances (every folder below with audio.wav and
    /// phonemes.tsv, as `synth` writes them); one accuracy per folder.
    #[arg(long, num_args = 1.., requires = "encoder")]
    pub speech: Vec<PathBuf>,
    /// Phoneme timings, `start_ms<TAB>phoneme` per line (espeak-ng mnemonics, as `synth` writes).
    #[arg(long)]
    pub phonemes: Option<PathBuf>,
    /// The truth as a mesh sequence of the same frames (e.g. `facetalk mesh` of a synthetic
    /// sequence's truth.safetensors).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// The head model the meshes are of, for where its mouth is [default: the bundled demo's].
    #[arg(long)]
    pub nphm: Option<PathBuf>,
    /// Frames per second [default: the `fps` of the folder's codes.safetensors, else 24].
    #[arg(long)]
    pub fps: Option<f64>,
    /// Lips count as closed at a bilabial when the opening falls to this (mm).
    #[arg(long, default_value_t = 1.5)]
    pub closed_mm: f32,
    /// Expression codes sampled for the same audio with different seeds (e.g. `animate
    /// --samples 5`'s sample_k/codes.safetensors): adds the diversity score of paper Eq. 20,
    /// overall and per face region where the head model names them (mouth, upper face).
    #[arg(long, num_args = 2..)]
    pub samples: Vec<PathBuf>,
    /// Mesh sequences of samples of the same audio, one topology (e.g. a learned NPHM meshed
    /// by correspondence tracking): the diversity of paper Eq. 20 on the vertices of the mouth
    /// and of the upper face, for head models whose code names no face regions.
    #[arg(long, num_args = 2.., conflicts_with = "samples")]
    pub sample_meshes: Vec<PathBuf>,
    /// Output JSON.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub(super) fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let json = serde_json::to_vec_pretty(value)?;
    Ok(facetalk_tensor::atomic_write(path, |w| {
        std::io::Write::write_all(w, &json)
    })?)
}

pub fn run(args: Args) -> Result<()> {
    if let Some(dir) = &args.dataset {
        let summary = Summary::read(dir, args.measured)?;
        print!("{}", summary.table());
        return write_json(&args.output, &summary);
    }
    if let Some(dir) = &args.encoder {
        let accuracy = encoder::frame_accuracy(dir, &args.speech, args.fps.unwrap_or(24.0))?;
        return write_json(&args.output, &accuracy);
    }
    clip::run(&args)
}
