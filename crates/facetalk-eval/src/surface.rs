//! Distances between surfaces given as point sets (mesh vertices, scans): nearest-neighbour
//! distances through a uniform grid, and the symmetric Chamfer distance with normal
//! consistency, as NPHM reports its reconstructions.

use rayon::prelude::*;
use serde::Serialize;

/// One unit of NPHM's canonical space (and the parametric head's) in millimetres: 0.25 m.
pub const MM_PER_UNIT: f64 = 250.0;

/// Points binned in cubic cells for nearest-neighbour queries.
struct CellIndex<'a> {
    points: &'a [[f32; 3]],
    min: [f32; 3],
    cell: f32,
    dims: [usize; 3],
    /// Point indices sorted by cell, and where each cell's run starts.
    order: Vec<u32>,
    starts: Vec<u32>,
}

impl<'a> CellIndex<'a> {
    fn new(points: &'a [[f32; 3]]) -> Self {
        let mut min = [f32::INFINITY; 3];
        let mut max = [f32::NEG_INFINITY; 3];
        for p in points {
            for a in 0..3 {
                min[a] = min[a].min(p[a]);
                max[a] = max[a].max(p[a]);
            }
        }
        let extent: Vec<f32> = (0..3).map(|a| (max[a] - min[a]).max(1e-6)).collect();
        // About two points per cell of the bounding box.
        let volume: f32 = extent.iter().product();
        let cell = (volume * 2.0 / points.len() as f32).cbrt().max(1e-6);
        let dims = [0, 1, 2].map(|a| ((extent[a] / cell) as usize + 1).min(1024));
        let cell_of = |p: &[f32; 3]| -> usize {
            let c = [0, 1, 2].map(|a| (((p[a] - min[a]) / cell) as usize).min(dims[a] - 1));
            (c[0] * dims[1] + c[1]) * dims[2] + c[2]
        };
        let cells = dims.iter().product::<usize>();
        let mut counts = vec![0u32; cells + 1];
        for p in points {
            counts[cell_of(p) + 1] += 1;
        }
        for i in 0..cells {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut order = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = cell_of(p);
            order[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            points,
            min,
            cell,
            dims,
            order,
            starts: counts,
        }
    }

    /// The index of the point nearest to `q` and its distance. Cells are visited in rings
    /// around `q`'s projection q' onto the grid's box: a point in ring r is at least
    /// sqrt(((r - 1) cell)^2 + |q - q'|^2) from q (the box is convex).
    fn nearest(&self, q: [f32; 3]) -> (usize, f32) {
        let max = [0, 1, 2].map(|a| self.min[a] + self.dims[a] as f32 * self.cell);
        let projected = [0, 1, 2].map(|a| q[a].clamp(self.min[a], max[a]));
        let outside: f32 = (0..3).map(|a| (q[a] - projected[a]).powi(2)).sum();
        let centre = [0, 1, 2].map(|a| {
            (((projected[a] - self.min[a]) / self.cell) as i64).min(self.dims[a] as i64 - 1)
        });
        let rings = *self.dims.iter().max().unwrap_or(&1) as i64;
        let (mut best, mut best_d2) = (0usize, f32::INFINITY);
        for ring in 0..=rings {
            let reach = (ring - 1).max(0) as f32 * self.cell;
            if reach * reach + outside > best_d2 {
                break;
            }
            for i in centre[0] - ring..=centre[0] + ring {
                for j in centre[1] - ring..=centre[1] + ring {
                    for k in centre[2] - ring..=centre[2] + ring {
                        let c = [i, j, k];
                        let on_shell = (0..3).any(|a| (c[a] - centre[a]).abs() == ring);
                        if !on_shell || (0..3).any(|a| c[a] < 0 || c[a] >= self.dims[a] as i64) {
                            continue;
                        }
                        let cell =
                            ((i as usize * self.dims[1]) + j as usize) * self.dims[2] + k as usize;
                        let run = self.starts[cell] as usize..self.starts[cell + 1] as usize;
                        for &p in &self.order[run] {
                            let p = p as usize;
                            let d2 = (0..3)
                                .map(|a| (self.points[p][a] - q[a]).powi(2))
                                .sum::<f32>();
                            if d2 < best_d2 {
                                (best, best_d2) = (p, d2);
                            }
                        }
                    }
                }
            }
        }
        (best, best_d2.sqrt())
    }
}

/// For each point of `from`, the index of its nearest point in `to` and the distance.
pub fn nearest(from: &[[f32; 3]], to: &[[f32; 3]]) -> Vec<(usize, f32)> {
    if to.is_empty() {
        return vec![(0, f32::INFINITY); from.len()];
    }
    let index = CellIndex::new(to);
    from.par_iter().map(|&q| index.nearest(q)).collect()
}

/// The point of triangle (a, b, c) closest to p (Ericson, Real-Time Collision Detection 5.1.5).
fn closest_on_triangle(p: [f32; 3], a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> [f32; 3] {
    let sub = |u: [f32; 3], v: [f32; 3]| [u[0] - v[0], u[1] - v[1], u[2] - v[2]];
    let dot = |u: [f32; 3], v: [f32; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
    let at = |u: [f32; 3], v: [f32; 3], t: f32| [u[0] + t * v[0], u[1] + t * v[1], u[2] + t * v[2]];
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return at(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return at(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return at(b, sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [0, 1, 2].map(|k| a[k] + ab[k] * v + ac[k] * w)
}

/// A triangle mesh's vertices, binned for queries, with each vertex's triangles.
pub struct MeshIndex<'a> {
    index: CellIndex<'a>,
    faces: &'a [[u32; 3]],
    /// Faces around each vertex: `around[starts[v]..starts[v + 1]]`.
    starts: Vec<u32>,
    around: Vec<u32>,
}

impl<'a> MeshIndex<'a> {
    pub fn new(positions: &'a [[f32; 3]], faces: &'a [[u32; 3]]) -> Self {
        let mut starts = vec![0u32; positions.len() + 1];
        for f in faces {
            for &v in f {
                starts[v as usize + 1] += 1;
            }
        }
        for i in 0..positions.len() {
            starts[i + 1] += starts[i];
        }
        let mut fill = starts.clone();
        let mut around = vec![0u32; faces.len() * 3];
        for (i, f) in faces.iter().enumerate() {
            for &v in f {
                around[fill[v as usize] as usize] = i as u32;
                fill[v as usize] += 1;
            }
        }
        Self {
            index: CellIndex::new(positions),
            faces,
            starts,
            around,
        }
    }

    /// The distance from `q` to the surface: to the nearest of the triangles around the nearest
    /// vertex (exact on meshes whose triangles are small against their curvature).
    pub fn distance(&self, q: [f32; 3]) -> f32 {
        let (v, to_vertex) = self.index.nearest(q);
        let p = self.index.points;
        let run = self.starts[v] as usize..self.starts[v + 1] as usize;
        self.around[run]
            .iter()
            .map(|&f| {
                let [a, b, c] = self.faces[f as usize].map(|i| p[i as usize]);
                let x = closest_on_triangle(q, a, b, c);
                (0..3).map(|k| (x[k] - q[k]).powi(2)).sum::<f32>().sqrt()
            })
            .fold(to_vertex, f32::min)
    }
}

/// Each of `points`' distance to the mesh ([`MeshIndex::distance`]).
pub fn distances_to_mesh(
    points: &[[f32; 3]],
    positions: &[[f32; 3]],
    faces: &[[u32; 3]],
) -> Vec<f32> {
    if positions.is_empty() {
        return vec![f32::INFINITY; points.len()];
    }
    let index = MeshIndex::new(positions, faces);
    points.par_iter().map(|&q| index.distance(q)).collect()
}

/// Two surfaces compared both ways (in the points' units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Chamfer {
    /// Mean distance from each point of the first set to the second, and back.
    pub forward: f64,
    pub backward: f64,
    /// Their average: the symmetric Chamfer (L1) distance.
    pub mean: f64,
    /// Mean |cos| between each point's normal and its nearest neighbour's, both ways; `None`
    /// without normals.
    pub normal_consistency: Option<f64>,
}

fn cosine(a: [f32; 3], b: [f32; 3]) -> f64 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs() as f64
}

/// The normals of two point sets, aligned with their points.
pub type NormalPair<'a> = (&'a [[f32; 3]], &'a [[f32; 3]]);

/// The Chamfer distance between point sets `a` and `b`, with normal consistency where both
/// have normals.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]], normals: Option<NormalPair<'_>>) -> Chamfer {
    let ab = nearest(a, b);
    let ba = nearest(b, a);
    let mean =
        |v: &[(usize, f32)]| v.iter().map(|(_, d)| *d as f64).sum::<f64>() / v.len().max(1) as f64;
    let (forward, backward) = (mean(&ab), mean(&ba));
    let normal_consistency = normals.map(|(na, nb)| {
        let f: f64 = ab
            .iter()
            .zip(na)
            .map(|((j, _), n)| cosine(*n, nb[*j]))
            .sum();
        let g: f64 = ba
            .iter()
            .zip(nb)
            .map(|((i, _), n)| cosine(*n, na[*i]))
            .sum();
        0.5 * (f / ab.len().max(1) as f64 + g / ba.len().max(1) as f64)
    });
    Chamfer {
        forward,
        backward,
        mean: 0.5 * (forward + backward),
        normal_consistency,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_to_a_mesh_reach_inside_its_triangles() {
        // Two triangles making the unit square at z = 0; points above its middle and off an edge.
        let positions = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let faces = [[0, 1, 2], [0, 2, 3]];
        let d = distances_to_mesh(
            &[[0.4, 0.45, 0.25], [0.5, -0.3, 0.4], [2.0, 2.0, 0.0]],
            &positions,
            &faces,
        );
        assert!((d[0] - 0.25).abs() < 1e-6, "{d:?}");
        assert!((d[1] - 0.5).abs() < 1e-6, "{d:?}");
        assert!((d[2] - 2f32.sqrt()).abs() < 1e-6, "{d:?}");
    }

    fn sphere(n: usize, r: f32, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = facetalk_tensor::SeededRng::new(seed);
        (0..n)
            .map(|_| {
                let v = [rng.normal(), rng.normal(), rng.normal()].map(|x| x as f32);
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                v.map(|x| r * x / len)
            })
            .collect()
    }

    #[test]
    fn nearest_neighbours_match_brute_force() {
        let a = sphere(300, 1.0, 1);
        let b = sphere(2000, 1.1, 2);
        for ((j, d), q) in nearest(&a, &b).iter().zip(&a) {
            let (bj, bd) = b
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>().sqrt()))
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            assert!((d - bd).abs() < 1e-6 && (*j == bj || (d - bd).abs() < 1e-7));
        }
        // Far outside the other set's box too.
        let far = nearest(&[[10.0, 0.0, 0.0]], &b)[0].1;
        assert!((far - 8.9).abs() < 0.05, "{far}");
    }

    #[test]
    fn concentric_spheres_are_their_radial_gap_apart() {
        // Dense samples: the nearest neighbour is nearly radial.
        let inner = sphere(20_000, 1.0, 3);
        let outer = sphere(20_000, 1.05, 4);
        let unit: Vec<[f32; 3]> = outer.iter().map(|p| p.map(|x| x / 1.05)).collect();
        let c = chamfer(&inner, &outer, Some((&inner, &unit)));
        assert!((c.mean - 0.05).abs() < 0.01, "{c:?}");
        assert!(c.normal_consistency.unwrap() > 0.98);
        let same = chamfer(&inner, &inner, None);
        assert_eq!(same.mean, 0.0);
    }
}
