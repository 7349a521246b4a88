//! `facetalk`: audio-driven 3D head animation (FaceTalk), stage by stage or end to end.

mod alloc;
mod args;
mod bars;
mod commands;

use anyhow::Result;
use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

#[derive(Parser, Debug)]
#[command(name = "facetalk", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Speech + identity -> mesh sequence: features, diffusion sampling and meshing in one run.
    Animate(commands::animate::Args),
    /// Live: speech as it arrives (a pipe or a file) -> one JSON line per frame as soon as it
    /// is final, and optionally meshes or a Live Link Face CSV.
    Stream(commands::stream::Args),
    /// Encode speech with wav2vec 2.0 into one feature vector per animation frame.
    Features(commands::features::Args),
    /// Phoneme timings of a recording whose text is known (forced alignment), as synth writes them.
    Align(commands::align::Args),
    /// Fit expression codes to point-cloud sequences (checkpointed per window, resumable).
    Fit(commands::fit::Args),
    /// Fit an identity code to scans of a new person (the file --id reads), with a report.
    FitIdentity(commands::fit_identity::Args),
    /// Evaluate a head model (anchors, deformation, SDF) at given points.
    Query(commands::query::Args),
    /// Original NPHM / DPHM checkpoints (torch.save files) to our head-model safetensors.
    ConvertNphm(commands::convert_nphm::Args),
    /// Describe a head model file: variant, dimensions, parameter counts, cost.
    Info(commands::info::Args),
    /// Train the diffusion model on expression sequences with their audio (resumable).
    Train(commands::train::Args),
    /// Train a wav2vec 2.0 audio encoder as a phoneme classifier on phoneme-timed speech.
    TrainEncoder(commands::train_encoder::Args),
    /// Train a backward NPHM (identity and expression networks, auto-decoded) on synth datasets.
    TrainNphm(commands::train_nphm::Args),
    /// Sample expression-code sequences for speech with a trained diffusion model.
    Sample(commands::sample::Args),
    /// Mesh an expression-code sequence, one file per frame (resumes where it stopped).
    Mesh(commands::mesh::Args),
    /// Synthetic captures with ground truth: speech, parametric-head motion, scans per frame.
    Synth(commands::synth::Args),
    /// Lip-sync metrics of a mesh sequence: mouth opening, against truth and phoneme timings.
    Evaluate(commands::evaluate::Args),
    /// Preview a mesh sequence: one frame or a contact sheet, as PNG.
    Render(commands::render::Args),
    /// Mesh the zero level set of a signed-distance grid (.npy) with marching cubes.
    Isosurface(commands::isosurface::Args),
}

fn main() {
    alloc::reuse_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {}", message(&e));
        std::process::exit(1);
    }
}

/// The error and its causes on one line, each cause once: library errors often quote their
/// source (an OS error) in their own message as well.
fn message(e: &anyhow::Error) -> String {
    let mut out = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
    }
    out
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Animate(args) => commands::animate::run(args),
        Command::Stream(args) => commands::stream::run(args),
        Command::Features(args) => commands::features::run(args),
        Command::Align(args) => commands::align::run(args),
        Command::Query(args) => commands::query::run(args),
        Command::Fit(args) => commands::fit::run(args),
        Command::FitIdentity(args) => commands::fit_identity::run(args),
        Command::Info(args) => commands::info::run(args),
        Command::ConvertNphm(args) => commands::convert_nphm::run(args),
        Command::Isosurface(args) => commands::isosurface::run(args),
        Command::Mesh(args) => commands::mesh::run(args),
        Command::Train(args) => commands::train::run(args),
        Command::TrainEncoder(args) => commands::train_encoder::run(args),
        Command::TrainNphm(args) => commands::train_nphm::run(args),
        Command::Sample(args) => commands::sample::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Render(args) => commands::render::run(args),
        Command::Evaluate(args) => commands::evaluate::run(args),
    }
}
