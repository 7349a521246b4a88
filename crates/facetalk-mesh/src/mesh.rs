//! Triangle meshes: measures, closedness, OBJ and binary PLY output.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use facetalk_tensor::atomic_write;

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

    /// This mesh's triangles at other vertex `positions` (one per vertex), normals recomputed.
    pub fn with_positions(&self, positions: Vec<[f32; 3]>) -> Mesh {
        let mut m = Mesh {
            positions,
            normals: Vec::new(),
            faces: self.faces.clone(),
        };
        m.compute_normals();
        m
    }

    /// Writes OBJ or binary PLY by the file's extension (`.obj`, `.ply`).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), MeshError> {
        let path = path.as_ref();
        match path.extension().and_then(|e| e.to_str()) {
            Some("ply") => self.write_ply(path),
            Some("obj") => self.write_obj(path),
            _ => Err(MeshError::Read {
                path: path.into(),
                message: "unknown mesh format (use .obj or .ply)".into(),
            }),
        }
    }

    /// Wavefront OBJ (`v`, `vn`, `f v//vn`, coordinates with 6 decimals), written atomically.
    /// The text is formatted in parallel blocks (formatting, not the disk, is what costs: ~4 MB
    /// per frame at 128^3).
    pub fn write_obj(&self, path: impl AsRef<Path>) -> Result<(), MeshError> {
        use rayon::prelude::*;
        const LINES_PER_BLOCK: usize = 4096;
        let vectors = |tag: &'static [u8], rows: &[[f32; 3]]| -> Vec<Vec<u8>> {
            rows.par_chunks(LINES_PER_BLOCK)
                .map(|block| {
                    let mut out = Vec::with_capacity(block.len() * 36);
                    for p in block {
                        out.extend_from_slice(tag);
                        for &c in p {
                            out.push(b' ');
                            push_fixed6(&mut out, c);
                        }
                        out.push(b'\n');
                    }
                    out
                })
                .collect()
        };
        let with_normals = self.normals.len() == self.positions.len();
        let faces: Vec<Vec<u8>> = self
            .faces
            .par_chunks(LINES_PER_BLOCK)
            .map(|block| {
                let mut out = Vec::with_capacity(block.len() * 40);
                for f in block {
                    out.push(b'f');
                    for i in f {
                        let i = i + 1; // OBJ indices are 1-based
                        out.push(b' ');
                        push_decimal(&mut out, i);
                        if with_normals {
                            out.extend_from_slice(b"//");
                            push_decimal(&mut out, i);
                        }
                    }
                    out.push(b'\n');
                }
                out
            })
            .collect();
        let blocks = [
            vectors(b"v", &self.positions),
            vectors(b"vn", &self.normals),
            faces,
        ];
        atomic_write(path, |w| {
            writeln!(
                w,
                "# facetalk mesh: {} vertices, {} faces",
                self.positions.len(),
                self.faces.len()
            )?;
            for block in blocks.iter().flatten() {
                w.write_all(block)?;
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

/// Appends `x` as `format!("{x:.6}")` does, without the formatting machinery. An f32 has a
/// 24-bit mantissa and 10^6 = 2^6 * 15625 a 14-bit odd part, so x * 10^6 is exact in f64 and
/// rounding it half to even is exactly the decimal rounding `{:.6}` performs.
fn push_fixed6(out: &mut Vec<u8>, x: f32) {
    let scaled = (f64::from(x).abs() * 1e6).round_ties_even();
    if !scaled.is_finite() || scaled >= 1e18 {
        out.extend_from_slice(format!("{x:.6}").as_bytes());
        return;
    }
    if x.is_sign_negative() {
        out.push(b'-');
    }
    let scaled = scaled as u64;
    push_decimal(out, scaled / 1_000_000);
    out.push(b'.');
    let frac = scaled % 1_000_000;
    let mut digits = [b'0'; 6];
    let mut rest = frac;
    for d in digits.iter_mut().rev() {
        *d = b'0' + (rest % 10) as u8;
        rest /= 10;
    }
    out.extend_from_slice(&digits);
}

/// Appends the decimal digits of `n`.
fn push_decimal(out: &mut Vec<u8>, n: impl Into<u64>) {
    let mut n: u64 = n.into();
    let mut digits = [0u8; 20];
    let mut at = digits.len();
    loop {
        at -= 1;
        digits[at] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&digits[at..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_six_decimals_match_the_standard_formatting() {
        let mut values: Vec<f32> = vec![
            0.0,
            -0.0,
            1.0 / 128.0, // exactly 7812.5e-6: a tie, rounded to even
            3.0 / 128.0,
            -1.0 / 128.0,
            5e-7,
            -4e-7,
            0.9999995,
            999_999.94,
            1e12,
            -3.4e38,
            f32::MIN_POSITIVE,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        // Every float pattern from a simple generator, over the whole range and near the head.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for i in 0..400_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let v = if i % 2 == 0 {
                f32::from_bits(state as u32)
            } else {
                (state as u32 as f32 / u32::MAX as f32 - 0.5) * 1.2
            };
            values.push(v);
        }
        for v in values {
            let mut out = Vec::new();
            push_fixed6(&mut out, v);
            assert_eq!(
                String::from_utf8(out).unwrap(),
                format!("{v:.6}"),
                "{v:e} ({:#x})",
                v.to_bits()
            );
        }
        for n in [0u64, 1, 9, 10, 4_294_967_296, u64::MAX] {
            let mut out = Vec::new();
            push_decimal(&mut out, n);
            assert_eq!(String::from_utf8(out).unwrap(), n.to_string());
        }
    }
}
