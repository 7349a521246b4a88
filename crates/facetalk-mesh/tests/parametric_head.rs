//! The parametric head (facetalk_nphm::parametric): a distance bound, signs, closed outward
//! meshes over the identity range, local expressions, and agreement between its posed SDF and
//! the forward motion of canonical vertices.

use burn::prelude::*;
use facetalk_mesh::{Grid, Mesh, NarrowBand, evaluate_narrow_band, marching_cubes};
use facetalk_nphm::parametric::{
    BLINK_LEFT, BLINK_RIGHT, EXPRESSION_PARAMETERS, IDENTITY_PARAMETERS, JAW_OPEN, MM,
};
use facetalk_nphm::{HeadModel, IdentityState, NphmError, ParametricHead};
use facetalk_test_support::{expression_code as code, parametric_identity as identity};

fn tensor2(points: &[[f32; 3]], dev: &Device) -> Tensor<2> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [points.len(), 3]), dev)
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn canonical_mesh(head: &ParametricHead, id: &IdentityState, resolution: usize) -> Mesh {
    let grid = Grid {
        resolution,
        ..Grid::default()
    };
    let mut sdf = |p: &[[f32; 3]]| -> Result<Vec<f32>, NphmError> {
        Ok(host(head.canonical_sdf(tensor2(p, &Device::flex()), id)?))
    };
    let (values, _) = evaluate_narrow_band(&grid, &NarrowBand::default(), &mut sdf).unwrap();
    marching_cubes(&grid, &values).unwrap()
}

fn canonical_at(head: &ParametricHead, id: &IdentityState, p: &[[f32; 3]]) -> Vec<f32> {
    host(head.canonical_sdf(tensor2(p, &Device::flex()), id).unwrap())
}

#[test]
fn signs_and_a_distance_bound_near_the_surface() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let id = identity(&head, &[0.0; 10], &dev);
    let inside = [
        [0.0, 0.1, -0.2],
        [0.0, -0.3, -0.2],
        [0.0, -0.035, 0.25],
        [0.26, -0.02, -0.035],
    ];
    let outside = [
        [0.0, 0.0, 0.39],
        [0.5, 0.7, 0.3],
        [0.0, 0.7, -0.9],
        [0.4, -0.45, 0.3],
    ];
    assert!(canonical_at(&head, &id, &inside).iter().all(|&v| v < 0.0));
    assert!(canonical_at(&head, &id, &outside).iter().all(|&v| v > 0.0));

    // Central differences 0.5 mm apart at points 1-3 mm off the surface, along the normals.
    let mesh = canonical_mesh(&head, &id, 96);
    let h = 0.5 * MM;
    let mut norms = Vec::new();
    for (k, (p, n)) in mesh
        .positions
        .iter()
        .zip(&mesh.normals)
        .enumerate()
        .step_by(7)
    {
        let off = [1.0, -1.0, 3.0][k % 3] * MM;
        let q = [0, 1, 2].map(|a| p[a] + off * n[a]);
        let mut pts = Vec::new();
        for a in 0..3 {
            for s in [1.0, -1.0] {
                let mut x = q;
                x[a] += s * h;
                pts.push(x);
            }
        }
        let v = canonical_at(&head, &id, &pts);
        let g: f32 = (0..3)
            .map(|a| ((v[2 * a] - v[2 * a + 1]) / (2.0 * h)).powi(2))
            .sum();
        norms.push(g.sqrt());
    }
    norms.sort_by(f32::total_cmp);
    let q = |f: f64| norms[((norms.len() - 1) as f64 * f) as usize];
    println!(
        "|grad SDF| near the surface over {} points: 2% {:.3}, median {:.3}, 98% {:.3}",
        norms.len(),
        q(0.02),
        q(0.5),
        q(0.98)
    );
    assert!((q(0.5) - 1.0).abs() < 0.05, "median {}", q(0.5));
    assert!(q(0.02) > 0.6 && q(0.98) < 1.3, "{} .. {}", q(0.02), q(0.98));
}

#[test]
fn canonical_meshes_are_closed_and_outward_over_the_identity_range() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let mut rng = 0x9e3779b97f4a7c15u64;
    for trial in 0..4 {
        let params: Vec<f32> = (0..IDENTITY_PARAMETERS.len())
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                if trial == 0 {
                    0.0
                } else {
                    (rng % 2001) as f32 / 1000.0 - 1.0
                }
            })
            .collect();
        let mesh = canonical_mesh(&head, &identity(&head, &params, &dev), 64);
        assert!(mesh.is_closed(), "identity {params:?}: mesh not closed");
        // Outward: positive volume of a head-sized solid (litres: 1 unit^3 = 15.6 l).
        let litres = mesh.volume() * 15.625;
        assert!(
            (3.0..9.0).contains(&litres),
            "identity {params:?}: {litres} l"
        );
    }
}

