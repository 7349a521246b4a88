//! Triangle meshes: measures, closedness, OBJ and binary PLY output.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use facetalk_core::atomic_write;

use crate::MeshError;

/// An indexed triangle mesh; faces wind counter-clockwise seen from outside.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals, pointing out.
    pub normals: Vec<[f32; 3]>,
    pub faces: Vec<[u32; 3]>,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f64; 3] {
    [
        (a[0] - b[0]) as f64,
        (a[1] - b[1]) as f64,
        (a[2] - b[2]) as f64,
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

impl Mesh {
    /// Twice-area normal of face `f`.
    fn face_cross(&self, f: &[u32; 3]) -> [f64; 3] {
        let [a, b, c] = f.map(|i| self.positions[i as usize]);
        cross(sub(b, a), sub(c, a))
    }

    pub fn area(&self) -> f64 {
        self.faces
            .iter()
            .map(|f| {
                let n = self.face_cross(f);
                0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
            })
            .sum()
    }

    /// Signed enclosed volume (divergence theorem); positive for outward-facing triangles.
    pub fn volume(&self) -> f64 {
        self.faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| self.positions[i as usize].map(f64::from));
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum()
    }

    /// Every edge is shared by exactly two triangles, in opposite directions (a closed,
    /// consistently oriented surface).
    pub fn is_closed(&self) -> bool {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(self.faces.len() * 3);
        for f in &self.faces {
            for e in 0..3 {
                *directed.entry((f[e], f[(e + 1) % 3])).or_insert(0) += 1;
            }
        }
        directed
            .iter()
            .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    /// Area-weighted vertex normals from the faces.
    pub fn compute_normals(&mut self) {
        let mut acc = vec![[0.0f64; 3]; self.positions.len()];
        for f in &self.faces {
            let n = self.face_cross(f);
            for &i in f {
                for a in 0..3 {
                    acc[i as usize][a] += n[a];
                }
            }
        }
        self.normals = acc
            .into_iter()
            .map(|n| {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-30);
                [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
            })
            .collect();
    }

    /// Wavefront OBJ (`v`, `vn`, `f v//vn`), written atomically.
    pub fn write_obj(&self, path: impl AsRef<Path>) -> Result<(), MeshError> {
        atomic_write(path, |w| {
            writeln!(
                w,
                "# facetalk mesh: {} vertices, {} faces",
                self.positions.len(),
                self.faces.len()
            )?;
            for p in &self.positions {
                writeln!(w, "v {:.6} {:.6} {:.6}", p[0], p[1], p[2])?;
            }
            for n in &self.normals {
                writeln!(w, "vn {:.6} {:.6} {:.6}", n[0], n[1], n[2])?;
            }
            let with_normals = self.normals.len() == self.positions.len();
            for f in &self.faces {
                let [a, b, c] = f.map(|i| i + 1); // OBJ indices are 1-based
                if with_normals {
                    writeln!(w, "f {a}//{a} {b}//{b} {c}//{c}")?;
                } else {
                    writeln!(w, "f {a} {b} {c}")?;
                }
            }
            Ok(())
        })?;
        Ok(())
    }

    /// Binary little-endian PLY (float xyz, float nx ny nz, uchar-int faces), written atomically.
    pub fn write_ply(&self, path: impl AsRef<Path>) -> Result<(), MeshError> {
        let with_normals = self.normals.len() == self.positions.len();
        atomic_write(path, |w| {
            write!(
                w,
                "ply\nformat binary_little_endian 1.0\ncomment facetalk mesh\nelement vertex {}\n\
                 property float x\nproperty float y\nproperty float z\n",
                self.positions.len()
            )?;
            if with_normals {
                write!(
                    w,
                    "property float nx\nproperty float ny\nproperty float nz\n"
                )?;
            }
            write!(
                w,
                "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
                self.faces.len()
            )?;
            for (i, p) in self.positions.iter().enumerate() {
                for c in p {
                    w.write_all(&c.to_le_bytes())?;
                }
                if with_normals {
                    for c in &self.normals[i] {
                        w.write_all(&c.to_le_bytes())?;
                    }
                }
            }
            for f in &self.faces {
                w.write_all(&[3u8])?;
                for i in f {
                    w.write_all(&(*i as i32).to_le_bytes())?;
                }
            }
            Ok(())
        })?;
        Ok(())
    }
}
