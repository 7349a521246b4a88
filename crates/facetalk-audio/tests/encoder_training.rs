//! Training the audio encoder: the Hugging Face export inverts the loader, the training forward
//! matches inference, a phoneme classifier learns, and a resumed run is the uninterrupted one.

use std::path::PathBuf;

use burn::prelude::*;
use facetalk_audio::wav2vec2::normalize_waveform;
use facetalk_audio::wav2vec2::{
    Augmentation, EncoderTrainer, EncoderTrainingConfig, FrameAccuracy, LabelledUtterance,
    PhonemeHead, PhonemeVocab, UNKNOWN_PHONEME, Wav2Vec2Config, hf_tensors, loader,
};
use facetalk_audio::{FrameRate, Wav2Vec2, Waveform, WindowConfig};
use facetalk_tensor::{HostTensor, TensorFile};
use facetalk_test_support::max_diff;

fn tiny() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/wav2vec2/tiny")
}

#[test]
fn export_gives_back_the_checkpoint_it_was_loaded_from() {
    let device = Device::flex();
    let (config, model) = loader::load(&tiny(), &device).unwrap();
    let exported = hf_tensors(&model, &config);
    let original = TensorFile::open(tiny().join("model.safetensors")).unwrap();
    let mut compared = 0;
    for (key, t) in &exported {
        if key.contains("pos_conv_embed.conv.weight_") {
            continue; // another (g, v) pair for the same folded kernel; checked below
        }
        let want = original
            .tensors
            .get(key)
            .unwrap_or_else(|| panic!("{key} is not a checkpoint key"));
        assert!(max_diff(t, want) <= 1e-6, "{key}");
        compared += 1;
    }
    assert!(compared > 20, "{compared} tensors compared");
    // Saved and loaded again, the model encodes exactly as the original.
    let dir = tempfile::tempdir().unwrap();
    loader::save_hf(dir.path(), &config, &exported).unwrap();
    let wav = Waveform {
        samples: (0..9000).map(|i| (i as f32 * 0.031).sin() * 0.3).collect(),
        sample_rate: 16_000,
    };
    let encode = |m: Wav2Vec2| {
        m.encode(&wav, FrameRate::Fps(24.0), &WindowConfig::default())
            .unwrap()
    };
    let a = encode(Wav2Vec2::load(tiny(), &device).unwrap());
    let b = encode(Wav2Vec2::load(dir.path(), &device).unwrap());
    assert!(max_diff(&a, &b) <= 1e-5, "{}", max_diff(&a, &b));
}

#[test]
fn training_forward_matches_inference() {
    // GroupNorm statistics on the tape (training) against the host's (inference).
    let device = Device::flex();
    let (_, model) = loader::load(&tiny(), &device).unwrap();
    let samples: Vec<f32> = normalize_waveform(
        &(0..6000)
            .map(|i| (i as f32 * 0.07).sin() + 0.2 * (i as f32 * 0.41).cos())
            .collect::<Vec<_>>(),
    );
    let x = Tensor::<2>::from_data(TensorData::new(samples.clone(), [1, 6000]), &device);
    let inference = HostTensor::from_tensor(model.forward(x.clone()));
    let batch = Tensor::cat(vec![x.clone(), x], 0);
    let training = HostTensor::from_tensor(model.forward_batch(batch).narrow(0, 0, 1));
    assert!(
        max_diff(&inference, &training) <= 1e-4,
        "{}",
        max_diff(&inference, &training)
    );
}

/// A two-"phoneme" language: a low hum and a high whistle alternating every 150-300 ms.
fn tone_corpus(utterances: std::ops::Range<usize>, vocab: &PhonemeVocab) -> Vec<LabelledUtterance> {
    utterances
        .map(|u| {
            let mut samples = Vec::new();
            let mut phonemes = Vec::new();
            let mut k = 0;
            while samples.len() < 16_000 * 2 {
                let ms = (samples.len() / 16) as u32;
                let (name, hz) = if (k + u) % 2 == 0 {
                    ("a", 220.0)
                } else {
                    ("s", 3100.0)
                };
                phonemes.push((ms, name.to_string()));
                let len = 16 * (150 + 37 * ((k * 7 + u * 3) % 5));
                samples.extend(
                    (0..len).map(|i| {
                        (2.0 * std::f32::consts::PI * hz * i as f32 / 16_000.0).sin() * 0.5
                    }),
                );
                k += 1;
            }
            LabelledUtterance::new(&samples, &phonemes, vocab).unwrap()
        })
        .collect()
}

