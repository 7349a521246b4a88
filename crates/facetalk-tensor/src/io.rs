//! Tensor files (safetensors) and atomic output.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use burn::prelude::*;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::TensorError;

/// A float32 tensor held on the host: what every file reader returns and every writer takes.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl HostTensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self { shape, data }
    }

    /// ||self - reference|| / ||reference|| over every value (same shape), in f64.
    pub fn relative_rms(&self, reference: &HostTensor) -> f64 {
        assert_eq!(self.shape, reference.shape, "relative_rms: shapes");
        let (mut diff, mut norm) = (0.0f64, 0.0f64);
        for (a, b) in self.data.iter().zip(&reference.data) {
            diff += (*a as f64 - *b as f64).powi(2);
            norm += (*b as f64).powi(2);
        }
        (diff / norm).sqrt()
    }

    /// Copies a Burn tensor to the host.
    pub fn from_tensor<const D: usize>(t: Tensor<D>) -> Self {
        let shape = t.dims().to_vec();
        let data = t
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("tensor converted to f32 just above");
        Self { shape, data }
    }

    /// Uploads to `device` as a rank-`D` tensor; `None` when the rank differs.
    pub fn to_tensor<const D: usize>(&self, device: &Device) -> Option<Tensor<D>> {
        let shape: [usize; D] = self.shape.clone().try_into().ok()?;
        Some(Tensor::from_data(
            TensorData::new(self.data.clone(), shape),
            device,
        ))
    }
}

/// Every tensor of a safetensors file, converted to f32, plus the file's metadata.
#[derive(Debug)]
pub struct TensorFile {
    pub path: PathBuf,
    pub tensors: HashMap<String, HostTensor>,
    pub metadata: HashMap<String, String>,
}

impl TensorFile {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, TensorError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| TensorError::io(path, e))?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses safetensors bytes; `path` names the source in errors.
    pub fn from_bytes(bytes: &[u8], path: impl Into<PathBuf>) -> Result<Self, TensorError> {
        let path = path.into();
        let st_err = |e: safetensors::SafeTensorError| TensorError::Safetensors {
            path: path.clone(),
            message: e.to_string(),
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(st_err)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let st = SafeTensors::deserialize(bytes).map_err(st_err)?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let data = decode_floats(&view).ok_or_else(|| TensorError::Dtype {
                path: path.clone(),
                key: name.clone(),
                dtype: format!("{:?}", view.dtype()),
            })?;
            tensors.insert(name, HostTensor::new(view.shape().to_vec(), data));
        }
        Ok(Self {
            path,
            tensors,
            metadata,
        })
    }

    /// The tensor `key`, which must exist.
    pub fn tensor(&self, key: &str) -> Result<&HostTensor, TensorError> {
        self.tensors
            .get(key)
            .ok_or_else(|| TensorError::MissingTensor {
                path: self.path.clone(),
                key: key.into(),
            })
    }

    /// The per-frame sequence `key` [frames, dim] (expression codes, audio features): at
    /// least one frame, every value finite.
    pub fn frames(&self, key: &str) -> Result<&HostTensor, TensorError> {
        let t = self.tensor(key)?;
        if t.shape.len() != 2 || t.shape[0] == 0 {
            return Err(TensorError::Shape {
                path: self.path.clone(),
                key: key.into(),
                expected: "[frames, dim] with at least one frame".into(),
                found: t.shape.clone(),
            });
        }
        if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(TensorError::NotFinite {
                path: self.path.clone(),
                key: key.into(),
                index,
            });
        }
        Ok(t)
    }

    /// The tensor `key`, which must exist and have exactly `shape`.
    pub fn get(&self, key: &str, shape: &[usize]) -> Result<&HostTensor, TensorError> {
        let t = self.tensor(key)?;
        if t.shape != shape {
            return Err(TensorError::Shape {
                path: self.path.clone(),
                key: key.into(),
                expected: format!("{shape:?}"),
                found: t.shape.clone(),
            });
        }
        Ok(t)
    }
}

fn decode_floats(view: &TensorView<'_>) -> Option<Vec<f32>> {
    let b = view.data();
    let out = match view.dtype() {
        Dtype::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F64 => b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")) as f32)
            .collect(),
        Dtype::F16 => b
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::BF16 => b
            .chunks_exact(2)
            .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        _ => return None,
    };
    Some(out)
}

