//! NumPy `.npy` files (format 1.0 / 2.0 / 3.0), little-endian float arrays in C order.

use std::io::Write;
use std::path::Path;

use crate::{HostTensor, TensorError, atomic_write};

fn bad(path: &Path, message: impl Into<String>) -> TensorError {
    TensorError::Npy {
        path: path.into(),
        message: message.into(),
    }
}

/// Reads a float32 or float64 `.npy` array (converted to f32).
pub fn read_npy(path: impl AsRef<Path>) -> Result<HostTensor, TensorError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| TensorError::io(path, e))?;
    parse_npy(&bytes, path)
}

/// Parses `.npy` bytes; `path` names the source in errors.
pub fn parse_npy(bytes: &[u8], path: &Path) -> Result<HostTensor, TensorError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad(path, "not a .npy file (bad magic)"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(path, format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| bad(path, "truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad(path, "header is not text"))?;
    let field = |name: &str| -> Option<&str> {
        let i = header.find(&format!("'{name}'"))? + name.len() + 2;
        Some(header[i..].trim_start().strip_prefix(':')?.trim_start())
    };
    let descr = field("descr")
        .and_then(|s| s.strip_prefix('\''))
        .and_then(|s| s.split('\'').next())
        .ok_or_else(|| bad(path, "header has no descr"))?;
    if field("fortran_order").is_some_and(|s| s.starts_with("True")) {
        return Err(bad(
            path,
            "Fortran-order arrays are not supported (save in C order)",
        ));
    }
    let shape_text = field("shape")
        .and_then(|s| s.strip_prefix('('))
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(path, "header has no shape"))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| bad(path, format!("bad shape ({shape_text})")))?;
    // Checked: a header may claim more than fits in memory.
    let numel = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| bad(path, format!("shape ({shape_text}) is too large")))?;
    let body = &bytes[start + header_len..];
    let width = match descr {
        "<f4" => 4,
        "<f8" => 8,
        other => {
            return Err(bad(
                path,
                format!("dtype {other} is not supported (float32 or float64)"),
            ));
        }
    };
    if numel
        .checked_mul(width)
        .is_none_or(|need| body.len() < need)
    {
        return Err(bad(
            path,
            format!(
                "truncated data: {} bytes for {numel} values of {width} bytes",
                body.len()
            ),
        ));
    }
    let data = if width == 4 {
        body.chunks_exact(4)
            .take(numel)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else {
        body.chunks_exact(8)
            .take(numel)
            .map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")) as f32)
            .collect()
    };
    Ok(HostTensor::new(shape, data))
}

/// Writes a float32 `.npy` file atomically.
pub fn write_npy(path: impl AsRef<Path>, t: &HostTensor) -> Result<(), TensorError> {
    let shape = match t.shape.as_slice() {
        [n] => format!("({n},)"),
        dims => format!(
            "({})",
            dims.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    // Pad so that the data starts on a 64-byte boundary, header ending in '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    atomic_write(path, |w| {
        w.write_all(b"\x93NUMPY\x01\x00")?;
        w.write_all(&(header.len() as u16).to_le_bytes())?;
        w.write_all(header.as_bytes())?;
        for v in &t.data {
            w.write_all(&v.to_le_bytes())?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let t = HostTensor::new(vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5]);
        write_npy(&p, &t).unwrap();
        assert_eq!(read_npy(&p).unwrap(), t);
        let v = HostTensor::new(vec![4], vec![0.5; 4]);
        write_npy(&p, &v).unwrap();
        assert_eq!(read_npy(&p).unwrap(), v);

        // float64, as numpy writes it.
        let mut f64_file = b"\x93NUMPY\x01\x00".to_vec();
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }          \n";
        f64_file.extend((header.len() as u16).to_le_bytes());
        f64_file.extend(header.as_bytes());
        f64_file.extend(1.5f64.to_le_bytes());
        f64_file.extend((-2.0f64).to_le_bytes());
        assert_eq!(parse_npy(&f64_file, &p).unwrap().data, vec![1.5, -2.0]);
        let e = parse_npy(&f64_file[..f64_file.len() - 3], &p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        let e = parse_npy(b"hello world, not numpy", &p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.npy") && e.contains("magic"), "{e}");
    }
}
