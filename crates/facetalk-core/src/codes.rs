//! Latent code files: identity and expression codes as `.bin` (raw little-endian f32), `.npy`
//! or `.safetensors` (tensor `identity` / `expression`).

use std::path::Path;

use crate::{CoreError, HostTensor, TensorFile, npy::read_npy};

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
) -> Result<Vec<f32>, CoreError> {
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
                .ok_or_else(|| CoreError::MissingTensor {
                    path: path.into(),
                    key: name.into(),
                })?
        }
        _ => {
            let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
            if bytes.len() % 4 != 0 {
                return Err(CoreError::Code {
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
        return Err(CoreError::Code {
            path: path.into(),
            message: format!(
                "{} code has shape {:?} ({found} values); the model expects {len} values",
                kind.tensor_name(),
                t.shape
            ),
        });
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        return Err(CoreError::Code {
            path: path.into(),
            message: format!("value {i} is not finite ({})", t.data[i]),
        });
    }
    Ok(t.data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{npy::write_npy, write_safetensors};
    use std::collections::BTreeMap;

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
}