fn small() -> Wav2Vec2Config {
    Wav2Vec2Config {
        hidden_size: 16,
        num_hidden_layers: 1,
        num_attention_heads: 2,
        intermediate_size: 32,
        conv_dim: vec![16; 7],
        num_conv_pos_embeddings: 16,
        num_conv_pos_embedding_groups: 4,
        ..Wav2Vec2Config::base()
    }
}

fn run_config(steps: usize) -> EncoderTrainingConfig {
    EncoderTrainingConfig {
        steps,
        warm_restarts: Vec::new(),
        batch_size: 4,
        clip_s: 0.6,
        learning_rate: 3e-3,
        warmup_steps: 10,
        checkpoint_every: 10,
        seed: 3,
        speed_perturbation: [0.9, 1.1],
        fps: None,
        context_frames: 0,
        context_weight: 1.0,
        ema_decay: 0.0,
        augmentation: Augmentation::default(),
    }
}

#[test]
fn a_phoneme_classifier_learns_the_tones() {
    let device = Device::flex().autodiff();
    let vocab = PhonemeVocab::from_symbols(["s", "a"]);
    assert_eq!(vocab.symbols, ["a", "s"]);
    let data = tone_corpus(0..6, &vocab);
    let mut trainer = EncoderTrainer::new(small(), run_config(80), vocab, &device).unwrap();
    let first = trainer.train_step(&data).unwrap();
    let mut last = first;
    while trainer.step < 80 {
        last = trainer.train_step(&data).unwrap();
    }
    assert!(
        last.loss < 0.5 * first.loss && last.accuracy >= 0.9,
        "loss {:.3} -> {:.3}, accuracy {:.2} -> {:.2}",
        first.loss,
        last.loss,
        first.accuracy,
        last.accuracy
    );
    // Utterances it never saw, whole, without speed perturbation.
    let unseen = tone_corpus(6..10, &trainer.vocab);
    let held_out = trainer.accuracy(&unseen);
    let frames: usize = unseen
        .iter()
        .map(|u| small().num_frames(u.input_values.len()))
        .sum();
    assert_eq!(held_out.frames, frames);
    assert!(held_out.fraction() >= 0.9, "{held_out:?}");
    // The export is a model folder the encoder loads, with the vocabulary beside it.
    let dir = tempfile::tempdir().unwrap();
    trainer.export(dir.path()).unwrap();
    let vocab = std::fs::read_to_string(dir.path().join("vocab.json")).unwrap();
    assert!(
        vocab.contains("\"a\": 0") && vocab.contains("\"s\": 1"),
        "{vocab}"
    );
    assert!(Wav2Vec2::load(dir.path(), &Device::flex()).is_ok());
}

#[test]
fn the_training_forward_at_24_fps_is_the_features_path() {
    // `forward_batch_at` interpolates where `Wav2Vec2::encode` does, so an encoder trained at
    // 24 fps is trained on what `facetalk features` gives the diffusion model.
    let device = Device::flex();
    let (_, model) = loader::load(&tiny(), &device).unwrap();
    let raw: Vec<f32> = (0..12_000)
        .map(|i| (i as f32 * 0.05).sin() + 0.3 * (i as f32 * 0.37).cos())
        .collect();
    let wav = Waveform {
        samples: raw.clone(),
        sample_rate: 16_000,
    };
    let encoder = Wav2Vec2::load(tiny(), &device).unwrap();
    let n = FrameRate::Fps(24.0).frames(&encoder.config, raw.len());
    assert_eq!(n, 18);
    let inference = encoder
        .encode(&wav, FrameRate::Fps(24.0), &WindowConfig::default())
        .unwrap();
    let x = Tensor::<2>::from_data(
        TensorData::new(normalize_waveform(&raw), [1, raw.len()]),
        &device,
    );
    let training = HostTensor::from_tensor(model.forward_batch_at(x, Some(n)).squeeze_dim::<2>(0));
    assert!(
        max_diff(&inference, &training) <= 1e-4,
        "{}",
        max_diff(&inference, &training)
    );
}

