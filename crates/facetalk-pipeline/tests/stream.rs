//! Live animation with the bundled demo: streamed features against offline ones, frames emitted
//! as soon as they are final and never before, output independent of how the audio is chunked,
//! and the ARKit CSV of a whole animation.

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use facetalk_audio::wav2vec2::FeatureStream;
use facetalk_audio::{FrameRate, WAV2VEC2_RATE, WindowConfig, load_wav_16k};
use facetalk_diffusion::SamplerKind;
use facetalk_pipeline::stream::{StreamConfig, StreamFrame, Streamer};
use facetalk_pipeline::{AnimateOptions, Animator, Job, SamplerOverrides, Silent};
use facetalk_tensor::HostTensor;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

fn options(steps: usize) -> AnimateOptions {
    AnimateOptions {
        sampler: SamplerOverrides {
            sampler: Some(SamplerKind::Ddim),
            steps: Some(steps),
            seed: Some(4),
            ..SamplerOverrides::default()
        },
        ..AnimateOptions::default()
    }
}

#[test]
fn streamed_features_are_the_offline_ones_where_the_window_is_the_clip() {
    let animator = Animator::demo(Device::flex()).unwrap();
    let encoder = &animator.models.encoder.model;
    let wav = load_wav_16k(repo("examples/heldout/clip1.wav")).unwrap();
    // 16 500 samples: 51 native frames and 25 frames at 24 fps, so offline interpolation reads
    // frame j at native j * 50 / 24 exactly, as the stream's absolute grid does.
    let mut clip = wav.clone();
    clip.samples.truncate(16_500);
    let offline = encoder
        .encode(&clip, FrameRate::Fps(24.0), &WindowConfig::single_pass())
        .unwrap();
    assert_eq!(offline.shape[0], 25);
    let mut stream = FeatureStream::new(encoder, 24.0, 10.0).unwrap();
    stream.push(&clip.samples);
    assert_eq!(stream.available(), 25);
    let streamed = stream.features(0..25).unwrap();
    assert_eq!(streamed.shape, offline.shape);
    let error = streamed.relative_rms(&offline);
    assert!(error < 1e-5, "relative RMS {error}");

    // A longer clip. Offline interpolation stretches the 50 Hz frames over the clip's length
    // (frame j at native j * (T_in - 1) / (N - 1), up to a native frame away from j * 50 / 24
    // at the end), so the reference is the whole clip on the stream's grid: one window holding
    // all of it.
    let n = FrameRate::Fps(24.0).frames(&encoder.config, wav.samples.len());
    let whole = {
        let mut stream = FeatureStream::new(encoder, 24.0, 100.0).unwrap();
        stream.push(&wav.samples);
        stream.end();
        assert_eq!(stream.total_frames(), Some(n));
        stream.features(0..n).unwrap()
    };
    // Windows of 2 s of the past and `ahead` frames of the future: the frames near a window's
    // end miss the future the whole clip shows, so the features approach the whole clip's as
    // the look-ahead grows.
    let streamed = |ahead: usize| {
        let mut stream = FeatureStream::new(encoder, 24.0, 2.0).unwrap();
        let (mut features, mut next) = (Vec::new(), 0);
        for chunk in wav.samples.chunks(1280) {
            stream.push(chunk);
            let ready = stream.available().saturating_sub(ahead);
            if ready > next {
                features.extend(stream.features(next..ready).unwrap().data);
                next = ready;
            }
        }
        stream.end();
        features.extend(stream.features(next..n).unwrap().data);
        // Audio more than the context before the last request is gone.
        if next > 48 + ahead {
            assert!(stream.features(0..2).is_err());
        }
        HostTensor::new(whole.shape.clone(), features).relative_rms(&whole)
    };
    let errors: Vec<f64> = [2, 5, 12, 24, 48].iter().map(|&a| streamed(a)).collect();
    println!("look-ahead of 2, 5, 12, 24, 48 frames: relative RMS {errors:.3?}");
    for pair in errors.windows(2) {
        assert!(pair[1] < pair[0], "{errors:?}");
    }
    // Measured 0.453, 0.414, 0.352, 0.269, 0.145: the bundled encoder's positional convolution
    // spans 5.3 s at 24 fps, so its features lean on the future (docs/streaming.md).
    assert!(errors[4] < 0.2, "{errors:?}");
}

/// Frames of a stream fed in chunks of `chunk` samples, with the boundary each was emitted at.
fn stream_in_chunks(
    animator: &Animator,
    config: StreamConfig,
    samples: &[f32],
    chunk: usize,
) -> Vec<(StreamFrame, usize)> {
    let mut streamer = Streamer::new(animator, config, &options(8)).unwrap();
    let mut frames = Vec::new();
    let mut pushed = 0;
    for c in samples.chunks(chunk) {
        pushed += c.len();
        for f in streamer.push(c).unwrap() {
            frames.push((f, pushed));
        }
    }
    for f in streamer.finish().unwrap() {
        frames.push((f, usize::MAX));
    }
    assert!(
        streamer.push(&[0.0]).is_err(),
        "a finished stream takes no audio"
    );
    frames
}

