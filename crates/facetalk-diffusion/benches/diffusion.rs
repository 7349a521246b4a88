//! Cost of the paper-size diffusion model on this CPU (random weights).
//!
//!   cargo bench -p facetalk-diffusion --bench diffusion [-- --seconds 4 --train-steps 3
//!                                                        --train host,burn
//!                                                        --samplers ddim-50,dpm-10
//!                                                        --forward host,bf16,burn
//!                                                        --repeats 3]
//!
//! Training steps per second (batch 32 x 48 frames, forward + backward + Adam + EMA) and
//! sampling seconds per second of audio for DDPM-1000, DDIM-50 / 20 and DPM-Solver++-20 / 10,
//! with guidance w = 2 (conditional and null passes batched), plus the achieved GFLOP/s from an
//! analytic FLOP count of the network. `--train` picks how a training step gets its loss and
//! gradients, `--forward` the network's forward pass while sampling: `host` (what the CPU
//! runs, the default), `bf16` (the host pass with its products in bf16, `--precision bf16`) and
//! / or `burn` (Burn ops and autodiff), in the order given. Each sampling time is the median of
//! `--repeats` runs after a warm-up run (the first run of a pass in a process also packs its
//! weights and touches fresh pages), as scripts/bench_diffusion_torch.py times PyTorch's.

use std::time::Instant;

use burn::prelude::*;
use facetalk_bench_support::{bench_arg, median_seconds};
use facetalk_diffusion::sample::{GuidedDenoiser, run_sampler};
use facetalk_diffusion::{
    DenoiserConfig, DiffusionConfig, DiffusionModel, SampleConfig, SamplerKind, Sequence,
    TrainData, Trainer,
};
use facetalk_kernels::Precision;
use facetalk_tensor::{HostTensor, SeededRng};

/// FLOPs of one denoising call per frame of a sequence of `n` frames (the audio side, computed
/// once per sampling run, excluded).
fn denoise_flop_per_frame(c: &DenoiserConfig, n: usize) -> f64 {
    let (d, ff) = (c.d_model as f64, c.d_ff as f64);
    let per_block = 4.0 * 2.0 * d * d + 2.0 * 2.0 * n as f64 * d + 2.0 * 2.0 * d * ff;
    c.n_layers as f64 * per_block + 2.0 * 2.0 * c.expression_dim as f64 * d
}

/// Training adds the audio side per frame; backward costs about twice the forward.
fn train_flop_per_frame(c: &DenoiserConfig, n: usize) -> f64 {
    let d = c.d_model as f64;
    let audio = c.n_layers as f64 * 2.0 * 2.0 * d * d + 2.0 * c.audio_dim as f64 * d;
    3.0 * (denoise_flop_per_frame(c, n) + audio)
}

fn main() {
    facetalk_bench_support::bench_allocator();
    let seconds = bench_arg("--seconds", 4.0f64);
    let train_steps = bench_arg("--train-steps", 3usize);
    // Which samplers to time (default: all); `--train-steps 0` times sampling alone.
    let samplers = bench_arg("--samplers", String::new());
    let wanted = |name: &str| samplers.is_empty() || samplers.split(',').any(|s| s == name);
    let forwards = bench_arg("--forward", "host".to_string());
    let repeats = bench_arg("--repeats", 3usize);
    let trains = bench_arg("--train", "host".to_string());
    let config = DiffusionConfig::default();
    let m = &config.model;
    let mut rng = SeededRng::new(1);
    let sequence = |rng: &mut SeededRng, n: usize| Sequence {
        name: "random".into(),
        codes: HostTensor::new(
            vec![n, m.expression_dim],
            rng.normal_vec(n * m.expression_dim, 0.3),
        ),
        audio: HostTensor::new(vec![n, m.audio_dim], rng.normal_vec(n * m.audio_dim, 1.0)),
    };
    let data = TrainData {
        train: (0..8).map(|_| sequence(&mut rng, 96)).collect(),
        validation: Vec::new(),
        head_model: None,
        fps: Some(24.0),
        audio_encoder: None,
    };
    let trainer = Trainer::new(config.clone(), &data, &Device::flex().autodiff()).unwrap();
    println!(
        "paper-size denoiser: {} parameters",
        facetalk_optim::named_params(&config.model.init(&Device::flex()))
            .values()
            .map(|t| t.data.len())
            .sum::<usize>()
    );
    for ops in trains.split(',').filter(|_| train_steps > 0) {
        let mut trainer = Trainer::new(config.clone(), &data, &Device::flex().autodiff()).unwrap();
        trainer = match ops {
            "host" => trainer,
            "burn" => trainer.with_burn_ops(),
            other => panic!("--train takes host and / or burn, not {other:?}"),
        };
        trainer.train_step(&data).unwrap(); // warm-up
        let t = Instant::now();
        for _ in 0..train_steps {
            trainer.train_step(&data).unwrap();
        }
        let per_step = t.elapsed().as_secs_f64() / train_steps as f64;
        let tc = &config.training;
        let frames = (tc.batch_size * tc.clip_frames) as f64;
        println!(
            "training ({ops}): {:.2} s/step ({:.2} steps/s), batch {} x {} frames, {:.1} GFLOP/s",
            per_step,
            1.0 / per_step,
            tc.batch_size,
            tc.clip_frames,
            train_flop_per_frame(m, tc.clip_frames) * frames / per_step / 1e9
        );
    }

    let model = DiffusionModel::from_checkpoint(&trainer.checkpoint(), &Device::flex()).unwrap();
    let n = (seconds * 24.0).round() as usize;
    let audio = sequence(&mut rng, n).audio;
    for (sampler, steps) in [
        (SamplerKind::Ddim, 50),
        (SamplerKind::Ddim, 20),
        (SamplerKind::Dpm, 20),
        (SamplerKind::Dpm, 10),
        (SamplerKind::Ddpm, 1000),
    ] {
        let calls = if sampler == SamplerKind::Ddpm {
            1000
        } else {
            steps
        };
        let name = format!("{sampler:?}-{calls}");
        if !wanted(&name.to_lowercase()) {
            continue;
        }
        let sampling = SampleConfig {
            sampler,
            steps,
            guidance: 2.0,
            ..SampleConfig::default()
        };
        for forward in forwards.split(',') {
            let sampling = SampleConfig {
                precision: match forward {
                    "bf16" => Precision::Bf16,
                    _ => Precision::F32,
                },
                ..sampling.clone()
            };
            let elapsed = median_seconds(repeats, || {
                let guided = GuidedDenoiser::new(
                    &model.denoiser,
                    &audio,
                    m.expression_dim,
                    1,
                    &sampling,
                    &Device::flex(),
                )
                .unwrap();
                let guided = match forward {
                    "host" | "bf16" => guided,
                    "burn" => guided.with_burn_ops(),
                    other => panic!("--forward takes host, bf16 and / or burn, not {other:?}"),
                };
                run_sampler(&guided, &model.schedule, &sampling, &mut |_, _| {}).unwrap();
            });
            let flop = calls as f64 * 2.0 * n as f64 * denoise_flop_per_frame(m, n);
            println!(
                "{:<22} {:7.3} s per second of audio ({n} frames in {elapsed:.2} s), {:.1} GFLOP/s",
                format!("{name} ({forward})"),
                elapsed / seconds,
                flop / elapsed / 1e9
            );
        }
    }
}
