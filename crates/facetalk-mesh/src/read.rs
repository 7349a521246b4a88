//! Reading meshes back: Wavefront OBJ (`v`, `vn`, `f` with any index style, polygons fanned)
//! and binary little-endian PLY as `Mesh::write_ply` writes it. Used by previews and metrics.

use std::path::Path;

use crate::{Mesh, MeshError};

fn bad(path: &Path, message: impl Into<String>) -> MeshError {
    MeshError::Read {
        path: path.into(),
        message: message.into(),
    }
}

impl Mesh {
    /// Reads `.obj` or `.ply` by extension.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, MeshError> {
        let path = path.as_ref();
        match path.extension().and_then(|e| e.to_str()) {
            Some("obj") => Self::read_obj(path),
            Some("ply") => Self::read_ply(path),
            _ => Err(bad(path, "not a mesh file (expected .obj or .ply)")),
        }
    }

    pub fn read_obj(path: impl AsRef<Path>) -> Result<Self, MeshError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| bad(path, e.to_string()))?;
        let mut mesh = Mesh::default();
        for (n, line) in text.lines().enumerate() {
            let mut it = line.split_whitespace();
            let at = |what: &str| bad(path, format!("line {}: {what}", n + 1));
            let floats = |it: std::str::SplitWhitespace<'_>| -> Result<[f32; 3], MeshError> {
                let v: Vec<f32> = it
                    .take(3)
                    .map(|s| s.parse::<f32>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| at("a number is malformed"))?;
                v.try_into().map_err(|_| at("expected three coordinates"))
            };
            match it.next() {
                Some("v") => mesh.positions.push(floats(it)?),
                Some("vn") => mesh.normals.push(floats(it)?),
                Some("f") => {
                    let idx: Vec<u32> = it
                        .map(|s| {
                            let v = s.split('/').next().unwrap_or("");
                            v.parse::<u32>().ok().filter(|&i| i >= 1).map(|i| i - 1)
                        })
                        .collect::<Option<_>>()
                        .ok_or_else(|| at("face indices must be positive integers"))?;
                    if idx.len() < 3 {
                        return Err(at("a face needs three vertices"));
                    }
                    for k in 1..idx.len() - 1 {
                        mesh.faces.push([idx[0], idx[k], idx[k + 1]]);
                    }
                }
                _ => {}
            }
        }
        mesh.validate(path)
    }

    pub fn read_ply(path: impl AsRef<Path>) -> Result<Self, MeshError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| bad(path, e.to_string()))?;
        let end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .ok_or_else(|| bad(path, "no `end_header` line"))?;
        let header =
            std::str::from_utf8(&bytes[..end]).map_err(|_| bad(path, "header is not text"))?;
        if !header.contains("format binary_little_endian 1.0") {
            return Err(bad(
                path,
                "only binary little-endian PLY (as facetalk writes it) is read",
            ));
        }
        let (mut vertices, mut faces, mut props, mut in_vertex) = (0usize, 0usize, 0usize, false);
        for line in header.lines() {
            let w: Vec<&str> = line.split_whitespace().collect();
            match w.as_slice() {
                ["element", "vertex", n] => {
                    vertices = n.parse().map_err(|_| bad(path, "bad vertex count"))?;
                    in_vertex = true;
                }
                ["element", "face", n] => {
                    faces = n.parse().map_err(|_| bad(path, "bad face count"))?;
                    in_vertex = false;
                }
                ["property", "float", _] if in_vertex => props += 1,
                ["property", ..] if in_vertex => {
                    return Err(bad(path, format!("vertex property `{line}` is not float")));
                }
                _ => {}
            }
        }
        if props != 3 && props != 6 {
            return Err(bad(
                path,
                format!("{props} vertex properties, expected 3 or 6"),
            ));
        }
        let mut at = end + 11;
        // Checked: the header's counts are only claims until the body bears them out.
        let body = vertices
            .checked_mul(props * 4)
            .and_then(|need| bytes.get(at..at.checked_add(need)?))
            .ok_or_else(|| bad(path, "truncated vertex data"))?;
        let need = body.len();
        if faces
            .checked_mul(13)
            .is_none_or(|f| bytes.len() - at - need < f)
        {
            return Err(bad(path, "truncated face data"));
        }
        let f = |i: usize| f32::from_le_bytes(body[4 * i..4 * i + 4].try_into().expect("4 bytes"));
        let mut mesh = Mesh::default();
        for v in 0..vertices {
            let b = v * props;
            mesh.positions.push([f(b), f(b + 1), f(b + 2)]);
            if props == 6 {
                mesh.normals.push([f(b + 3), f(b + 4), f(b + 5)]);
            }
        }
        at += need;
        for _ in 0..faces {
            let face = bytes
                .get(at..at + 13)
                .ok_or_else(|| bad(path, "truncated face data"))?;
            if face[0] != 3 {
                return Err(bad(path, "only triangles are read"));
            }
            let i = |k: usize| {
                i32::from_le_bytes(face[1 + 4 * k..5 + 4 * k].try_into().expect("4 bytes"))
            };
            let tri = [i(0), i(1), i(2)];
            if tri.iter().any(|&v| v < 0) {
                return Err(bad(path, "negative vertex index"));
            }
            mesh.faces.push(tri.map(|v| v as u32));
            at += 13;
        }
        mesh.validate(path)
    }

    fn validate(self, path: &Path) -> Result<Self, MeshError> {
        let n = self.positions.len();
        if let Some(f) = self
            .faces
            .iter()
            .find(|f| f.iter().any(|&i| i as usize >= n))
        {
            return Err(bad(
                path,
                format!("face {f:?} indexes past the {n} vertices"),
            ));
        }
        if !self.normals.is_empty() && self.normals.len() != n {
            return Err(bad(
                path,
                format!("{} normals for {n} vertices", self.normals.len()),
            ));
        }
        Ok(self)
    }
}
