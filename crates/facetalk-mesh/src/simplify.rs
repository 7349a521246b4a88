//! Quadric edge-collapse simplification to a vertex budget (meshoptimizer's simplifier), for
//! templates whose vertices are tracked frame by frame: fewer vertices, the same surface to
//! within the collapses' quadric error, the border (the neck's cut) kept in place.

use meshopt::SimplifyOptions;

use crate::Mesh;

/// `mesh` with about `vertices` vertices (at most the mesh's own), each a vertex of `mesh`
/// (collapses keep one end of an edge, so vertices stay on the surface); unreferenced
/// vertices are dropped, normals recomputed. Also returns each kept vertex's index in `mesh`.
pub fn simplify(mesh: &Mesh, vertices: usize) -> (Mesh, Vec<u32>) {
    let indices: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    let target = if vertices == 0 || vertices >= mesh.positions.len() {
        indices.len()
    } else {
        // A closed surface has about two faces per vertex; a border changes that little.
        let faces = mesh.faces.len() as f64 * vertices as f64 / mesh.positions.len() as f64;
        3 * (faces.round() as usize).max(1)
    };
    let kept_indices = if target >= indices.len() {
        indices
    } else {
        // No error bound: the budget decides; collapses still go cheapest first.
        meshopt::simplify_decoder(
            &indices,
            &mesh.positions,
            target,
            f32::MAX,
            SimplifyOptions::LockBorder | SimplifyOptions::Regularize,
            None,
        )
    };
    compact(mesh, &kept_indices)
}

/// The vertices `indices` uses, renumbered in their original order.
fn compact(mesh: &Mesh, indices: &[u32]) -> (Mesh, Vec<u32>) {
    let mut new_index = vec![u32::MAX; mesh.positions.len()];
    for &i in indices {
        new_index[i as usize] = 0;
    }
    let mut source = Vec::new();
    for (i, slot) in new_index.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = source.len() as u32;
            source.push(i as u32);
        }
    }
    let faces = indices
        .chunks_exact(3)
        .map(|f| [f[0], f[1], f[2]].map(|i| new_index[i as usize]))
        .collect();
    let positions = source.iter().map(|&i| mesh.positions[i as usize]).collect();
    let mut out = Mesh {
        positions,
        normals: Vec::new(),
        faces,
    };
    out.compute_normals();
    (out, source)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Grid, evaluate_dense, marching_cubes};

    fn sphere(resolution: usize) -> Mesh {
        let grid = Grid {
            min: [-1.0; 3],
            max: [1.0; 3],
            resolution,
        };
        let values = evaluate_dense(&grid, &mut |p: &[[f32; 3]]| {
            Ok::<_, std::convert::Infallible>(
                p.iter()
                    .map(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - 0.7)
                    .collect(),
            )
        })
        .unwrap();
        marching_cubes(&grid, &values).unwrap()
    }

    #[test]
    fn simplified_sphere_keeps_its_budget_closedness_and_shape() {
        let mesh = sphere(48);
        assert!(mesh.positions.len() > 4000, "{}", mesh.positions.len());
        let (small, source) = simplify(&mesh, 1000);
        let n = small.positions.len();
        assert!(
            (800..=1100).contains(&n),
            "{n} vertices for a budget of 1000"
        );
        assert!(small.is_closed(), "collapses keep a closed surface closed");
        // Every vertex is one of the original's, so on the sphere to marching cubes' accuracy.
        for (p, &s) in small.positions.iter().zip(&source) {
            assert_eq!(*p, mesh.positions[s as usize]);
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!((r - 0.7).abs() < 0.01, "{r}");
        }
        // The enclosed volume stays close to the sphere's (chords cut a little off).
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.7f64.powi(3);
        let v = small.volume();
        assert!(v < exact && v > 0.97 * exact, "{v} of {exact}");
    }

    #[test]
    fn a_budget_at_or_above_the_mesh_keeps_it_whole() {
        let mesh = sphere(16);
        for budget in [0, mesh.positions.len(), 10 * mesh.positions.len()] {
            let (same, source) = simplify(&mesh, budget);
            assert_eq!(same.faces, mesh.faces);
            assert_eq!(source.len(), mesh.positions.len());
        }
    }
}
