//! Training data: a TOML manifest of sequences, each an expression-code file with its audio
//! (a WAV, encoded by the caller, or precomputed per-frame features).
//!
//! ```toml
//! # paths are relative to the manifest's folder
//! [[sequence]]
//! codes = "subject01/sentence01.codes.safetensors"   # tensor `expression` [N, d_exp]
//! audio = "subject01/sentence01.wav"
//!
//! [[sequence]]
//! codes = "subject01/sentence02.codes.safetensors"
//! features = "subject01/sentence02.features.safetensors"  # tensor `features` [N, d_audio]
//! validation = true                                      # held out
//! ```

use std::path::{Path, PathBuf};

use facetalk_tensor::{HostTensor, TensorFile};
use serde::Deserialize;

use crate::{DiffusionError, Result};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    pub codes: PathBuf,
    #[serde(default)]
    pub audio: Option<PathBuf>,
    #[serde(default)]
    pub features: Option<PathBuf>,
    #[serde(default)]
    pub validation: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    #[serde(rename = "sequence", default)]
    pub sequences: Vec<ManifestEntry>,
    #[serde(skip)]
    pub path: PathBuf,
}

impl Manifest {
    /// Reads a manifest; relative paths are resolved against its folder, and every entry must
    /// name exactly one of `audio` / `features`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| DiffusionError::io(path, e))?;
        let mut manifest: Manifest =
            toml::from_str(&text).map_err(|e| DiffusionError::Manifest {
                path: path.into(),
                message: e.to_string(),
            })?;
        let base = path.parent().unwrap_or(Path::new(""));
        let resolve = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        for (i, e) in manifest.sequences.iter_mut().enumerate() {
            if e.audio.is_some() == e.features.is_some() {
                return Err(DiffusionError::Manifest {
                    path: path.into(),
                    message: format!(
                        "sequence {} ({}): give exactly one of `audio` and `features`",
                        i + 1,
                        e.codes.display()
                    ),
                });
            }
            e.codes = resolve(&e.codes);
            e.audio = e.audio.as_deref().map(resolve);
            e.features = e.features.as_deref().map(resolve);
        }
        if manifest.sequences.is_empty() {
            return Err(DiffusionError::Manifest {
                path: path.into(),
                message: "no [[sequence]] entries".into(),
            });
        }
        manifest.path = path.to_path_buf();
        Ok(manifest)
    }
}

/// One training sequence: codes [N, d_exp] and audio features [N, d_audio], frame-aligned.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub name: String,
    pub codes: HostTensor,
    pub audio: HostTensor,
}

impl Sequence {
    pub fn frames(&self) -> usize {
        self.codes.shape[0]
    }
}

/// Training and held-out sequences, plus what the codes belong to.
#[derive(Debug, Clone, Default)]
pub struct TrainData {
    pub train: Vec<Sequence>,
    pub validation: Vec<Sequence>,
    /// The head model the codes were fitted with (metadata `model` of the code files).
    pub head_model: Option<String>,
    pub fps: Option<f64>,
    /// The audio encoder the features came from (so sampling can use the same one).
    pub audio_encoder: Option<AudioEncoderId>,
}

/// The audio encoder a model was trained on: its name (a folder, or the bundled demo's) and the
/// SHA-256 of its weights, so that sampling can refuse another encoder's features (they would
/// give motion unrelated to the speech, silently). Models written before the hash have none.
#[derive(Debug, Clone, PartialEq)]
pub struct AudioEncoderId {
    pub name: String,
    pub sha256: Option<String>,
}

/// Reads the per-frame tensor `key` [N, dim] of a safetensors file, naming the file in errors.
pub fn read_matrix(path: &Path, key: &str) -> Result<(HostTensor, TensorFile)> {
    let file = TensorFile::open(path)?;
    let t = file.frames(key)?.clone();
    Ok((t, file))
}

impl TrainData {
    /// Loads every sequence of `manifest`. `features(entry, frames)` returns the audio
    /// features of an entry with `audio`, at exactly `frames` frames (the caller encodes and
    /// caches). Held-out sequences are those marked `validation`, or, when none is, every k-th
    /// with k = round(1 / validation_fraction) (none if the fraction is 0).
    pub fn load(
        manifest: &Manifest,
        validation_fraction: f64,
        features: &mut dyn FnMut(&Path, usize) -> Result<HostTensor>,
    ) -> Result<Self> {
        let mut data = TrainData::default();
        let marked = manifest.sequences.iter().any(|e| e.validation);
        let every = (validation_fraction > 0.0 && manifest.sequences.len() > 1)
            .then(|| (1.0 / validation_fraction).round().max(2.0) as usize);
        for (i, entry) in manifest.sequences.iter().enumerate() {
            let (codes, file) = read_matrix(&entry.codes, "expression")?;
            let frames = codes.shape[0];
            if data.head_model.is_none() {
                data.head_model = file.metadata.get("model").cloned();
            }
            if data.fps.is_none() {
                data.fps = file.metadata.get("fps").and_then(|f| f.parse().ok());
            }
            let audio = match (&entry.features, &entry.audio) {
                (Some(path), _) => {
                    let (f, _) = read_matrix(path, "features")?;
                    if f.shape[0] != frames {
                        return Err(DiffusionError::Shape(format!(
                            "{} has {} frames but its codes {} have {frames}: the alignment mask \
                             needs exactly one feature frame per code frame (re-run `facetalk \
                             features --frames {frames}`)",
                            path.display(),
                            f.shape[0],
                            entry.codes.display()
                        )));
                    }
                    f
                }
                (None, Some(wav)) => features(wav, frames)?,
                (None, None) => unreachable!("checked by Manifest::load"),
            };
            let sequence = Sequence {
                name: entry.codes.display().to_string(),
                codes,
                audio,
            };
            let held_out = if marked {
                entry.validation
            } else {
                every.is_some_and(|k| i % k == k - 1)
            };
            if held_out {
                data.validation.push(sequence);
            } else {
                data.train.push(sequence);
            }
        }
        data.check_dims()?;
        Ok(data)
    }

