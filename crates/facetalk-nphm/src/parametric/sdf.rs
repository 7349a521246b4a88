//! Signed-distance primitives and smooth booleans on batched points, in Burn tensor ops so that
//! the parametric head is differentiable like the networks (fitting's autodiff runs through it).
//! Formulas follow the usual distance-bound constructions (spheres, capsules, the two-ratio
//! ellipsoid bound, polynomial smooth minimum).

use burn::prelude::*;

/// A batch of points as three columns [P] (cheaper to combine than [P, 3] slices).
#[derive(Debug, Clone)]
pub struct Points {
    pub x: Tensor<1>,
    pub y: Tensor<1>,
    pub z: Tensor<1>,
}

impl Points {
    pub fn from_rows(points: Tensor<2>) -> Self {
        let [p, _] = points.dims();
        let col = |i: usize| points.clone().slice([0..p, i..i + 1]).reshape([p]);
        Self {
            x: col(0),
            y: col(1),
            z: col(2),
        }
    }

    pub fn into_rows(self) -> Tensor<2> {
        Tensor::stack(vec![self.x, self.y, self.z], 1)
    }

    pub fn len(&self) -> usize {
        self.x.dims()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The points relative to `c`.
    pub fn minus(&self, c: [f32; 3]) -> Self {
        Self {
            x: self.x.clone() - c[0],
            y: self.y.clone() - c[1],
            z: self.z.clone() - c[2],
        }
    }

    /// Mirrored to the +x side (bilateral features are modelled once).
    pub fn abs_x(&self) -> Self {
        Self {
            x: self.x.clone().abs(),
            ..self.clone()
        }
    }

    pub fn norm(&self) -> Tensor<1> {
        (self.x.clone().powf_scalar(2.0)
            + self.y.clone().powf_scalar(2.0)
            + self.z.clone().powf_scalar(2.0))
        .sqrt()
    }
}

pub fn sphere(p: &Points, c: [f32; 3], r: f32) -> Tensor<1> {
    p.minus(c).norm() - r
}

/// Ellipsoid bound k0 (k0 - 1) / k1 with k0 = |q / r|, k1 = |q / r^2|: exact on the surface,
/// within a few per cent of the distance near it for moderate aspect ratios.
pub fn ellipsoid(p: &Points, c: [f32; 3], r: [f32; 3]) -> Tensor<1> {
    let q = p.minus(c);
    let k0 = Points {
        x: q.x.clone() / r[0],
        y: q.y.clone() / r[1],
        z: q.z.clone() / r[2],
    }
    .norm();
    let k1 = Points {
        x: q.x / (r[0] * r[0]),
        y: q.y / (r[1] * r[1]),
        z: q.z / (r[2] * r[2]),
    }
    .norm()
    .clamp_min(1e-6);
    k0.clone() * (k0 - 1.0) / k1
}

/// Capsule of radius `r` around the segment a-b.
pub fn capsule(p: &Points, a: [f32; 3], b: [f32; 3], r: f32) -> Tensor<1> {
    let pa = p.minus(a);
    let ba = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let bb = ba[0] * ba[0] + ba[1] * ba[1] + ba[2] * ba[2];
    let h =
        ((pa.x.clone() * ba[0] + pa.y.clone() * ba[1] + pa.z.clone() * ba[2]) / bb).clamp(0.0, 1.0);
    Points {
        x: pa.x - h.clone() * ba[0],
        y: pa.y - h.clone() * ba[1],
        z: pa.z - h * ba[2],
    }
    .norm()
        - r
}

/// Signed distance to the plane through `c` with unit normal `n` (positive on the normal's side).
pub fn plane(p: &Points, c: [f32; 3], n: [f32; 3]) -> Tensor<1> {
    let q = p.minus(c);
    q.x * n[0] + q.y * n[1] + q.z * n[2]
}

/// Polynomial smooth minimum (union) with blend radius `k`; `min(a, b)` when k = 0.
pub fn smin(a: Tensor<1>, b: Tensor<1>, k: f32) -> Tensor<1> {
    if k <= 0.0 {
        return a.min_pair(b);
    }
    let h = ((b.clone() - a.clone()) / (2.0 * k) + 0.5).clamp(0.0, 1.0);
    b * (1.0 - h.clone()) + a * h.clone() - h.clone() * (1.0 - h) * k
}

/// Smooth maximum (intersection).
pub fn smax(a: Tensor<1>, b: Tensor<1>, k: f32) -> Tensor<1> {
    smin(a.neg(), b.neg(), k).neg()
}

/// Smooth subtraction of `b` from `a`.
pub fn subtract(a: Tensor<1>, b: Tensor<1>, k: f32) -> Tensor<1> {
    smax(a, b.neg(), k)
}

/// A value and its derivative along one coordinate (forward mode), for the Newton inverse of
/// the twists.
#[derive(Debug, Clone)]
pub struct Dual {
    pub v: Tensor<1>,
    pub d: Tensor<1>,
}

impl Dual {
    pub fn times(self, o: Dual) -> Dual {
        Dual {
            v: self.v.clone() * o.v.clone(),
            d: self.d * o.v + self.v * o.d,
        }
    }

    pub fn scale(self, s: Tensor<1>) -> Dual {
        Dual {
            v: self.v * s.clone(),
            d: self.d * s,
        }
    }

    pub fn plus(self, o: Dual) -> Dual {
        Dual {
            v: self.v + o.v,
            d: self.d + o.d,
        }
    }

    /// 1 - self.
    pub fn complement(self) -> Dual {
        Dual {
            v: 1.0 - self.v,
            d: self.d.neg(),
        }
    }
}

/// Smoothstep of (t - a) / (b - a): 0 below a, 1 above b, C1 between (a < b, or a > b for a
/// falling step).
pub fn smoothstep(t: Tensor<1>, a: f32, b: f32) -> Dual {
    let s = 1.0 / (b - a);
    let u = ((t.clone() - a) * s).clamp(0.0, 1.0);
    Dual {
        v: u.clone() * u.clone() * (3.0 - u.clone() * 2.0),
        d: u.clone() * (1.0 - u) * (6.0 * s),
    }
}

/// Linear ramp (t - a) / width clamped to [0, 1], with a per-point width (> 0).
pub fn ramp(t: Tensor<1>, a: f32, width: Tensor<1>) -> Dual {
    let raw = (t - a) / width.clone();
    let inside = raw.clone().greater_elem(0.0).float() * raw.clone().lower_elem(1.0).float();
    Dual {
        v: raw.clamp(0.0, 1.0),
        d: inside / width,
    }
}