#[test]
fn a_stream_emits_each_frame_once_final_whatever_the_chunks() {
    let animator = Animator::demo(Device::flex()).unwrap();
    let wav = load_wav_16k(repo("examples/heldout/clip2.wav")).unwrap();
    let config = StreamConfig::default();
    let n = FrameRate::Fps(24.0).frames(&animator.models.encoder.model.config, wav.samples.len());
    let lookahead = config.lookahead_ms * 16.0;
    let update = (config.update_ms * 16.0) as usize;
    let reference = stream_in_chunks(&animator, config, &wav.samples, 160);
    // Every frame once, in order, as many as offline.
    assert_eq!(reference.len(), n);
    for (i, (f, _)) in reference.iter().enumerate() {
        assert_eq!(f.index, i);
        assert_eq!(f.code.len(), 8);
        assert!(f.code.iter().all(|v| v.is_finite()));
    }
    for (f, pushed) in &reference {
        if *pushed == usize::MAX {
            continue;
        }
        // Not before its look-ahead arrived ...
        let needed = f.time_s * WAV2VEC2_RATE as f64 + lookahead;
        assert!(needed <= *pushed as f64, "frame {} at {pushed}", f.index);
        // ... and at the first update boundary after that.
        let boundary = (needed / update as f64).ceil() as usize * update;
        assert!(*pushed < boundary + 160, "frame {} late: {pushed}", f.index);
    }
    // The frames the end of the input releases are those the look-ahead held back.
    let at_end = reference.iter().filter(|(_, p)| *p == usize::MAX).count();
    let held = (lookahead + update as f64) * 24.0 / WAV2VEC2_RATE as f64;
    assert!(
        at_end as f64 <= held.ceil() + 1.0,
        "{at_end} frames at the end"
    );

    // Chunks of 1 ms, 37 ms or the whole clip at once give the same codes.
    let codes = |frames: &[(StreamFrame, usize)]| -> Vec<Vec<f32>> {
        frames.iter().map(|(f, _)| f.code.clone()).collect()
    };
    for chunk in [16, 592, wav.samples.len()] {
        let other = stream_in_chunks(&animator, config, &wav.samples, chunk);
        assert_eq!(codes(&other), codes(&reference), "chunks of {chunk}");
    }
    // Another seed, other motion.
    let mut reseeded = options(8);
    reseeded.sampler.seed = Some(5);
    let mut streamer = Streamer::new(&animator, config, &reseeded).unwrap();
    let mut other = streamer.push(&wav.samples).unwrap();
    other.extend(streamer.finish().unwrap());
    assert_ne!(other[10].code, reference[10].0.code);
}

#[test]
fn stream_settings_are_validated_and_the_config_file_holds_the_defaults() {
    let file: StreamConfig = facetalk_tensor::load_toml(repo("configs/stream.toml")).unwrap();
    assert_eq!(file, StreamConfig::default());
    let animator = Animator::demo(Device::flex()).unwrap();
    for bad in [
        StreamConfig {
            update_ms: 0.0,
            ..StreamConfig::default()
        },
        StreamConfig {
            lookahead_ms: f64::NAN,
            ..StreamConfig::default()
        },
        StreamConfig {
            audio_context_s: -1.0,
            ..StreamConfig::default()
        },
    ] {
        let e = Streamer::new(&animator, bad, &options(8))
            .err()
            .expect("refused");
        assert!(e.to_string().contains("stream setting"), "{e}");
    }
    // Too little audio for a frame.
    let mut streamer = Streamer::new(&animator, StreamConfig::default(), &options(8)).unwrap();
    streamer.push(&[0.0; 100]).unwrap();
    assert!(streamer.finish().is_err());
}

#[test]
fn an_animation_as_arkit_weights_writes_live_link_rows_and_no_meshes() {
    let animator = Animator::demo(Device::flex()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut job = Job {
        audio: repo("examples/heldout/clip1.wav"),
        identity: repo("assets/demo/identity.bin"),
        output: dir.path().join("out"),
        overwrite: false,
        options: options(5),
        preview: None,
        rig: Some(facetalk_pipeline::ArkitMapping::default()),
    };
    let report = animator.run(&job, &Silent).unwrap();
    let csv = std::fs::read_to_string(job.output.join("arkit.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), report.frames + 1);
    let header: Vec<&str> = lines[0].split(',').collect();
    let jaw = header.iter().position(|&c| c == "JawOpen").unwrap();
    let codes =
        facetalk_pipeline::ExpressionSequence::read(job.output.join("codes.safetensors")).unwrap();
    for (f, line) in lines[1..].iter().enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), header.len());
        let value: f32 = cells[jaw].parse().unwrap();
        let expected = codes.frame(f)[0].clamp(0.0, 1.0);
        assert!(
            (value - expected).abs() < 1e-6,
            "frame {f}: {value} vs {expected}"
        );
    }
    assert!(!job.output.join("frame_00000.obj").exists());
    // The mapping is part of the run: a rerun with another refuses the folder.
    let mut mapping = facetalk_pipeline::ArkitMapping::default();
    mapping.term[0].scale = 0.5;
    job.rig = Some(mapping);
    assert!(animator.run(&job, &Silent).is_err());
    let file: facetalk_pipeline::ArkitMapping =
        facetalk_tensor::load_toml(repo("configs/arkit.toml")).unwrap();
    assert_eq!(file, facetalk_pipeline::ArkitMapping::default());
}
