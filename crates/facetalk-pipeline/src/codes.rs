//! Code files, read and written here alone:
//! - one latent code (an identity, an expression) as `.bin` (raw little-endian f32), `.npy` or
//!   `.safetensors` (tensor `identity` / `expression`): [`read_code`];
//! - an expression sequence, `.safetensors` with tensor `expression` [frames, d_exp] and its
//!   provenance as metadata (docs/formats.md): [`ExpressionSequence`].

use std::collections::BTreeMap;
use std::path::Path;

use facetalk_tensor::{HostTensor, TensorError, TensorFile, read_npy, write_safetensors};

/// Which code a file holds: names the safetensors tensor and the errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodeKind {
    Identity,
    Expression,
}

impl CodeKind {
    pub fn tensor_name(self) -> &'static str {
        match self {
            Self::Identity => "identity",
            Self::Expression => "expression",
        }
    }
}

/// Reads one latent code of exactly `len` values. Shapes `[len]` and `[1, len]` are accepted.
pub fn read_code(
    path: impl AsRef<Path>,
    kind: CodeKind,
    len: usize,
) -> Result<Vec<f32>, TensorError> {
    let path = path.as_ref();
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let t = match ext {
        "npy" => read_npy(path)?,
        "safetensors" => {
            let file = TensorFile::open(path)?;
            let name = kind.tensor_name();
            file.tensors
                .get(name)
                .cloned()
                .ok_or_else(|| TensorError::MissingTensor {
                    path: path.into(),
                    key: name.into(),
                })?
        }
        _ => {
            let bytes = std::fs::read(path).map_err(|e| TensorError::io(path, e))?;
            if bytes.len() % 4 != 0 {
                return Err(TensorError::Code {
                    path: path.into(),
                    message: format!("{} bytes is not a whole number of f32 values", bytes.len()),
                });
            }
            let data: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            HostTensor::new(vec![data.len()], data)
        }
    };
    let found = t.data.len();
    let shape_ok = matches!(t.shape.as_slice(), [n] if *n == len)
        || matches!(t.shape.as_slice(), [1, n] if *n == len);
    if !shape_ok {
        return Err(TensorError::Code {
            path: path.into(),
            message: format!(
                "{} code has shape {:?} ({found} values); the model expects {len} values",
                kind.tensor_name(),
                t.shape
            ),
        });
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        return Err(TensorError::Code {
            path: path.into(),
            message: format!("value {i} is not finite ({})", t.data[i]),
        });
    }
    Ok(t.data)
}

/// Writes one latent code as `.bin` (raw little-endian f32, what [`read_code`] and every `--id`
/// read), atomically.
pub fn write_code(path: impl AsRef<Path>, code: &[f32]) -> Result<(), TensorError> {
    let bytes: Vec<u8> = code.iter().flat_map(|v| v.to_le_bytes()).collect();
    facetalk_tensor::atomic_write(path, |w| std::io::Write::write_all(w, &bytes))
}

/// The codes file of an animation folder.
pub const CODES_FILE: &str = "codes.safetensors";

/// An expression-code sequence with the frame rate it plays at and its provenance.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpressionSequence {
    /// [frames, d_exp].
    pub codes: HostTensor,
    pub fps: f64,
    /// Provenance (source, model, sampler settings, producer), as written.
    pub metadata: BTreeMap<String, String>,
}

/// The rate of a sequence whose file records none: the paper's 24 fps.
pub const DEFAULT_FPS: f64 = 24.0;

impl ExpressionSequence {
    /// Reads tensor `expression` (at least one frame, every value finite) and its metadata;
    /// `fps` from the metadata, [`DEFAULT_FPS`] where it is missing or not a positive number.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, TensorError> {
        let file = TensorFile::open(path)?;
        let codes = file.frames(CodeKind::Expression.tensor_name())?.clone();
        let fps = file
            .metadata
            .get("fps")
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|f| f.is_finite() && *f > 0.0)
            .unwrap_or(DEFAULT_FPS);
        Ok(Self {
            codes,
            fps,
            metadata: file.metadata.into_iter().collect(),
        })
    }

    /// Writes the sequence atomically; `fps` is recorded beside `metadata`, and `frames` (the
    /// count) where the metadata does not say which frames they are (`fit`'s frame numbers).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), TensorError> {
        let mut metadata = self.metadata.clone();
        metadata.insert("fps".into(), self.fps.to_string());
        metadata
            .entry("frames".into())
            .or_insert_with(|| self.frames().to_string());
        write_safetensors(
            path,
            &[(CodeKind::Expression.tensor_name(), &self.codes)],
            metadata,
        )
    }

    pub fn frames(&self) -> usize {
        self.codes.shape[0]
    }

    /// The code of frame `f`.
    pub fn frame(&self, f: usize) -> &[f32] {
        let d = self.codes.shape[1];
        &self.codes.data[f * d..(f + 1) * d]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facetalk_tensor::write_npy;

    #[test]
    fn every_format_reads_and_wrong_lengths_name_both_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let code = vec![0.25f32, -1.0, 3.0];
        let bin = dir.path().join("c.bin");
        std::fs::write(
            &bin,
            code.iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<_>>(),
        )
        .unwrap();
        let npy = dir.path().join("c.npy");
        write_npy(&npy, &HostTensor::new(vec![1, 3], code.clone())).unwrap();
        let st = dir.path().join("c.safetensors");
        write_safetensors(
            &st,
            &[("identity", &HostTensor::new(vec![3], code.clone()))],
            BTreeMap::new(),
        )
        .unwrap();
        for p in [&bin, &npy, &st] {
            assert_eq!(read_code(p, CodeKind::Identity, 3).unwrap(), code);
        }
        let e = read_code(&bin, CodeKind::Identity, 1344)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.bin") && e.contains("1344") && e.contains("3 values"),
            "{e}"
        );
        let e = read_code(&st, CodeKind::Expression, 3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no tensor `expression`"), "{e}");
        std::fs::write(&bin, [0u8; 5]).unwrap();
        assert!(read_code(&bin, CodeKind::Identity, 1).is_err());
    }

    #[test]
    fn a_sequence_reads_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("codes.safetensors");
        let seq = ExpressionSequence {
            codes: HostTensor::new(vec![2, 3], vec![0.5, -1.0, 2.0, 0.0, 0.25, -0.125]),
            fps: 25.0,
            metadata: BTreeMap::from([("source".to_string(), "a.wav".to_string())]),
        };
        seq.write(&path).unwrap();
        let read = ExpressionSequence::read(&path).unwrap();
        assert_eq!(read.codes, seq.codes);
        assert_eq!(read.fps, 25.0);
        assert_eq!(read.frame(1), &[0.0, 0.25, -0.125]);
        assert_eq!(read.metadata["source"], "a.wav");
        assert_eq!(read.metadata["frames"], "2");

        // A file without a usable rate plays at 24 fps.
        let bare = dir.path().join("bare.safetensors");
        write_safetensors(&bare, &[("expression", &seq.codes)], BTreeMap::new()).unwrap();
        assert_eq!(ExpressionSequence::read(&bare).unwrap().fps, DEFAULT_FPS);
        let e = ExpressionSequence::read(dir.path().join("missing.safetensors")).unwrap_err();
        assert!(e.to_string().contains("missing.safetensors"), "{e}");
    }
}
