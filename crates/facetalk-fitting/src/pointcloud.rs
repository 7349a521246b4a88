//! Per-frame point clouds: `.ply` (ascii, binary little- and big-endian; x/y/z float or double,
//! other properties and elements ignored) and `.npy` ([K, 3] or [K, 6] f32 / f64, xyz first).

use std::path::{Path, PathBuf};

use facetalk_tensor::read_npy;
use serde::{Deserialize, Serialize};

use crate::FitError;

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame number in the file name.
    pub number: u64,
    pub path: PathBuf,
    pub points: Vec<[f32; 3]>,
}

/// p' = scale * R p + t: e.g. metres to NPHM units (scale 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Similarity {
    pub scale: f32,
    /// Row-major rotation.
    pub rotation: [[f32; 3]; 3],
    pub translation: [f32; 3],
}

impl Default for Similarity {
    fn default() -> Self {
        Self {
            scale: 1.0,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.0; 3],
        }
    }
}

impl Similarity {
    /// Reads a `.toml` or `.json` file; the rotation must be orthonormal (to 1e-4) with det +1.
    pub fn load(path: &Path) -> Result<Self, FitError> {
        let text = std::fs::read_to_string(path).map_err(|source| FitError::Io {
            path: path.into(),
            source,
        })?;
        let bad = |message: String| FitError::Transform {
            path: path.into(),
            message,
        };
        let t: Self = match path.extension().and_then(|e| e.to_str()) {
            Some("json") => serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?,
            _ => toml::from_str(&text).map_err(|e| bad(e.to_string()))?,
        };
        if !(t.scale.is_finite() && t.scale > 0.0) {
            return Err(bad(format!("scale must be positive, got {}", t.scale)));
        }
        let r = t.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-4 {
                    return Err(bad("rotation is not orthonormal".into()));
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det < 0.0 {
            return Err(bad("rotation is a reflection (determinant -1)".into()));
        }
        Ok(t)
    }

    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| {
            self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i]
        })
    }
}

/// The frame number in a file name: its last run of digits (`frame_00012.ply` -> 12).
fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem
        .chars()
        .rev()
        .skip_while(|c| !c.is_ascii_digit())
        .take_while(|c| c.is_ascii_digit())
        .collect();
    digits.chars().rev().collect::<String>().parse().ok()
}

/// Reads every `.ply` / `.npy` frame of `dir`, ordered by frame number, transformed by
/// `transform`. Non-finite points are dropped with a warning; a frame with none left is an error.
pub fn read_sequence(dir: &Path, transform: Option<&Similarity>) -> Result<Vec<Frame>, FitError> {
    let entries = std::fs::read_dir(dir).map_err(|source| FitError::Io {
        path: dir.into(),
        source,
    })?;
    let mut files: Vec<(u64, PathBuf)> = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|source| FitError::Io {
                path: dir.into(),
                source,
            })?
            .path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if matches!(ext.as_deref(), Some("ply" | "npy"))
            && let Some(n) = frame_number(&path)
        {
            files.push((n, path));
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(FitError::EmptySequence { path: dir.into() });
    }
    if let Some(w) = files.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(FitError::DuplicateFrame {
            path: dir.into(),
            a: w[0].1.display().to_string(),
            b: w[1].1.display().to_string(),
            number: w[0].0,
        });
    }
    files
        .into_iter()
        .map(|(number, path)| {
            let mut points = read_frame(&path)?;
            if let Some(t) = transform {
                points.iter_mut().for_each(|p| *p = t.apply(*p));
            }
            Ok(Frame {
                number,
                path,
                points,
            })
        })
        .collect()
}

/// Reads one point-cloud file (xyz only).
pub fn read_frame(path: &Path) -> Result<Vec<[f32; 3]>, FitError> {
    let raw = match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("npy") => {
            let t = read_npy(path)?;
            match t.shape[..] {
                [_, 3] | [_, 6] => {
                    let w = t.shape[1];
                    t.data.chunks_exact(w).map(|r| [r[0], r[1], r[2]]).collect()
                }
                _ => {
                    return Err(FitError::Malformed {
                        path: path.into(),
                        message: format!(
                            "array has shape {:?}, expected [K, 3] or [K, 6]",
                            t.shape
                        ),
                    });
                }
            }
        }
        _ => {
            let bytes = std::fs::read(path).map_err(|source| FitError::Io {
                path: path.into(),
                source,
            })?;
            parse_ply(&bytes).map_err(|message| FitError::Malformed {
                path: path.into(),
                message,
            })?
        }
    };
    let total = raw.len();
    let points: Vec<[f32; 3]> = raw
        .into_iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    if points.len() < total {
        tracing::warn!(file = %path.display(), dropped = total - points.len(), "non-finite points dropped");
    }
    if points.is_empty() {
        return Err(FitError::NoPoints { path: path.into() });
    }
    Ok(points)
}

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