/// A trainer run for `config.steps` steps on six tone utterances.
fn trained_on_tones(config: EncoderTrainingConfig) -> EncoderTrainer {
    let vocab = PhonemeVocab::from_symbols(["a", "s"]);
    let data = tone_corpus(0..6, &vocab);
    let steps = config.steps;
    let mut trainer =
        EncoderTrainer::new(small(), config, vocab, &Device::flex().autodiff()).unwrap();
    while trainer.step < steps {
        trainer.train_step(&data).unwrap();
    }
    trainer
}

#[test]
fn a_classifier_trained_at_24_fps_learns_and_is_scored_at_24_fps() {
    let trainer = trained_on_tones(EncoderTrainingConfig {
        fps: Some(24.0),
        ..run_config(80)
    });
    // A 0.6 s clip (9,680 samples: 30 native frames) has 15 frames at 24 fps, each labelled
    // at the receptive-field centre of the native position it is interpolated from (both end
    // frames kept).
    let centres = trainer.frame_centres(9680);
    assert_eq!(centres.len(), 15);
    assert_eq!(centres[0], 200.0);
    assert_eq!(centres[14], 200.0 + 29.0 * 320.0);
    assert!((centres[7] - (200.0 + 14.5 * 320.0)).abs() < 1e-9);
    let unseen = tone_corpus(6..10, &trainer.vocab);
    let held_out = trainer.accuracy(&unseen);
    let frames: usize = unseen
        .iter()
        .map(|u| (u.input_values.len() as f64 * 24.0 / 16_000.0).round() as usize)
        .sum();
    assert_eq!(held_out.frames, frames);
    assert!(held_out.fraction() >= 0.9, "{held_out:?}");
    // The export's phoneme head on the inference path (`facetalk features`) scores the same
    // frames alike: what `facetalk evaluate --encoder` measures.
    let dir = tempfile::tempdir().unwrap();
    trainer.export(dir.path()).unwrap();
    let encoder = Wav2Vec2::load(dir.path(), &Device::flex()).unwrap();
    let head = PhonemeHead::load(dir.path()).unwrap();
    assert_eq!(head.vocab, trainer.vocab);
    let mut inference = FrameAccuracy::default();
    for u in &unseen {
        let wav = Waveform {
            samples: u.input_values.clone(),
            sample_rate: 16_000,
        };
        let rate = FrameRate::Fps(24.0);
        let features = encoder
            .encode(&wav, rate, &WindowConfig::default())
            .unwrap();
        let centres = rate.centres(&encoder.config, wav.samples.len());
        assert_eq!(centres, trainer.frame_centres(wav.samples.len()));
        let predicted = head.most_likely(&features).unwrap();
        let scored = FrameAccuracy {
            correct: predicted
                .iter()
                .zip(&centres)
                .filter(|&(&p, &c)| u.label_at(c) == p)
                .count(),
            frames: centres.len(),
        };
        inference = inference + scored;
    }
    assert_eq!(inference, held_out);
    // Too short a clip for the rate is refused with the setting named.
    let short = EncoderTrainingConfig {
        clip_s: 0.12,
        fps: Some(8.0),
        ..run_config(1)
    };
    let err = short.validate().unwrap_err();
    assert!(err.contains("clip_s"), "{err}");
}

#[test]
fn context_heads_learn_the_neighbouring_phonemes_and_stay_out_of_the_export() {
    let trainer = trained_on_tones(EncoderTrainingConfig {
        fps: Some(24.0),
        context_frames: 2,
        ..run_config(120)
    });
    let unseen = tone_corpus(6..10, &trainer.vocab);
    // What a head that copied the centre frame would score two frames away (tones last
    // 150-298 ms, about five frames at 24 fps).
    let (mut same, mut frames) = (0, 0);
    for u in &unseen {
        let centres = trainer.frame_centres(u.input_values.len());
        let step = centres[1] - centres[0];
        for c in &centres {
            for k in [-2.0, 2.0] {
                same += usize::from(u.label_at(*c) == u.label_at(c + k * step));
                frames += 1;
            }
        }
    }
    let copying = same as f64 / frames as f64;
    assert!(copying < 0.75, "{copying}");
    for offset in [-2, 2] {
        let a = trainer.accuracy_at(&unseen, offset).unwrap();
        assert!(
            a.fraction() >= copying + 0.1,
            "offset {offset}: {a:?} against {copying:.3} by copying the centre"
        );
    }
    assert!(trainer.accuracy(&unseen).fraction() >= 0.9);
    let err = trainer.accuracy_at(&unseen, 3).unwrap_err().to_string();
    assert!(err.contains("offset 3"), "{err}");
    // The export is `Wav2Vec2ForCTC`: the centre head only.
    let dir = tempfile::tempdir().unwrap();
    trainer.export(dir.path()).unwrap();
    let exported = TensorFile::open(dir.path().join("model.safetensors")).unwrap();
    assert!(exported.tensors.contains_key("lm_head.weight"));
    assert!(!exported.tensors.keys().any(|k| k.contains("context")));
}

