//! Forward-mode derivatives through the parametric head's formulas: one point's value with its
//! derivatives along `N` directions, as a [`Lane`]. Fitting's code gradient (Eq. 17) without a
//! tape: the 8 expression parameters seeded as directions through the backward map give the
//! canonical point's Jacobian, the canonical point's 3 coordinates through the canonical SDF give
//! its spatial gradient, and the chain rule joins them ([`super::HostParametricSdf`]).
//!
//! Values are computed by the same `f32` operations as the `f32` lane, so they are bit-equal to
//! the per-point path; derivatives follow the tensor lane's autodiff (at a kink, e.g. `abs` at
//! 0, either side's slope; such points have measure zero).

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::sdf::Lane;

/// A value and its derivatives along `N` directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tangent<const N: usize> {
    pub v: f32,
    pub d: [f32; N],
}

impl<const N: usize> Tangent<N> {
    /// A value that depends on none of the directions.
    pub fn constant(v: f32) -> Self {
        Self { v, d: [0.0; N] }
    }

    /// The `k`-th direction itself.
    pub fn seed(v: f32, k: usize) -> Self {
        let mut d = [0.0; N];
        d[k] = 1.0;
        Self { v, d }
    }

    /// `f(self)` with value `v` and slope `f'(self) = slope`.
    fn chain(self, v: f32, slope: f32) -> Self {
        Self {
            v,
            d: self.d.map(|d| d * slope),
        }
    }

    fn zip(self, o: Self, v: f32, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut d = self.d;
        for (a, b) in d.iter_mut().zip(o.d) {
            *a = f(*a, b);
        }
        Self { v, d }
    }
}

impl<const N: usize> Add for Tangent<N> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        self.zip(o, self.v + o.v, |a, b| a + b)
    }
}

impl<const N: usize> Sub for Tangent<N> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        self.zip(o, self.v - o.v, |a, b| a - b)
    }
}

impl<const N: usize> Mul for Tangent<N> {
    type Output = Self;
    #[allow(clippy::suspicious_arithmetic_impl)] // the product rule
    fn mul(self, o: Self) -> Self {
        let (u, w) = (self.v, o.v);
        self.zip(o, u * w, |a, b| a * w + u * b)
    }
}

impl<const N: usize> Div for Tangent<N> {
    type Output = Self;
    #[allow(clippy::suspicious_arithmetic_impl)] // the quotient rule
    fn div(self, o: Self) -> Self {
        let q = self.v / o.v;
        let w = o.v;
        self.zip(o, q, |a, b| (a - q * b) / w)
    }
}

impl<const N: usize> Neg for Tangent<N> {
    type Output = Self;
    fn neg(self) -> Self {
        self.chain(-self.v, -1.0)
    }
}

impl<const N: usize> Add<f32> for Tangent<N> {
    type Output = Self;
    fn add(self, c: f32) -> Self {
        Self {
            v: self.v + c,
            d: self.d,
        }
    }
}

impl<const N: usize> Sub<f32> for Tangent<N> {
    type Output = Self;
    fn sub(self, c: f32) -> Self {
        Self {
            v: self.v - c,
            d: self.d,
        }
    }
}

impl<const N: usize> Mul<f32> for Tangent<N> {
    type Output = Self;
    fn mul(self, c: f32) -> Self {
        self.chain(self.v * c, c)
    }
}

impl<const N: usize> Div<f32> for Tangent<N> {
    type Output = Self;
    fn div(self, c: f32) -> Self {
        Self {
            v: self.v / c,
            d: self.d.map(|d| d / c),
        }
    }
}

impl<const N: usize> Lane for Tangent<N> {
    type Mask = bool;
    const PER_POINT: bool = true;

