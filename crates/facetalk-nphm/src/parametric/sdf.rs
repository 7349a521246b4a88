//! Signed-distance primitives and smooth booleans, written once over a [`Lane`]: a batch of
//! points as Burn tensors (differentiable, so fitting's autodiff runs through the parametric head
//! like through the networks) or one point as plain `f32` (what meshing and scanning evaluate,
//! point by point on every core, when no gradient is recorded). Formulas follow the usual
//! distance-bound constructions (spheres, capsules, the two-ratio ellipsoid bound, polynomial
//! smooth minimum).

use std::ops::{Add, Div, Mul, Neg, Sub};

use burn::prelude::*;
use burn::tensor::Bool;

/// What the head's formulas compute with: arithmetic with itself and with `f32` constants, and
/// the few element-wise functions they use.
pub trait Lane:
    Clone
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f32, Output = Self>
    + Sub<f32, Output = Self>
    + Mul<f32, Output = Self>
    + Div<f32, Output = Self>
{
    /// A comparison's result.
    type Mask: Clone;
    /// One point, so an iteration can stop where it has converged ([`Lane::negligible`]); a
    /// batch runs every iteration (checking would read the device each step).
    const PER_POINT: bool;

    fn abs(self) -> Self;
    fn sqrt(self) -> Self;
    fn exp(self) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    /// The angle of (x, self) (self is y), as `f32::atan2`.
    fn atan2(self, x: Self) -> Self;
    fn square(self) -> Self;
    fn clamp(self, lo: f32, hi: f32) -> Self;
    fn clamp_min(self, lo: f32) -> Self;
    fn min_pair(self, other: Self) -> Self;
    /// `c - self`.
    fn sub_from(self, c: f32) -> Self;
    fn zeros_like(&self) -> Self;
    /// 1 where lo < self < hi, else 0.
    fn inside(&self, lo: f32, hi: f32) -> Self;
    fn positive(&self) -> Self::Mask;
    /// self <= lo or self >= hi.
    fn outside(&self, lo: &Self, hi: &Self) -> Self::Mask;
    fn not(mask: Self::Mask) -> Self::Mask;
    /// `yes` where `mask` holds, else `self`.
    fn replace_where(self, mask: Self::Mask, yes: Self) -> Self;
    /// |self| <= tol, for a single point; a batch answers false.
    fn negligible(&self, tol: f32) -> bool;
}

impl Lane for Tensor<1> {
    type Mask = Tensor<1, Bool>;
    const PER_POINT: bool = false;

    fn abs(self) -> Self {
        Tensor::abs(self)
    }
    fn sqrt(self) -> Self {
        Tensor::sqrt(self)
    }
    fn exp(self) -> Self {
        Tensor::exp(self)
    }
    fn sin(self) -> Self {
        Tensor::sin(self)
    }
    fn cos(self) -> Self {
        Tensor::cos(self)
    }
    fn atan2(self, x: Self) -> Self {
        Tensor::atan2(self, x)
    }
    fn square(self) -> Self {
        self.powf_scalar(2.0)
    }
    fn clamp(self, lo: f32, hi: f32) -> Self {
        Tensor::clamp(self, lo, hi)
    }
    fn clamp_min(self, lo: f32) -> Self {
        Tensor::clamp_min(self, lo)
    }
    fn min_pair(self, other: Self) -> Self {
        Tensor::min_pair(self, other)
    }
    fn sub_from(self, c: f32) -> Self {
        c - self
    }
    fn zeros_like(&self) -> Self {
        Tensor::zeros_like(self)
    }
    fn inside(&self, lo: f32, hi: f32) -> Self {
        self.clone().greater_elem(lo).float() * self.clone().lower_elem(hi).float()
    }
    fn positive(&self) -> Self::Mask {
        self.clone().greater_elem(0.0)
    }
    fn outside(&self, lo: &Self, hi: &Self) -> Self::Mask {
        self.clone()
            .lower_equal(lo.clone())
            .bool_or(self.clone().greater_equal(hi.clone()))
    }
    fn not(mask: Self::Mask) -> Self::Mask {
        mask.bool_not()
    }
    fn replace_where(self, mask: Self::Mask, yes: Self) -> Self {
        self.mask_where(mask, yes)
    }
    fn negligible(&self, _tol: f32) -> bool {
        false
    }
}

impl Lane for f32 {
    type Mask = bool;
    const PER_POINT: bool = true;