#[test]
fn resumed_training_is_the_uninterrupted_run() {
    let device = Device::flex().autodiff();
    let vocab = PhonemeVocab::from_symbols(["a", "s"]);
    let data = tone_corpus(0..3, &vocab);
    let mut whole = EncoderTrainer::new(small(), run_config(4), vocab.clone(), &device).unwrap();
    let losses: Vec<f64> = (0..4)
        .map(|_| whole.train_step(&data).unwrap().loss)
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("checkpoint.safetensors");
    let mut first = EncoderTrainer::new(small(), run_config(4), vocab.clone(), &device).unwrap();
    for _ in 0..2 {
        first.train_step(&data).unwrap();
    }
    first.save_checkpoint(&ckpt).unwrap();
    let mut resumed = EncoderTrainer::new(small(), run_config(4), vocab, &device).unwrap();
    resumed.resume(&ckpt).unwrap();
    assert_eq!(resumed.step, 2);
    let rest: Vec<f64> = (0..2)
        .map(|_| resumed.train_step(&data).unwrap().loss)
        .collect();
    assert_eq!(rest, losses[2..]);
    // A checkpoint of another vocabulary is refused.
    let other = PhonemeVocab::from_symbols(["a", "s", "z"]);
    let mut wrong = EncoderTrainer::new(small(), run_config(4), other, &device).unwrap();
    let err = wrong.resume(&ckpt).unwrap_err().to_string();
    assert!(err.contains("vocabulary"), "{err}");
}

/// The tensors `trainer` exports.
fn exported(trainer: &EncoderTrainer) -> std::collections::HashMap<String, HostTensor> {
    let dir = tempfile::tempdir().unwrap();
    trainer.export(dir.path()).unwrap();
    TensorFile::open(dir.path().join("model.safetensors"))
        .unwrap()
        .tensors
}

#[test]
fn the_moving_average_is_exported_and_resumed() {
    let device = Device::flex().autodiff();
    let vocab = PhonemeVocab::from_symbols(["a", "s"]);
    let data = tone_corpus(0..3, &vocab);
    let averaged = EncoderTrainingConfig {
        ema_decay: 0.5,
        ..run_config(4)
    };
    // The reference: the last weights after each step of a run without the average, averaged
    // here as e_k = d_k e_(k-1) + (1 - d_k) w_k, d_k = min(0.5, (1 + k) / (10 + k)).
    let mut plain = EncoderTrainer::new(small(), run_config(4), vocab.clone(), &device).unwrap();
    let mut average = exported(&plain);
    let mut plain_losses = Vec::new();
    for k in 1..=4 {
        plain_losses.push(plain.train_step(&data).unwrap().loss);
        let d = 0.5f32.min((1.0 + k as f32) / (10.0 + k as f32));
        for (key, w) in exported(&plain) {
            let e = average.get_mut(&key).unwrap();
            for (e, w) in e.data.iter_mut().zip(&w.data) {
                *e = d * *e + (1.0 - d) * w;
            }
        }
    }
    let mut whole = EncoderTrainer::new(small(), averaged.clone(), vocab.clone(), &device).unwrap();
    let losses: Vec<f64> = (0..4)
        .map(|_| whole.train_step(&data).unwrap().loss)
        .collect();
    assert_eq!(
        losses, plain_losses,
        "the average does not change the training"
    );
    let (ours, last) = (exported(&whole), exported(&plain));
    let key = "encoder.layers.0.feed_forward.intermediate_dense.weight";
    assert!(
        max_diff(&ours[key], &last[key]) > 1e-4,
        "the average is not the last weights"
    );
    for (key, want) in &average {
        // The pos conv's weight_g is recomputed from the averaged kernel, not averaged.
        if !key.ends_with("weight_g") {
            assert!(max_diff(&ours[key], want) <= 1e-6, "{key}");
        }
    }
    // Two steps, a checkpoint, two more: the uninterrupted run's average.
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("checkpoint.safetensors");
    let mut first = EncoderTrainer::new(small(), averaged.clone(), vocab.clone(), &device).unwrap();
    for _ in 0..2 {
        first.train_step(&data).unwrap();
    }
    first.save_checkpoint(&ckpt).unwrap();
    let mut resumed = EncoderTrainer::new(small(), averaged, vocab.clone(), &device).unwrap();
    resumed.resume(&ckpt).unwrap();
    for _ in 0..2 {
        resumed.train_step(&data).unwrap();
    }
    let continued = exported(&resumed);
    for (key, want) in &ours {
        assert!(max_diff(&continued[key], want) == 0.0, "{key}");
    }
    let err = EncoderTrainingConfig {
        ema_decay: 1.0,
        ..run_config(4)
    }
    .validate()
    .unwrap_err();
    assert!(err.contains("ema_decay"), "{err}");
}

