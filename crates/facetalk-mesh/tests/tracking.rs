//! Surface tracking between frames on moving analytic shapes: each tracked frame meshes exactly
//! as a dense evaluation, for motions of a fraction of a cell to several cells per frame and
//! through a change of topology; it gives up when the surface jumps away.

use std::convert::Infallible;

use facetalk_mesh::{
    Grid, NarrowBand, crossing_cells, evaluate_dense, evaluate_narrow_band, evaluate_tracked,
    marching_cubes,
};

/// A frame's signed distance at one point.
type Field = Box<dyn Fn(&[f32; 3]) -> f32>;

fn grid() -> Grid {
    Grid {
        min: [-1.0; 3],
        max: [1.0; 3],
        resolution: 96,
    }
}

fn sphere(c: [f32; 3], radius: f32) -> impl Fn(&[f32; 3]) -> f32 {
    move |q| ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt() - radius
}

/// Torus of radii 0.5 / 0.2 around an axis tilted by `angle` in the y-z plane.
fn torus(angle: f32) -> impl Fn(&[f32; 3]) -> f32 {
    move |q| {
        let (s, c) = angle.sin_cos();
        let (x, y, z) = (q[0] - 0.03, c * q[1] - s * q[2], s * q[1] + c * q[2]);
        let ring = (x * x + y * y).sqrt() - 0.5;
        (ring * ring + z * z).sqrt() - 0.2
    }
}

/// Two balls joined by a bar of radius `bar` (negative: no bar), which pinches off.
fn dumbbell(bar: f32) -> impl Fn(&[f32; 3]) -> f32 {
    move |q| {
        let balls = sphere([-0.4, 0.0, 0.0], 0.3)(q).min(sphere([0.4, 0.0, 0.0], 0.3)(q));
        let rod = ((q[1] * q[1] + q[2] * q[2]).sqrt() - bar).max(q[0].abs() - 0.4);
        balls.min(rod)
    }
}

/// Tracks `frames` from the dense first frame and checks every frame against dense meshing;
/// returns the points each tracked frame evaluated.
fn track(name: &str, frames: &[Field]) -> Vec<usize> {
    let grid = grid();
    let first = evaluate_dense(&grid, &mut |p| -> Result<_, Infallible> {
        Ok(p.iter().map(&frames[0]).collect())
    })
    .unwrap();
    let mut seeds = crossing_cells(&grid, &first);
    let mut evaluated = Vec::new();
    for (t, f) in frames.iter().enumerate().skip(1) {
        let mut sdf = |p: &[[f32; 3]]| -> Result<Vec<f32>, Infallible> {
            Ok(p.iter().map(f.as_ref()).collect())
        };
        let dense = evaluate_dense(&grid, &mut sdf).unwrap();
        let tracked = evaluate_tracked(&grid, &seeds, &mut sdf)
            .unwrap()
            .unwrap_or_else(|| panic!("{name} frame {t}: surface lost"));
        let want = marching_cubes(&grid, &dense).unwrap();
        assert!(!want.faces.is_empty());
        assert_eq!(
            marching_cubes(&grid, &tracked.values).unwrap(),
            want,
            "{name} frame {t}: identical mesh"
        );
        assert_eq!(tracked.crossing.len(), crossing_cells(&grid, &dense).len());
        eprintln!(
            "{name} frame {t}: {} of {} points evaluated",
            tracked.stats.evaluated, tracked.stats.grid_points
        );
        evaluated.push(tracked.stats.evaluated);
        seeds = tracked.crossing;
    }
    evaluated
}

#[test]
fn tracked_frames_mesh_exactly_as_dense_ones() {
    let h = 2.0 / 95.0;
    // A ball moving by 0.6 cells per frame, then by 3 cells per frame.
    let slow: Vec<Field> = (0..4)
        .map(|t| Box::new(sphere([t as f32 * 0.6 * h, 0.0, 0.0], 0.5)) as _)
        .collect();
    let fast: Vec<Field> = (0..4)
        .map(|t| Box::new(sphere([t as f32 * 3.0 * h, 0.1, 0.0], 0.4)) as _)
        .collect();
    let tilting: Vec<Field> = (0..4)
        .map(|t| Box::new(torus(0.08 * t as f32)) as _)
        .collect();
    let pinching: Vec<Field> = [0.12f32, 0.06, 0.02, -0.01]
        .into_iter()
        .map(|bar| Box::new(dumbbell(bar)) as _)
        .collect();
    let band = |f: &Field| {
        evaluate_narrow_band(&grid(), &NarrowBand::default(), &mut |p| -> Result<
            _,
            Infallible,
        > {
            Ok(p.iter().map(f.as_ref()).collect())
        })
        .unwrap()
        .1
        .evaluated
    };
    for (name, frames) in [
        ("slow ball", slow),
        ("fast ball", fast),
        ("tilting torus", tilting),
        ("pinching dumbbell", pinching),
    ] {
        let coarse_to_fine = band(&frames[3]);
        let tracked = *track(name, &frames).last().unwrap();
        eprintln!("{name}: coarse to fine {coarse_to_fine}, tracked {tracked}");
        assert!(
            2 * tracked < coarse_to_fine,
            "{name}: {tracked} vs {coarse_to_fine}"
        );
    }
}

#[test]
fn tracking_gives_up_when_the_surface_jumps_away_and_misses_new_far_components() {
    let grid = grid();
    let at = |x: f32| {
        move |p: &[[f32; 3]]| -> Result<Vec<f32>, Infallible> {
            Ok(p.iter().map(sphere([x, 0.0, 0.0], 0.2)).collect())
        }
    };
    let seeds = crossing_cells(&grid, &evaluate_dense(&grid, &mut at(-0.5)).unwrap());
    assert!(
        evaluate_tracked(&grid, &seeds, &mut at(0.5))
            .unwrap()
            .is_none()
    );

    // A second ball appearing far from the tracked one is left to the next keyframe.
    let mut two = |p: &[[f32; 3]]| -> Result<Vec<f32>, Infallible> {
        Ok(p.iter()
            .map(|q| sphere([-0.5, 0.0, 0.0], 0.2)(q).min(sphere([0.5, 0.0, 0.0], 0.2)(q)))
            .collect())
    };
    let tracked = evaluate_tracked(&grid, &seeds, &mut two).unwrap().unwrap();
    let dense = evaluate_dense(&grid, &mut two).unwrap();
    let one = marching_cubes(&grid, &evaluate_dense(&grid, &mut at(-0.5)).unwrap()).unwrap();
    assert_eq!(marching_cubes(&grid, &tracked.values).unwrap(), one);
    assert_eq!(
        marching_cubes(&grid, &dense).unwrap().faces.len(),
        2 * one.faces.len()
    );
}