fn gap_mm(l: &[[f32; 3]]) -> f32 {
    let d: f32 = (0..3).map(|a| (l[0][a] - l[1][a]).powi(2)).sum();
    d.sqrt() / MM
}

#[test]
fn expressions_move_their_region_only() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let id = identity(&head, &[0.0; 10], &dev);
    let rest = gap_mm(&head.landmarks(&id, code(&[], &dev)));
    let open = gap_mm(&head.landmarks(&id, code(&[(JAW_OPEN, 1.0)], &dev)));
    assert!(rest < 3.0, "rest gap {rest} mm");
    assert!(open > 15.0, "open gap {open} mm");
    // The lid margins (landmarks 4-7): a blink closes its own eye's aperture only.
    let aperture = |l: &[[f32; 3]], eye: usize| gap_mm(&l[4 + 2 * eye..6 + 2 * eye]);
    let open_eyes = head.landmarks(&id, code(&[], &dev));
    let blink = head.landmarks(&id, code(&[(BLINK_LEFT, 1.0)], &dev));
    let (a_open, a_closed) = (aperture(&open_eyes, 0), aperture(&blink, 0));
    assert!(a_open > 8.0, "open lid aperture {a_open} mm");
    assert!(a_closed < 2.0, "closed lid aperture {a_closed} mm");
    let right = (aperture(&blink, 1) - aperture(&open_eyes, 1)).abs();
    assert!(right < 0.05, "the right eye moved by {right} mm");
    // Past 1 the lid keeps closing (the upper margin keeps falling) instead of folding back
    // open, which would give fitting a false minimum.
    let margin_y: Vec<f32> = [0.0, 0.5, 1.0, 1.5]
        .map(|b| head.landmarks(&id, code(&[(BLINK_LEFT, b)], &dev))[4][1])
        .to_vec();
    assert!(margin_y.windows(2).all(|w| w[1] < w[0]), "{margin_y:?}");

    let moved = |c: Tensor<1>, points: &[[f32; 3]]| -> Vec<f32> {
        let ex = head.expression(&id, c).unwrap();
        let d = host(head.deform(tensor2(points, &dev), &ex).unwrap().offsets);
        d.chunks(3)
            .map(|o| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt() / MM)
            .collect()
    };
    let ears = [
        [0.28, -0.02, -0.035],
        [-0.28, -0.02, -0.035],
        [0.27, 0.04, -0.05],
    ];
    // Upper-lid surface points, left (+x) then right, above the open eye.
    let lids = [[0.122, 0.118, 0.128], [-0.122, 0.118, 0.128]];
    let jaw = moved(code(&[(JAW_OPEN, 1.0)], &dev), &ears);
    assert!(
        jaw.iter().all(|&m| m < 0.05),
        "jaw_open moves the ears by {jaw:?} mm"
    );
    let left = moved(code(&[(BLINK_LEFT, 1.0)], &dev), &lids);
    let right = moved(code(&[(BLINK_RIGHT, 1.0)], &dev), &lids);
    println!("blink_left moves the lids by {left:?} mm, blink_right by {right:?} mm");
    assert!(left[0] > 8.0 && left[1] < 0.01, "{left:?}");
    assert!(right[1] > 8.0 && right[0] < 0.01, "{right:?}");
}

#[test]
fn forward_motion_lands_on_the_posed_zero_set() {
    let dev = Device::flex();
    let head = ParametricHead::new(&dev);
    let id = identity(
        &head,
        &[0.3, -0.5, 0.2, 0.4, -0.3, 0.6, -0.2, 0.5, -0.4, 0.3],
        &dev,
    );
    let mesh = canonical_mesh(&head, &id, 64);
    let canonical: Vec<[f32; 3]> = mesh.positions.iter().step_by(3).copied().collect();
    let at_canonical = canonical_at(&head, &id, &canonical);
    for values in [
        vec![(JAW_OPEN, 0.8), (2, 0.5), (BLINK_LEFT, 0.7), (7, 0.6)],
        vec![(1, 1.0), (3, 0.8), (4, 0.6), (BLINK_RIGHT, 1.0), (7, -0.8)],
    ] {
        let ex = head.expression(&id, code(&values, &dev)).unwrap();
        let x = tensor2(&canonical, &dev);
        let posed = x.clone() + head.deform(x, &ex).unwrap().offsets;
        let at_posed = host(head.posed_sdf(posed, &id, &ex).unwrap());
        let worst = at_posed
            .iter()
            .zip(&at_canonical)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        println!("{values:?}: max |posed SDF(forward(v)) - SDF(v)| = {worst:.2e}");
        assert!(worst < 2e-5, "{values:?}: {worst}");
    }
}