    fn abs(self) -> Self {
        self.chain(self.v.abs(), sign(self.v))
    }
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        // sqrt's slope is unbounded at 0: a point exactly there gets none.
        self.chain(s, if s > 0.0 { 0.5 / s } else { 0.0 })
    }
    fn exp(self) -> Self {
        let e = self.v.exp();
        self.chain(e, e)
    }
    fn sin(self) -> Self {
        self.chain(self.v.sin(), self.v.cos())
    }
    fn cos(self) -> Self {
        self.chain(self.v.cos(), -self.v.sin())
    }
    fn atan2(self, x: Self) -> Self {
        let (y, xv) = (self.v, x.v);
        let r2 = xv * xv + y * y;
        let inv = if r2 > 0.0 { 1.0 / r2 } else { 0.0 };
        self.zip(x, y.atan2(xv), |dy, dx| (xv * dy - y * dx) * inv)
    }
    fn square(self) -> Self {
        self.chain(self.v * self.v, 2.0 * self.v)
    }
    fn clamp(self, lo: f32, hi: f32) -> Self {
        let v = self.v.max(lo).min(hi);
        self.chain(v, pass(self.v >= lo && self.v <= hi))
    }
    fn clamp_min(self, lo: f32) -> Self {
        self.chain(self.v.max(lo), pass(self.v >= lo))
    }
    fn min_pair(self, other: Self) -> Self {
        if other.v < self.v { other } else { self }
    }
    fn sub_from(self, c: f32) -> Self {
        self.chain(c - self.v, -1.0)
    }
    fn zeros_like(&self) -> Self {
        Self::constant(0.0)
    }
    fn inside(&self, lo: f32, hi: f32) -> Self {
        Self::constant(self.v.inside(lo, hi))
    }
    fn positive(&self) -> bool {
        self.v > 0.0
    }
    fn outside(&self, lo: &Self, hi: &Self) -> bool {
        self.v <= lo.v || self.v >= hi.v
    }
    fn not(mask: bool) -> bool {
        !mask
    }
    fn replace_where(self, mask: bool, yes: Self) -> Self {
        if mask { yes } else { self }
    }
    fn negligible(&self, tol: f32) -> bool {
        self.v.abs() <= tol
    }
}

/// sign(v), 0 at 0 (the tensor lane's `abs` slope).
fn sign(v: f32) -> f32 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn pass(yes: bool) -> f32 {
    if yes { 1.0 } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each operation's derivative against a central difference in f64 of the same formula.
    #[test]
    fn derivatives_match_finite_differences() {
        type F = fn(Tangent<2>, Tangent<2>) -> Tangent<2>;
        type G = fn(f64, f64) -> f64;
        let cases: [(&str, F, G); 9] = [
            ("mul", |a, b| a * b, |a, b| a * b),
            ("div", |a, b| a / b, |a, b| a / b),
            ("sqrt", |a, b| (a * a + b).sqrt(), |a, b| (a * a + b).sqrt()),
            ("exp", |a, b| (a - b).exp(), |a, b| (a - b).exp()),
            ("sin", |a, b| (a * b).sin(), |a, b| (a * b).sin()),
            ("cos", |a, b| (a + b).cos(), |a, b| (a + b).cos()),
            ("atan2", |a, b| a.atan2(b), f64::atan2),
            (
                "square",
                |a, b| (a - b).square() * 3.0,
                |a, b| (a - b).powi(2) * 3.0,
            ),
            (
                "abs",
                |a, b| (a - b).abs().sub_from(2.0),
                |a, b| 2.0 - (a - b).abs(),
            ),
        ];
        for (a, b) in [(0.7f32, 1.3f32), (-0.4, 0.9), (1.1, -0.6)] {
            let (ta, tb) = (Tangent::<2>::seed(a, 0), Tangent::<2>::seed(b, 1));
            for (name, f, g) in cases {
                let out = f(ta, tb);
                let (a, b, h) = (a as f64, b as f64, 1e-6);
                let da = (g(a + h, b) - g(a - h, b)) / (2.0 * h);
                let db = (g(a, b + h) - g(a, b - h)) / (2.0 * h);
                assert!((out.v as f64 - g(a, b)).abs() < 1e-6, "{name} value");
                for (got, want) in out.d.iter().zip([da, db]) {
                    assert!(
                        (*got as f64 - want).abs() < 1e-4 * (1.0 + want.abs()),
                        "{name} at ({a}, {b}): {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn clamps_and_minima_pass_the_derivative_of_the_branch_taken() {
        let x = Tangent::<1>::seed(0.5, 0);
        assert_eq!(x.clamp(0.0, 1.0).d, [1.0]);
        assert_eq!(x.clamp(0.6, 1.0), Tangent { v: 0.6, d: [0.0] });
        assert_eq!(x.clamp_min(0.7).d, [0.0]);
        let y = Tangent::<1>::constant(0.2);
        assert_eq!(x.min_pair(y), y);
        assert_eq!(y.min_pair(x), y);
        assert_eq!(x.inside(0.0, 1.0), Tangent::constant(1.0));
    }
}
