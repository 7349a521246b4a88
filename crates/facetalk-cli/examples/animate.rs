//! The README's main job through the library: the bundled demo models animate a recording, and
//! the codes and one mesh per frame are written to a folder.
//!
//! cargo run --release -p facetalk --example animate -- examples/speech.wav OUT_DIR

use std::path::PathBuf;

use facetalk_pipeline::{AnimateOptions, Animator, Silent, demo};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let (Some(wav), Some(out)) = (args.next(), args.next()) else {
        return Err("usage: animate SPEECH.wav OUT_DIR".into());
    };
    let animator = Animator::demo(burn::prelude::Device::flex())?;
    let options = AnimateOptions::default();
    let animation = animator.animate(&wav, &demo::identity(), &options, &Silent)?;
    let codes = &animation.codes[0];
    println!("{} frames at {} fps", codes.frames(), codes.fps);

    // Meshes one at a time, in memory ...
    let first = animation.frames(0)?.next().ok_or("no frames")??;
    println!("frame 0: {} vertices", first.positions.len());
    // ... or all of them into a folder, with the codes (rerunning keeps what is written).
    let run = animation.write(0, &out, options.format, &Silent)?;
    println!("{} frames written to {}", run.meshed, out.display());
    Ok(())
}