/// Byte width of a PLY scalar type, and whether it is a float.
fn ply_type(name: &str) -> Option<(usize, bool)> {
    Some(match name {
        "char" | "int8" | "uchar" | "uint8" => (1, false),
        "short" | "int16" | "ushort" | "uint16" => (2, false),
        "int" | "int32" | "uint" | "uint32" => (4, false),
        "float" | "float32" => (4, true),
        "double" | "float64" => (8, true),
        _ => return None,
    })
}

struct Element {
    name: String,
    count: usize,
    /// (name, scalar type, list count type) per property.
    properties: Vec<(String, String, Option<String>)>,
}

fn parse_ply(bytes: &[u8]) -> Result<Vec<[f32; 3]>, String> {
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or("no `end_header`")?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not text")?;
    let mut body = &bytes[end + 10..];
    // The header line ends with \n (or \r\n).
    if body.first() == Some(&b'\r') {
        body = &body[1..];
    }
    body = body
        .strip_prefix(b"\n")
        .ok_or("`end_header` is not followed by a newline")?;
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err("missing `ply` magic".into());
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", f, _] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    other => return Err(format!("unknown format `{other}`")),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| format!("bad element count `{count}`"))?,
                properties: Vec::new(),
            }),
            ["property", "list", count_type, item_type, name] => elements
                .last_mut()
                .ok_or("property before any element")?
                .properties
                .push((
                    name.to_string(),
                    item_type.to_string(),
                    Some(count_type.to_string()),
                )),
            ["property", ty, name] => elements
                .last_mut()
                .ok_or("property before any element")?
                .properties
                .push((name.to_string(), ty.to_string(), None)),
            ["comment", ..] | ["obj_info", ..] | [] => {}
            other => return Err(format!("unexpected header line `{}`", other.join(" "))),
        }
    }
    let encoding = encoding.ok_or("no `format` line")?;
    let mut text = if encoding == Encoding::Ascii {
        Some(
            std::str::from_utf8(body)
                .map_err(|_| "ascii body is not text")?
                .split_ascii_whitespace(),
        )
    } else {
        None
    };
    let mut offset = 0usize;
    let mut read_scalar = |ty: &str| -> Result<f64, String> {
        let (width, float) = ply_type(ty).ok_or_else(|| format!("unknown property type `{ty}`"))?;
        if let Some(words) = text.as_mut() {
            let w = words.next().ok_or("ascii body ends early")?;
            return w.parse::<f64>().map_err(|_| format!("bad number `{w}`"));
        }
        let raw = body
            .get(offset..offset + width)
            .ok_or("binary body ends early (truncated file)")?;
        offset += width;
        let mut b = [0u8; 8];
        b[..width].copy_from_slice(raw);
        if encoding == Encoding::Big {
            b[..width].reverse();
        }
        let signed = !ty.starts_with('u');
        Ok(match (width, float) {
            (4, true) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (8, true) => f64::from_le_bytes(b),
            (1, _) if signed => b[0] as i8 as f64,
            (1, _) => b[0] as f64,
            (2, _) if signed => i16::from_le_bytes([b[0], b[1]]) as f64,
            (2, _) => u16::from_le_bytes([b[0], b[1]]) as f64,
            (_, _) if signed => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            _ => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        })
    };
    for element in &elements {
        let is_vertex = element.name == "vertex";
        let axes: Vec<Option<usize>> = element
            .properties
            .iter()
            .map(|(name, _, _)| ["x", "y", "z"].iter().position(|a| a == name))
            .collect();
        if is_vertex && (0..3).any(|a| !axes.contains(&Some(a))) {
            return Err("the vertex element has no x, y and z properties".into());
        }
        // A vertex takes at least 3 bytes (binary) or 6 (ASCII): the claimed count is capped
        // by what the body can hold.
        let mut points = Vec::with_capacity(if is_vertex {
            element.count.min(body.len() / 3)
        } else {
            0
        });
        for _ in 0..element.count {
            let mut p = [0.0f32; 3];
            for ((_, ty, list), axis) in element.properties.iter().zip(&axes) {
                if let Some(count_ty) = list {
                    let n = read_scalar(count_ty)? as usize;
                    for _ in 0..n {
                        read_scalar(ty)?;
                    }
                    continue;
                }
                let v = read_scalar(ty)?;
                if let Some(a) = axis {
                    p[*a] = v as f32;
                }
            }
            if is_vertex {
                points.push(p);
            }
        }
        if is_vertex {
            // Elements after the vertices (faces, ...) are not needed.
            return Ok(points);
        }
    }
    Err("no `vertex` element".into())
}