#[test]
fn a_warm_restart_is_the_run_continued_to_more_steps() {
    // The schedule: the 8-step cosine up to the restart, the 12-step one after it.
    let config = |steps, warm_restarts| EncoderTrainingConfig {
        warmup_steps: 2,
        warm_restarts,
        ..run_config(steps)
    };
    let restarted = config(12, vec![8]);
    restarted.validate().unwrap();
    for step in 1..=12 {
        let phase = config(if step <= 8 { 8 } else { 12 }, vec![]);
        assert_eq!(
            restarted.learning_rate_at(step),
            phase.learning_rate_at(step),
            "step {step}"
        );
    }
    assert!(restarted.learning_rate_at(9) > 2.0 * restarted.learning_rate_at(8));
    // Training: one run with the restart equals a run of 3 steps continued to 5.
    let device = Device::flex().autodiff();
    let vocab = PhonemeVocab::from_symbols(["a", "s"]);
    let data = tone_corpus(0..3, &vocab);
    let mut whole =
        EncoderTrainer::new(small(), config(5, vec![3]), vocab.clone(), &device).unwrap();
    let losses: Vec<f64> = (0..5)
        .map(|_| whole.train_step(&data).unwrap().loss)
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("checkpoint.safetensors");
    let mut first =
        EncoderTrainer::new(small(), config(3, vec![]), vocab.clone(), &device).unwrap();
    let mut phases: Vec<f64> = (0..3)
        .map(|_| first.train_step(&data).unwrap().loss)
        .collect();
    first.save_checkpoint(&ckpt).unwrap();
    let mut continued = EncoderTrainer::new(small(), config(5, vec![]), vocab, &device).unwrap();
    continued.resume(&ckpt).unwrap();
    phases.extend((0..2).map(|_| continued.train_step(&data).unwrap().loss));
    assert_eq!(losses, phases);
    // Restarts out of order or outside (warmup_steps, steps) are refused, naming the field.
    for bad in [vec![3, 3], vec![5], vec![2]] {
        let err = config(5, bad).validate().unwrap_err();
        assert!(err.contains("warm_restarts"), "{err}");
    }
}

#[test]
fn labels_follow_the_phoneme_at_each_frame_centre() {
    let vocab = PhonemeVocab::from_symbols(["_", "m", "a"]);
    let phonemes = vec![(0, "_".to_string()), (100, "m".into()), (300, "a".into())];
    let u = LabelledUtterance::new(&vec![0.1; 8000], &phonemes, &vocab).unwrap();
    let class = |ms: f64| vocab.symbols[u.label_at(ms * 16.0)].clone();
    assert_eq!(class(0.0), "_");
    assert_eq!(class(99.9), "_");
    assert_eq!(class(100.0), "m");
    assert_eq!(class(299.0), "m");
    assert_eq!(class(312.5), "a");
    assert_eq!(class(1e6), "a", "the last phoneme lasts to the end");
    // Training speech must be in the vocabulary; held-out speech may not be.
    let unknown = vec![(0, "_".to_string()), (200, "x".into())];
    assert!(LabelledUtterance::new(&vec![0.1; 8000], &unknown, &vocab).is_err());
    let held_out = LabelledUtterance::held_out(&vec![0.1; 8000], &unknown, &vocab).unwrap();
    assert_eq!(held_out.label_at(250.0 * 16.0), UNKNOWN_PHONEME);
}