    fn abs(self) -> Self {
        f32::abs(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn exp(self) -> Self {
        f32::exp(self)
    }
    fn sin(self) -> Self {
        f32::sin(self)
    }
    fn cos(self) -> Self {
        f32::cos(self)
    }
    fn atan2(self, x: Self) -> Self {
        f32::atan2(self, x)
    }
    fn square(self) -> Self {
        self * self
    }
    fn clamp(self, lo: f32, hi: f32) -> Self {
        // Not f32::clamp: NaN passes through, as in the tensor version.
        self.max(lo).min(hi)
    }
    fn clamp_min(self, lo: f32) -> Self {
        self.max(lo)
    }
    fn min_pair(self, other: Self) -> Self {
        self.min(other)
    }
    fn sub_from(self, c: f32) -> Self {
        c - self
    }
    fn zeros_like(&self) -> Self {
        0.0
    }
    fn inside(&self, lo: f32, hi: f32) -> Self {
        f32::from(u8::from(*self > lo && *self < hi))
    }
    fn positive(&self) -> bool {
        *self > 0.0
    }
    fn outside(&self, lo: &Self, hi: &Self) -> bool {
        *self <= *lo || *self >= *hi
    }
    fn not(mask: bool) -> bool {
        !mask
    }
    fn replace_where(self, mask: bool, yes: Self) -> Self {
        if mask { yes } else { self }
    }
    fn negligible(&self, tol: f32) -> bool {
        f32::abs(*self) <= tol
    }
}

/// Points as three coordinate lanes: columns [P] of a batch, or one point's x, y, z.
#[derive(Debug, Clone)]
pub struct Points<T> {
    pub x: T,
    pub y: T,
    pub z: T,
}

impl Points<Tensor<1>> {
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
}

impl Points<f32> {
    pub fn new([x, y, z]: [f32; 3]) -> Self {
        Self { x, y, z }
    }

    pub fn to_array(&self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }
}

impl<T: Lane> Points<T> {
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

    pub fn norm(&self) -> T {
        (self.x.clone().square() + self.y.clone().square() + self.z.clone().square()).sqrt()
    }
}

pub fn sphere<T: Lane>(p: &Points<T>, c: [f32; 3], r: f32) -> T {
    p.minus(c).norm() - r
}

/// Ellipsoid bound k0 (k0 - 1) / k1 with k0 = |q / r|, k1 = |q / r^2|: exact on the surface,
/// within a few per cent of the distance near it for moderate aspect ratios.
pub fn ellipsoid<T: Lane>(p: &Points<T>, c: [f32; 3], r: [f32; 3]) -> T {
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
pub fn capsule<T: Lane>(p: &Points<T>, a: [f32; 3], b: [f32; 3], r: f32) -> T {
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
pub fn plane<T: Lane>(p: &Points<T>, c: [f32; 3], n: [f32; 3]) -> T {
    let q = p.minus(c);
    q.x * n[0] + q.y * n[1] + q.z * n[2]
}

/// Polynomial smooth minimum (union) with blend radius `k`; `min(a, b)` when k = 0.
pub fn smin<T: Lane>(a: T, b: T, k: f32) -> T {
    if k <= 0.0 {
        return a.min_pair(b);
    }
    let h = ((b.clone() - a.clone()) / (2.0 * k) + 0.5).clamp(0.0, 1.0);
    b * h.clone().sub_from(1.0) + a * h.clone() - h.clone() * h.sub_from(1.0) * k
}

/// Smooth maximum (intersection).
pub fn smax<T: Lane>(a: T, b: T, k: f32) -> T {
    -smin(-a, -b, k)
}

/// Smooth subtraction of `b` from `a`.
pub fn subtract<T: Lane>(a: T, b: T, k: f32) -> T {
    smax(a, -b, k)
}

/// A value and its derivative along one coordinate (forward mode), for the Newton inverse of
/// the twists.
#[derive(Debug, Clone)]
pub struct Dual<T> {
    pub v: T,
    pub d: T,
}

impl<T: Lane> Dual<T> {
    pub fn times(self, o: Dual<T>) -> Dual<T> {
        Dual {
            v: self.v.clone() * o.v.clone(),
            d: self.d * o.v + self.v * o.d,
        }
    }

    pub fn scale(self, s: T) -> Dual<T> {
        Dual {
            v: self.v * s.clone(),
            d: self.d * s,
        }
    }

    pub fn plus(self, o: Dual<T>) -> Dual<T> {
        Dual {
            v: self.v + o.v,
            d: self.d + o.d,
        }
    }

    /// 1 - self.
    pub fn complement(self) -> Dual<T> {
        Dual {
            v: self.v.sub_from(1.0),
            d: -self.d,
        }
    }
}

/// Smoothstep of (t - a) / (b - a): 0 below a, 1 above b, C1 between (a < b, or a > b for a
/// falling step).
pub fn smoothstep<T: Lane>(t: T, a: f32, b: f32) -> Dual<T> {
    let s = 1.0 / (b - a);
    let u = ((t - a) * s).clamp(0.0, 1.0);
    Dual {
        v: u.clone() * u.clone() * (u.clone() * 2.0).sub_from(3.0),
        d: u.clone() * u.sub_from(1.0) * (6.0 * s),
    }
}

/// Linear ramp (t - a) / width clamped to [0, 1], with a per-point width (> 0).
pub fn ramp<T: Lane>(t: T, a: f32, width: T) -> Dual<T> {
    let raw = (t - a) / width.clone();
    let inside = raw.inside(0.0, 1.0);
    Dual {
        v: raw.clamp(0.0, 1.0),
        d: inside / width,
    }
}
