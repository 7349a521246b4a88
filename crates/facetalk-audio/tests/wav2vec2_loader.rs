//! Checkpoint loading: prefixes, ignored heads, and the one error listing every bad key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use facetalk_audio::wav2vec2::{Wav2Vec2Config, loader};
use facetalk_audio::{AudioError, FrameRate, Wav2Vec2, Waveform, WindowConfig};
use facetalk_tensor::{HostTensor, TensorError, TensorFile, write_safetensors};

fn tiny() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/wav2vec2/tiny")
}

/// A copy of the tiny checkpoint with its tensors edited by `edit`.
fn edited(dir: &Path, edit: impl FnOnce(&mut BTreeMap<String, HostTensor>)) -> PathBuf {
    let file = TensorFile::open(tiny().join("model.safetensors")).unwrap();
    let mut tensors: BTreeMap<String, HostTensor> = file.tensors.into_iter().collect();
    edit(&mut tensors);
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    write_safetensors(dir.join("model.safetensors"), &named, BTreeMap::new()).unwrap();
    std::fs::copy(tiny().join("config.json"), dir.join("config.json")).unwrap();
    dir.to_path_buf()
}

fn encode(dir: &Path) -> HostTensor {
    let wav = Waveform {
        samples: (0..8000).map(|i| (i as f32 * 0.05).sin()).collect(),
        sample_rate: 16_000,
    };
    Wav2Vec2::load(dir, &Device::flex())
        .unwrap()
        .encode(&wav, FrameRate::Fps(24.0), &WindowConfig::default())
        .unwrap()
}

#[test]
fn ctc_checkpoint_prefix_and_heads_are_handled() {
    let dir = tempfile::tempdir().unwrap();
    let ctc = edited(dir.path(), |t| {
        let renamed: BTreeMap<_, _> = std::mem::take(t)
            .into_iter()
            .map(|(k, v)| (format!("wav2vec2.{k}"), v))
            .collect();
        *t = renamed;
        t.insert(
            "lm_head.weight".into(),
            HostTensor::new(vec![32, 32], vec![0.0; 1024]),
        );
        t.insert(
            "lm_head.bias".into(),
            HostTensor::new(vec![32], vec![0.0; 32]),
        );
        t.insert(
            "quantizer.codevectors".into(),
            HostTensor::new(vec![1, 4, 2], vec![0.0; 8]),
        );
    });
    assert_eq!(encode(&ctc), encode(&tiny()));
}

#[test]
fn every_bad_key_is_listed_with_expected_and_found_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let broken = edited(dir.path(), |t| {
        t.remove("encoder.layers.1.attention.k_proj.weight");
        t.insert(
            "feature_projection.projection.weight".into(),
            HostTensor::new(vec![16, 32], vec![0.0; 512]),
        );
        t.insert(
            "encoder.layers.2.attention.q_proj.weight".into(),
            HostTensor::new(vec![32, 32], vec![0.0; 1024]),
        );
    });
    let err = Wav2Vec2::load(&broken, &Device::flex()).unwrap_err();
    let AudioError::Tensor(TensorError::Weights { problems, .. }) = &err else {
        panic!("expected a weights error, got {err}")
    };
    assert_eq!(problems.len(), 3, "{problems:#?}");
    let text = err.to_string();
    for needle in [
        "encoder.layers.1.attention.k_proj.weight: missing (expected shape [32, 32])",
        "feature_projection.projection.weight: expected shape [32, 16], found [16, 32]",
        "encoder.layers.2.attention.q_proj.weight: unexpected",
        "model.safetensors",
    ] {
        assert!(text.contains(needle), "missing `{needle}` in:\n{text}");
    }
}

#[test]
fn bad_config_and_missing_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let e = Wav2Vec2::load(dir.path(), &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.json"), "{e}");
    std::fs::write(dir.path().join("config.json"), "{\"hidden_size\": \"big\"}").unwrap();
    let e = Wav2Vec2::load(dir.path(), &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.json") && e.contains("invalid"), "{e}");
    std::fs::copy(tiny().join("config.json"), dir.path().join("config.json")).unwrap();
    let e = Wav2Vec2::load(dir.path(), &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(e.contains("model.safetensors"), "{e}");
}

#[test]
fn random_weights_round_trip_through_the_hub_layout() {
    let config = Wav2Vec2Config {
        hidden_size: 32,
        num_hidden_layers: 1,
        num_attention_heads: 2,
        intermediate_size: 48,
        conv_dim: vec![8; 7],
        num_conv_pos_embedding_groups: 4,
        num_conv_pos_embeddings: 16,
        ..Wav2Vec2Config::base()
    };
    let dev = Device::flex();
    let (model, tensors) = loader::random(&config, 5, &dev);
    let total: usize = tensors.values().map(|t| t.data.len()).sum();
    // The stored weight-norm pair (g: k values, v: the kernel) has k more values than the
    // folded kernel that num_params counts.
    assert_eq!(total, config.num_params() + config.num_conv_pos_embeddings);
    let dir = tempfile::tempdir().unwrap();
    loader::save_hf(dir.path(), &config, &tensors).unwrap();
    let direct = Wav2Vec2::new(config, model, &dev);
    let wav = Waveform {
        samples: (0..12000).map(|i| (i as f32 * 0.01).sin()).collect(),
        sample_rate: 16_000,
    };
    let a = direct
        .encode(&wav, FrameRate::Native, &WindowConfig::default())
        .unwrap();
    let b = encode_with(dir.path(), &wav);
    assert_eq!(a, b);
}

fn encode_with(dir: &Path, wav: &Waveform) -> HostTensor {
    Wav2Vec2::load(dir, &Device::flex())
        .unwrap()
        .encode(wav, FrameRate::Native, &WindowConfig::default())
        .unwrap()
}

#[test]
fn base_config_has_the_published_parameter_count() {
    // facebook/wav2vec2-base Wav2Vec2Model: 94,371,712 parameters including the 768-value
    // masked_spec_embed (training only) and counting the weight-norm pair g (128) + v.
    let c = Wav2Vec2Config::base();
    assert_eq!(c.num_params() + 768 + 128, 94_371_712);
}

#[test]
fn shipped_audio_config_is_the_default() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/audio.toml");
    let config: facetalk_audio::AudioConfig = facetalk_tensor::load_toml(&path).unwrap();
    assert_eq!(config, facetalk_audio::AudioConfig::default());
    let dir = tempfile::tempdir().unwrap();
    let typo = dir.path().join("audio.toml");
    std::fs::write(&typo, "fsp = 30.0\n").unwrap();
    let e = facetalk_tensor::load_toml::<facetalk_audio::AudioConfig>(&typo)
        .unwrap_err()
        .to_string();
    assert!(e.contains("audio.toml") && e.contains("fsp"), "{e}");
}
