//! PyTorch checkpoints (`torch.save`: `.pt`, `.pth`, and the `.tar` names NPHM / DPHM give
//! their zip-pickle files) read without Python, through burn-store's `pytorch-reader`: it
//! parses the pickle with hardened bounds and reads each storage on demand.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, SeekFrom};
use std::path::Path;

use pytorch_reader::{DType, PickleValue, PytorchError, PytorchReader};

use crate::{HostTensor, TensorError};

fn bad(path: &Path, message: impl Into<String>) -> TensorError {
    TensorError::Torch {
        path: path.into(),
        message: message.into(),
    }
}

/// Whether `path` starts like a `torch.save` file (a zip archive, or the pre-1.6 pickle stream),
/// so that a model argument can take either a safetensors file or a checkpoint.
pub fn is_torch_file(path: impl AsRef<Path>) -> bool {
    let mut head = [0u8; 4];
    std::fs::File::open(path.as_ref())
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head == *b"PK\x03\x04" || head[0] == 0x80)
}

/// The entries at the top of a checkpoint's dictionary, each with a short description
/// (`epoch = 6000`, `id_decoder: 246 tensors`), sorted by name.
pub fn top_level_entries(path: impl AsRef<Path>) -> Result<Vec<(String, String)>, TensorError> {
    let path = path.as_ref();
    let root = read(path, |p| PytorchReader::read_pickle_data(p, None))?;
    let PickleValue::Dict(dict) = root else {
        return Err(bad(path, "the checkpoint is not a dictionary"));
    };
    let tensors = read(path, |p| PytorchReader::new(p))?;
    let mut entries: Vec<(String, String)> = dict
        .iter()
        .map(|(key, value)| {
            let prefix = format!("{key}.");
            let n = tensors
                .tensors()
                .keys()
                .filter(|k| *k == key || k.starts_with(&prefix))
                .count();
            let what = match value {
                PickleValue::Int(i) => format!("= {i}"),
                PickleValue::Float(x) => format!("= {x}"),
                PickleValue::String(s) => format!("= {s:?}"),
                _ if n > 0 => format!("{n} tensors"),
                PickleValue::Dict(d) => format!("{} entries, no tensors", d.len()),
                PickleValue::List(l) => format!("{} items, no tensors", l.len()),
                _ => "(other)".into(),
            };
            (key.clone(), what)
        })
        .collect();
    entries.sort();
    Ok(entries)
}

/// Every tensor under `key` of the checkpoint's top-level dictionary (the whole file when
/// `None`), by its dotted state-dict name, converted to f32.
pub fn read_state_dict(
    path: impl AsRef<Path>,
    key: Option<&str>,
) -> Result<BTreeMap<String, HostTensor>, TensorError> {
    let path = path.as_ref();
    let reader = read_with(path, |p| match key {
        Some(key) => PytorchReader::with_top_level_key(p, key),
        None => PytorchReader::new(p),
    })
    .map_err(|e| match e {
        PytorchError::KeyNotFound(_) => {
            let found = top_level_entries(path)
                .map(|e| e.into_iter().map(|(k, _)| k).collect::<Vec<_>>().join(", "))
                .unwrap_or_default();
            bad(
                path,
                format!(
                    "no `{}` in the checkpoint (found: {found})",
                    key.unwrap_or("")
                ),
            )
        }
        other => bad(path, other.to_string()),
    })?;
    let mut out = BTreeMap::new();
    for (name, tensor) in reader.tensors() {
        let bytes = tensor.read().map_err(|e| bad(path, e.to_string()))?;
        let data = to_f32(tensor.dtype(), &bytes);
        out.insert(name.clone(), HostTensor::new(tensor.shape().to_vec(), data));
    }
    Ok(out)
}

fn read<T>(path: &Path, open: impl Fn(&Path) -> Result<T, PytorchError>) -> Result<T, TensorError> {
    read_with(path, open).map_err(|e| bad(path, e.to_string()))
}

/// Opens `path` with `open`; an archive that the zip reader rejects although its central
/// directory is sound is read from a repacked copy. (zip 9 rejects some files torch writes,
/// e.g. every archive whose root folder name has 21 characters, as `checkpoint_epoch_6000`
/// has: the name DPHM gives its checkpoint.)
fn read_with<T>(
    path: &Path,
    open: impl Fn(&Path) -> Result<T, PytorchError>,
) -> Result<T, PytorchError> {
    match open(path) {
        Err(PytorchError::Zip(original)) => match repack(path) {
            Ok(copy) => open(copy.path()),
            Err(_) => Err(PytorchError::Zip(original)),
        },
        other => other,
    }
}

fn u16_at(b: &[u8], i: usize) -> io::Result<u64> {
    b.get(i..i + 2)
        .map(|s| u16::from_le_bytes([s[0], s[1]]) as u64)
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "zip record cut short"))
}

fn u32_at(b: &[u8], i: usize) -> io::Result<u64> {
    b.get(i..i + 4)
        .map(|s| u32::from_le_bytes(s.try_into().expect("4 bytes")) as u64)
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "zip record cut short"))
}

fn u64_at(b: &[u8], i: usize) -> io::Result<u64> {
    b.get(i..i + 8)
        .map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")))
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "zip record cut short"))
}