#[test]
fn speed_perturbation_reads_the_source_at_the_scaled_times() {
    // On a ramp, linear interpolation is exact: output sample j is the source at start + j s.
    let vocab = PhonemeVocab::from_symbols(["a"]);
    let ramp: Vec<f32> = (0..4000).map(|i| i as f32).collect();
    let u = LabelledUtterance::new(&ramp, &[(0, "a".to_string())], &vocab).unwrap();
    let (mean, std) = (1999.5f64, (4000.0f64 * 4000.0 - 1.0).sqrt() / 12f64.sqrt());
    for speed in [0.9, 1.0, 1.13] {
        let clip: Vec<f32> = u.resampled(100, speed, 3000).collect();
        for (j, x) in clip.iter().enumerate().step_by(97) {
            let want = ((100.0 + j as f64 * speed) - mean) / std;
            assert!((*x as f64 - want).abs() < 1e-5, "speed {speed}, sample {j}");
        }
    }
}

/// The unseen tones as a telephone line with a noisy room would deliver them.
fn corrupted(utterances: &[LabelledUtterance], seed: u64) -> Vec<LabelledUtterance> {
    let line = Augmentation {
        telephone: 1.0,
        noise: 1.0,
        noise_snr_db: [3.0, 3.0],
        mu_law: 1.0,
        ..Augmentation::default()
    };
    let mut rng = facetalk_tensor::SeededRng::new(seed);
    utterances
        .iter()
        .map(|u| LabelledUtterance {
            input_values: line.apply(&u.input_values, &mut rng),
            phonemes: u.phonemes.clone(),
        })
        .collect()
}

#[test]
fn augmented_training_carries_over_to_a_noisy_telephone_line_and_resumes_exactly() {
    let augmented = EncoderTrainingConfig {
        augmentation: Augmentation {
            telephone: 0.5,
            noise: 0.5,
            noise_snr_db: [0.0, 20.0],
            mu_law: 0.3,
            reverb: 0.3,
            clipping: 0.2,
            ..Augmentation::default()
        },
        ..run_config(80)
    };
    augmented.validate().unwrap();
    let plain = trained_on_tones(run_config(80));
    let trained = trained_on_tones(augmented.clone());
    let vocab = PhonemeVocab::from_symbols(["a", "s"]);
    let unseen = corrupted(&tone_corpus(6..10, &vocab), 9);
    let (p, a) = (plain.accuracy(&unseen), trained.accuracy(&unseen));
    eprintln!(
        "on the corrupted tones: plain {:.3}, augmented {:.3}",
        p.fraction(),
        a.fraction()
    );
    assert!(
        a.fraction() >= 0.85 && a.fraction() >= p.fraction() + 0.05,
        "{p:?} {a:?}"
    );
    // The augmentation draws are seeded by the step: a resumed run is the uninterrupted one.
    let device = Device::flex().autodiff();
    let data = tone_corpus(0..3, &vocab);
    let short = EncoderTrainingConfig {
        steps: 4,
        ..augmented
    };
    let mut whole = EncoderTrainer::new(small(), short.clone(), vocab.clone(), &device).unwrap();
    for _ in 0..4 {
        whole.train_step(&data).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let mut first = EncoderTrainer::new(small(), short.clone(), vocab.clone(), &device).unwrap();
    for _ in 0..2 {
        first.train_step(&data).unwrap();
    }
    first
        .save_checkpoint(&dir.path().join("c.safetensors"))
        .unwrap();
    let mut resumed = EncoderTrainer::new(small(), short, vocab, &device).unwrap();
    resumed.resume(&dir.path().join("c.safetensors")).unwrap();
    for _ in 0..2 {
        resumed.train_step(&data).unwrap();
    }
    assert_eq!(exported(&whole), exported(&resumed));
}