/// Writes `path` atomically: the content goes to a temporary file in the same folder, which is
/// renamed over `path` only once complete. An interrupted or failed write leaves no partial file.
pub fn atomic_write(
    path: impl AsRef<Path>,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), TensorError> {
    let path = path.as_ref();
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| {
            TensorError::io(
                path,
                std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"),
            )
        })?
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        // The data (and the size needed to read it back) reach the disk before the rename makes
        // the file visible; a power cut cannot leave a complete-looking name with torn content.
        file.sync_data()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        TensorError::io(path, e)
    })
}

/// Writes named f32 tensors and string metadata as one safetensors file, atomically.
pub fn write_safetensors(
    path: impl AsRef<Path>,
    tensors: &[(&str, &HostTensor)],
    metadata: BTreeMap<String, String>,
) -> Result<(), TensorError> {
    let path = path.as_ref();
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(name, t)| {
            let raw = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (name.to_string(), raw, t.shape.clone())
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(name, raw, shape)| {
            TensorView::new(Dtype::F32, shape.clone(), raw).map(|v| (name.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TensorError::Safetensors {
            path: path.into(),
            message: e.to_string(),
        })?;
    let unordered: HashMap<String, String> = metadata.clone().into_iter().collect();
    let serialized =
        safetensors::serialize(views, Some(unordered)).map_err(|e| TensorError::Safetensors {
            path: path.into(),
            message: e.to_string(),
        })?;
    let serialized = with_sorted_metadata(serialized, &metadata);
    atomic_write(path, |w| w.write_all(&serialized))
}

/// `serialized` with its header's `__metadata__` in key order: safetensors writes it from a
/// `HashMap`, in another order every run, and the same inputs must give the same bytes.
fn with_sorted_metadata(serialized: Vec<u8>, metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let n = u64::from_le_bytes(serialized[..8].try_into().expect("8-byte length")) as usize;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&serialized[8..8 + n]).expect("safetensors wrote JSON");
    let sorted: serde_json::Map<String, serde_json::Value> = metadata
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
        .collect();
    header.insert("__metadata__".into(), serde_json::Value::Object(sorted));
    let mut json = serde_json::to_vec(&header).expect("a JSON map serialises");
    // The header is padded with spaces to a multiple of 8 bytes, as safetensors pads it.
    json.resize(json.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + json.len() + serialized.len() - 8 - n);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&serialized[8 + n..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_tensors_and_metadata_give_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let t = HostTensor::new(vec![2], vec![1.0, 2.0]);
        let metadata: BTreeMap<String, String> = (0..12)
            .map(|i| (format!("key{i}"), format!("value {i}")))
            .collect();
        let write = |name: &str| {
            let path = dir.path().join(name);
            write_safetensors(&path, &[("a", &t), ("b", &t)], metadata.clone()).unwrap();
            std::fs::read(path).unwrap()
        };
        let first = write("1.safetensors");
        // A HashMap's order changes between maps of the same keys: ten writes, one result.
        for k in 2..12 {
            assert_eq!(write(&format!("{k}.safetensors")), first);
        }
        let file = TensorFile::open(dir.path().join("1.safetensors")).unwrap();
        assert_eq!(file.metadata, metadata.into_iter().collect());
        assert_eq!(file.tensors["b"].data, [1.0, 2.0]);
    }

    #[test]
    fn safetensors_round_trip_keeps_values_and_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.safetensors");
        let t = HostTensor::new(vec![2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-7, 6.0]);
        let meta = BTreeMap::from([("fps".to_string(), "24".to_string())]);
        write_safetensors(&path, &[("features", &t)], meta).unwrap();
        let f = TensorFile::open(&path).unwrap();
        assert_eq!(f.get("features", &[2, 3]).unwrap(), &t);
        assert_eq!(f.metadata.get("fps").map(String::as_str), Some("24"));
        // Only the final file is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn wrong_shape_and_missing_key_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.safetensors");
        let t = HostTensor::new(vec![4], vec![0.0; 4]);
        write_safetensors(&path, &[("a", &t)], BTreeMap::new()).unwrap();
        let f = TensorFile::open(&path).unwrap();
        let e = f.get("a", &[2, 2]).unwrap_err().to_string();
        assert!(
            e.contains("`a`") && e.contains("[4]") && e.contains("[2, 2]"),
            "{e}"
        );
        let e = f.get("b", &[4]).unwrap_err().to_string();
        assert!(e.contains("no tensor `b`"), "{e}");
    }

    #[test]
    fn failed_atomic_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let r = atomic_write(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("interrupted"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn garbage_is_a_safetensors_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.safetensors");
        std::fs::write(&path, b"definitely not safetensors").unwrap();
        let e = TensorFile::open(&path).unwrap_err();
        assert!(matches!(e, TensorError::Safetensors { .. }), "{e}");
    }
}