#[test]
fn posed_sdf_is_differentiable_in_the_expression() {
    let dev = Device::flex().autodiff();
    let head = ParametricHead::new(&dev);
    let id = identity(&head, &[0.0; 10], &dev);
    let points = [
        [0.0, -0.22, 0.225],
        [0.04, -0.2, 0.22],
        [0.12, 0.11, 0.14],
        [0.0, 0.16, 0.2],
    ];
    let base = [0.3f32, 0.2, 0.1, 0.2, 0.1, 0.3, 0.2, 0.2];
    let sdf_sum = |c: Tensor<1>| {
        let ex = head.expression(&id, c).unwrap();
        head.posed_sdf(tensor2(&points, &dev), &id, &ex)
            .unwrap()
            .sum()
    };
    let c = Tensor::<1>::from_data(TensorData::new(base.to_vec(), [8]), &dev).require_grad();
    let grads = sdf_sum(c.clone()).backward();
    let g = host(c.grad(&grads).unwrap());
    let h = 1e-3;
    for k in 0..8 {
        let shifted = |s: f32| {
            let mut v = base;
            v[k] += s;
            host(sdf_sum(Tensor::from_data(
                TensorData::new(v.to_vec(), [8]),
                &dev,
            )))[0]
        };
        let fd = (shifted(h) - shifted(-h)) / (2.0 * h);
        assert!(
            (fd - g[k]).abs() < 2e-3 + 0.05 * fd.abs(),
            "{}: autodiff {} vs differences {fd}",
            EXPRESSION_PARAMETERS[k],
            g[k]
        );
    }
}

/// Untracked CPU inputs run point by point on the host (each point's Newton and fixed-point
/// iterations stopping once converged); inputs recorded for autodiff run the batched tensor
/// formulas. Both must give the same head.
#[test]
fn per_point_evaluation_equals_the_batched_formulas() {
    let dev = Device::flex().autodiff();
    let head = ParametricHead::new(&dev);
    let id = identity(
        &head,
        &[0.3, -0.5, 0.2, 0.4, -0.3, 0.6, -0.2, 0.5, -0.4, 0.3],
        &dev,
    );
    // Vertices of the canonical surface (where the twists and displacements act) and points
    // off it, inside and outside.
    let mesh = canonical_mesh(&head, &id, 48);
    let mut points: Vec<[f32; 3]> = mesh.positions.iter().step_by(2).copied().collect();
    let off: Vec<[f32; 3]> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let s = 0.01 * ((i % 7) as f32 - 3.0);
            [p[0] + s, p[1] - 0.5 * s, p[2] + s]
        })
        .collect();
    points.extend(off);
    let batched = |p: &[[f32; 3]]| tensor2(p, &dev).require_grad();
    let per_point = |p: &[[f32; 3]]| tensor2(p, &dev);
    let worst = |a: Vec<f32>, b: Vec<f32>| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };

    let canonical = worst(
        host(head.canonical_sdf(batched(&points), &id).unwrap()),
        host(head.canonical_sdf(per_point(&points), &id).unwrap()),
    );
    println!("canonical SDF: max difference {canonical:.2e}");
    assert!(canonical < 1e-6, "{canonical}");

    for values in [
        vec![(JAW_OPEN, 0.8), (2, 0.5), (BLINK_LEFT, 0.7), (7, 0.6)],
        vec![(1, 1.0), (3, 0.8), (4, 0.6), (BLINK_RIGHT, 1.2), (7, -0.8)],
    ] {
        let c = code(&values, &dev);
        let ex = head.expression(&id, c.clone()).unwrap();
        let posed = worst(
            host(head.posed_sdf(batched(&points), &id, &ex).unwrap()),
            host(head.posed_sdf(per_point(&points), &id, &ex).unwrap()),
        );
        let moved = worst(
            host(head.deform(batched(&points), &ex).unwrap().offsets),
            host(head.deform(per_point(&points), &ex).unwrap().offsets),
        );
        let frame = Tensor::<1, Int>::zeros([points.len()], &dev);
        let codes = c.reshape([1, EXPRESSION_PARAMETERS.len()]);
        let pulled = worst(
            host(
                head.canonical_points_frames(batched(&points), frame.clone(), &id, codes.clone())
                    .unwrap()
                    .unwrap(),
            ),
            host(
                head.canonical_points_frames(per_point(&points), frame, &id, codes)
                    .unwrap()
                    .unwrap(),
            ),
        );
        println!(
            "{values:?}: max difference posed SDF {posed:.2e}, forward motion {moved:.2e}, \
             backward map {pulled:.2e}"
        );
        assert!(posed < 1e-6, "{posed}");
        assert!(pulled < 1e-6, "{pulled}");
        // A point stops iterating at a Newton residual of 2.5e-7 rad (25 nm at the lips); the
        // batch runs all 20 iterations. 2e-6 units is half a micrometre.
        assert!(moved < 2e-6, "{moved}");
    }
}