/// Copies every stored entry of the zip at `path`, found through its central directory
/// (zip64 included), into a fresh archive written by the zip crate itself.
fn repack(path: &Path) -> io::Result<tempfile::NamedTempFile> {
    let invalid = |m: &str| io::Error::new(io::ErrorKind::InvalidData, m.to_string());
    let mut file = File::open(path)?;
    let len = file.metadata()?.len();
    let tail_len = len.min(65_557 + 20);
    let mut tail = vec![0u8; tail_len as usize];
    file.seek(SeekFrom::Start(len - tail_len))?;
    file.read_exact(&mut tail)?;
    let eocd = tail
        .windows(4)
        .rposition(|w| w == b"PK\x05\x06")
        .ok_or_else(|| invalid("no end of central directory"))?;
    let (mut entries, mut cd_offset) = (u16_at(&tail, eocd + 10)?, u32_at(&tail, eocd + 16)?);
    if entries == 0xFFFF || cd_offset == 0xFFFF_FFFF {
        let locator = eocd
            .checked_sub(20)
            .ok_or_else(|| invalid("no zip64 locator"))?;
        if &tail[locator..locator + 4] != b"PK\x06\x07" {
            return Err(invalid("no zip64 locator"));
        }
        let mut record = [0u8; 56];
        file.seek(SeekFrom::Start(u64_at(&tail, locator + 8)?))?;
        file.read_exact(&mut record)?;
        if &record[..4] != b"PK\x06\x06" {
            return Err(invalid("bad zip64 end of central directory"));
        }
        entries = u64_at(&record, 32)?;
        cd_offset = u64_at(&record, 48)?;
    }
    let cd_end = len - tail_len + eocd as u64;
    let cd_len = cd_end
        .checked_sub(cd_offset)
        .ok_or_else(|| invalid("central directory past its end"))?;
    let mut cd = vec![0u8; cd_len as usize];
    file.seek(SeekFrom::Start(cd_offset))?;
    file.read_exact(&mut cd)?;

    let copy = tempfile::NamedTempFile::new()?;
    let mut out = zip::ZipWriter::new(BufWriter::new(copy.reopen()?));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(true);
    let mut at = 0usize;
    for _ in 0..entries {
        if cd.get(at..at + 4) != Some(&b"PK\x01\x02"[..]) {
            return Err(invalid("bad central directory entry"));
        }
        let (method, mut size) = (u16_at(&cd, at + 10)?, u32_at(&cd, at + 20)?);
        let (name_len, extra_len, comment_len) = (
            u16_at(&cd, at + 28)? as usize,
            u16_at(&cd, at + 30)? as usize,
            u16_at(&cd, at + 32)? as usize,
        );
        let mut offset = u32_at(&cd, at + 42)?;
        let name = cd
            .get(at + 46..at + 46 + name_len)
            .ok_or_else(|| invalid("entry name cut short"))?;
        let name = String::from_utf8_lossy(name).into_owned();
        // Zip64 sizes and offsets, in the order the 0xFFFFFFFF fields appear.
        let mut extra = at + 46 + name_len;
        let extra_end = extra + extra_len;
        while extra + 4 <= extra_end {
            let (id, n) = (u16_at(&cd, extra)?, u16_at(&cd, extra + 2)? as usize);
            if id == 1 {
                let mut field = extra + 4;
                if u32_at(&cd, at + 24)? == 0xFFFF_FFFF {
                    field += 8;
                }
                if size == 0xFFFF_FFFF {
                    size = u64_at(&cd, field)?;
                    field += 8;
                }
                if offset == 0xFFFF_FFFF {
                    offset = u64_at(&cd, field)?;
                }
            }
            extra += 4 + n;
        }
        if method != 0 {
            return Err(invalid("compressed entries are not repacked"));
        }
        let mut local = [0u8; 30];
        file.seek(SeekFrom::Start(offset))?;
        file.read_exact(&mut local)?;
        if &local[..4] != b"PK\x03\x04" {
            return Err(invalid("bad local header"));
        }
        let skip = u16_at(&local, 26)? + u16_at(&local, 28)?;
        file.seek(SeekFrom::Start(offset + 30 + skip))?;
        out.start_file(name, options).map_err(io::Error::other)?;
        let copied = io::copy(&mut (&mut file).take(size), &mut out)?;
        if copied != size {
            return Err(invalid("entry cut short"));
        }
        at = extra_end + comment_len;
    }
    out.finish()
        .map_err(io::Error::other)?
        .into_inner()
        .map_err(|e| e.into_error())?;
    Ok(copy)
}

/// Native-endian elements (what `Tensor::read` returns) as f32.
fn to_f32(dtype: DType, b: &[u8]) -> Vec<f32> {
    fn each<const N: usize>(b: &[u8], f: impl Fn([u8; N]) -> f32) -> Vec<f32> {
        b.chunks_exact(N)
            .map(|c| f(c.try_into().expect("chunk of N")))
            .collect()
    }
    match dtype {
        DType::F64 => each(b, |c| f64::from_ne_bytes(c) as f32),
        DType::F32 => each(b, f32::from_ne_bytes),
        DType::F16 => each(b, |c| half::f16::from_ne_bytes(c).to_f32()),
        DType::BF16 => each(b, |c| half::bf16::from_ne_bytes(c).to_f32()),
        DType::I64 => each(b, |c| i64::from_ne_bytes(c) as f32),
        DType::I32 => each(b, |c| i32::from_ne_bytes(c) as f32),
        DType::I16 => each(b, |c| i16::from_ne_bytes(c) as f32),
        DType::U64 => each(b, |c| u64::from_ne_bytes(c) as f32),
        DType::U32 => each(b, |c| u32::from_ne_bytes(c) as f32),
        DType::U16 => each(b, |c| u16::from_ne_bytes(c) as f32),
        DType::I8 => each(b, |[c]| c as i8 as f32),
        DType::U8 | DType::Bool => each(b, |[c]| c as f32),
    }
}