    /// All sequences share one code and one feature width.
    pub fn check_dims(&self) -> Result<()> {
        let mut all = self.train.iter().chain(&self.validation);
        let Some(first) = all.next() else {
            return Err(DiffusionError::NoData(
                "the manifest lists no sequences".into(),
            ));
        };
        let (dc, da) = (first.codes.shape[1], first.audio.shape[1]);
        for s in std::iter::once(first).chain(all) {
            if s.codes.shape[1] != dc || s.audio.shape[1] != da {
                return Err(DiffusionError::Shape(format!(
                    "{}: codes [{}, {}] and features [{}, {}], but {} has [_, {dc}] and [_, {da}]",
                    s.name,
                    s.codes.shape[0],
                    s.codes.shape[1],
                    s.audio.shape[0],
                    s.audio.shape[1],
                    first.name
                )));
            }
            if s.audio.shape[0] != s.codes.shape[0] {
                return Err(DiffusionError::Shape(format!(
                    "{}: {} feature frames for {} code frames",
                    s.name, s.audio.shape[0], s.codes.shape[0]
                )));
            }
        }
        Ok(())
    }

    pub fn expression_dim(&self) -> usize {
        self.train
            .iter()
            .chain(&self.validation)
            .next()
            .map_or(0, |s| s.codes.shape[1])
    }

    pub fn audio_dim(&self) -> usize {
        self.train
            .iter()
            .chain(&self.validation)
            .next()
            .map_or(0, |s| s.audio.shape[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facetalk_tensor::write_safetensors;

    #[test]
    fn features_must_have_one_frame_per_code_frame() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, key: &str, shape: [usize; 2]| {
            let t = HostTensor::new(shape.to_vec(), vec![0.5; shape[0] * shape[1]]);
            write_safetensors(dir.path().join(name), &[(key, &t)], Default::default()).unwrap();
        };
        write("a.codes.safetensors", "expression", [50, 4]);
        write("a.features.safetensors", "features", [49, 8]);
        let path = dir.path().join("data.toml");
        std::fs::write(
            &path,
            "[[sequence]]\ncodes = \"a.codes.safetensors\"\nfeatures = \"a.features.safetensors\"\n",
        )
        .unwrap();
        let manifest = Manifest::load(&path).unwrap();
        let mut no_audio = |_: &Path, _: usize| -> Result<HostTensor> { unreachable!() };
        let err = TrainData::load(&manifest, 0.1, &mut no_audio)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("a.features.safetensors has 49 frames")
                && err.contains("have 50")
                && err.contains("--frames 50"),
            "{err}"
        );
        write("a.features.safetensors", "features", [50, 8]);
        let data = TrainData::load(&manifest, 0.1, &mut no_audio).unwrap();
        assert_eq!((data.train.len(), data.validation.len()), (1, 0));
        assert_eq!((data.expression_dim(), data.audio_dim()), (4, 8));
    }

    #[test]
    fn manifest_entries_resolve_and_need_one_audio_source() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("data.toml");
        std::fs::write(
            &path,
            "[[sequence]]\ncodes = \"a.safetensors\"\naudio = \"a.wav\"\n\
             [[sequence]]\ncodes = \"/abs/b.safetensors\"\nfeatures = \"b.f.safetensors\"\nvalidation = true\n",
        )
        .unwrap();
        let m = Manifest::load(&path).unwrap();
        assert_eq!(m.sequences[0].codes, dir.path().join("a.safetensors"));
        assert_eq!(
            m.sequences[0].audio.as_deref(),
            Some(dir.path().join("a.wav").as_path())
        );
        assert_eq!(m.sequences[1].codes, PathBuf::from("/abs/b.safetensors"));
        assert!(m.sequences[1].validation);

        std::fs::write(&path, "[[sequence]]\ncodes = \"a.safetensors\"\n").unwrap();
        let err = Manifest::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("exactly one of `audio` and `features`"),
            "{err}"
        );
        std::fs::write(
            &path,
            "[[sequence]]\ncodes = \"a\"\naudio = \"b\"\nspeed = 2\n",
        )
        .unwrap();
        let err = Manifest::load(&path).unwrap_err().to_string();
        assert!(err.contains("data.toml") && err.contains("speed"), "{err}");
    }
}
