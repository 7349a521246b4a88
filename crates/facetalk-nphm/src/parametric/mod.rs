//! A parametric head: an analytic signed-distance head with named identity and expression
//! parameters, behind the same [`HeadModel`] interface as the two NPHMs, so that every stage
//! (fitting, meshing, animation) runs on it unchanged and is measured against exact truth
//! (docs/synthetic.md).
//!
//! Canonical space is NPHM's (1 unit = 0.25 m, y up, the face looks along +z) and, as in NPHM,
//! the canonical expression has the mouth slightly open, so that one canonical mesh has both
//! lips and the fixed-topology path can open and close them. An expression is a deformation of
//! canonical space built from three invertible pieces, each explicit posed -> canonical
//! ([`backward`]):
//! - local displacements (lip rounding, spreading, pressing, lower-lip tuck, brows), small and
//!   smooth enough for a fixed-point inverse;
//! - the jaw: a rotation about the hinge axis (x-parallel, in front of the ears) whose angle
//!   depends on the angle around that axis: the lower face turns rigidly, a ramp across the lip
//!   gap opens or closes it, the cheeks stretch over a wide ramp;
//! - the eyelids: the same construction about each eyeball's axis, turning the upper lid over
//!   the (rotation-invariant) eyeball.
//!
//! A twist keeps the distance from its axis and the coordinate along it, so its inverse is a 1-D
//! monotone solve (Newton, [`forward`]). Posed SDF = canonical SDF at the backward-mapped points.

pub mod sdf;
pub mod tangent;

use burn::prelude::*;
use facetalk_kernels::activation::{host_evaluable, is_flex};
use facetalk_tensor::HostTensor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{NphmError, Result};
use crate::head::{
    Deformation, EvalOptions, ExpressionState, HeadModel, IdentityState, ModelInfo, MouthGeometry,
    Variant, check_code, check_code_rows, check_points, chunked,
};
use crate::host::{PosedSdfGradient, PosedSdfWithGradient};
use sdf::{
    Dual, Lane, Points, capsule, ellipsoid, plane, ramp, smax, smin, smoothstep, sphere, subtract,
};
use tangent::Tangent;

/// Identity parameters, nominally in [-1, 1] (0: the average head).
pub const IDENTITY_PARAMETERS: [&str; 10] = [
    "head_width",
    "head_length",
    "head_height",
    "jaw_width",
    "chin_length",
    "nose_length",
    "nose_width",
    "lip_thickness",
    "eye_spacing",
    "ear_size",
];

/// Expression parameters: [0, 1] except `brow_raise` in [-1, 1]; all zero is the relaxed face
/// with closed lips and open eyes.
pub const EXPRESSION_PARAMETERS: [&str; 8] = [
    "jaw_open",
    "lip_press",
    "lip_round",
    "lip_spread",
    "lip_tuck",
    "blink_left",
    "blink_right",
    "brow_raise",
];

pub const JAW_OPEN: usize = 0;
pub const LIP_PRESS: usize = 1;
pub const LIP_ROUND: usize = 2;
pub const LIP_SPREAD: usize = 3;
pub const LIP_TUCK: usize = 4;
pub const BLINK_LEFT: usize = 5;
pub const BLINK_RIGHT: usize = 6;
pub const BROW_RAISE: usize = 7;

/// Millimetres in NPHM units.
pub const MM: f32 = 0.004;

/// The jaw hinge axis (y, z), parallel to x.
pub const HINGE: [f32; 2] = [-0.03, -0.02];
/// The mouth as the lip-sync metrics see it: the hinge, and the mouth centre of the closed pose.
pub const MOUTH: MouthGeometry = MouthGeometry {
    hinge: HINGE,
    centre: [0.0, -0.207, 0.233],
    mm: MM,
};
/// Mouth line (upper lip's lower edge) at the front, closed pose.
const MOUTH_Y: f32 = -0.21;
const MOUTH_Z: f32 = 0.235;
/// Distance of the lips' centres from the hinge (their fronts are ~7 mm further).
const LIP_RADIUS: f32 = 0.285;
/// Lip gap of the canonical expression at the lip front (mm), and posed at rest / pressed.
const CANONICAL_GAP_MM: f32 = 10.0;
const REST_GAP_MM: f32 = 1.2;
const PRESSED_GAP_MM: f32 = 0.15;
/// Most the lower lip turns against the jaw under `lip_press` (radians; ~15 mm at the lips):
/// the chin ramp below the lip then keeps the twist monotone.
const LIP_COMPENSATION_RAD: f32 = 0.05;
/// Jaw rotation at `jaw_open` = 1 (radians; ~22 mm at the lips).
const JAW_OPEN_RAD: f32 = 0.28;
/// Eyes: radius, open upper-lid edge and lower-lid edge (angle about the eye's axis from +z
/// towards +y).
const EYE_RADIUS: f32 = 0.048;
const LID_OPEN: f32 = 0.30;
const LID_LOWER: f32 = -0.38;

/// Identity-dependent dimensions (canonical space), from the identity parameters.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    head: [f32; 3],
    jaw_width: f32,
    chin_drop: f32,
    nose_length: f32,
    nose_width: f32,
    lip_thickness: f32,
    eye_x: f32,
    ear_scale: f32,
}

impl Geometry {
    pub fn new(p: &[f32]) -> Self {
        let at = |i: usize| p.get(i).copied().unwrap_or(0.0);
        Self {
            head: [1.0 + 0.07 * at(0), 1.0 + 0.05 * at(2), 1.0 + 0.07 * at(1)],
            jaw_width: 1.0 + 0.12 * at(3),
            chin_drop: 0.02 * at(4),
            nose_length: 0.018 * at(5),
            nose_width: 1.0 + 0.15 * at(6),
            lip_thickness: 1.0 + 0.2 * at(7),
            eye_x: 0.122 * (1.0 + 0.06 * at(8)),
            ear_scale: 1.0 + 0.15 * at(9),
        }
    }

    fn eye_centre(&self, side: f32) -> [f32; 3] {
        [side * self.eye_x, 0.072, 0.098]
    }

    fn mouth_half_width(&self) -> f32 {
        0.068
    }
}

/// Angle of the mouth line about the hinge, the lip front's distance from it, and the canonical
/// gap as an angle.
fn mouth_angles() -> (f32, f32, f32) {
    let (dy, dz) = (MOUTH_Y - HINGE[0], MOUTH_Z - HINGE[1]);
    let r = (dy * dy + dz * dz).sqrt();
    (dy.atan2(dz), r, CANONICAL_GAP_MM * MM / r)
}

/// Rotates the (y, z) of `p` by `angle` (radians, from +z towards +y) about the x-parallel axis
/// through (y, z) = `axis`.
fn rotate_yz<T: Lane>(p: &Points<T>, axis: [f32; 2], angle: f32) -> Points<T> {
    let (s, c) = angle.sin_cos();
    let (y, z) = (p.y.clone() - axis[0], p.z.clone() - axis[1]);
    Points {
        x: p.x.clone(),
        y: y.clone() * c + z.clone() * s + axis[0],
        z: z * c - y * s + axis[1],
    }
}

/// Canonical SDF of the head with geometry `g` at `p` (negative inside).
pub fn canonical_sdf<T: Lane>(p: &Points<T>, g: &Geometry) -> T {
    let (_, _, gap) = mouth_angles();
    let m = p.abs_x();
    let [hw, hh, hl] = g.head;
    let lt = g.lip_thickness;

    // Upper head: cranium, brow ridge, cheekbones, midface, nose.
    let cranium = ellipsoid(p, [0.0, 0.10, -0.19], [0.285 * hw, 0.37 * hh, 0.41 * hl]);
    let brow = ellipsoid(p, [0.0, 0.145, 0.135], [0.17 * hw, 0.035, 0.065]);
    let cheek = ellipsoid(&m, [0.14 * hw, -0.01, 0.085], [0.085, 0.07, 0.08]);
    let midface = ellipsoid(p, [0.0, -0.07, 0.03], [0.23 * hw, 0.22, 0.195]);
    let mut head = smin(cranium, brow, 0.03);
    head = smin(head, midface, 0.04);
    head = smin(head, cheek, 0.03);
    let tip = [0.0, -0.035, 0.255 + g.nose_length];
    let nose = smin(
        capsule(p, [0.0, 0.05, 0.195], tip, 0.024),
        sphere(p, tip, 0.028),
        0.01,
    );
    let alar = ellipsoid(p, [0.0, -0.06, 0.215], [0.05 * g.nose_width, 0.028, 0.04]);
    head = smin(head, smin(nose, alar, 0.015), 0.015);
    // Lips: centred on the mouth line's ray from the hinge, so the cavity cuts each to a flat
    // inner face on its edge of the gap band and closed lips meet along a seam.
    let (phi_m, _, _) = mouth_angles();
    let on_ray = |phi: f32, r: f32| [0.0, HINGE[0] + r * phi.sin(), HINGE[1] + r * phi.cos()];
    let lip_radii = [0.074, 0.019 * lt, 0.027 * lt];
    let upper_lip = ellipsoid(p, on_ray(phi_m + 0.012, LIP_RADIUS), lip_radii);
    head = smin(head, upper_lip, 0.012);

    // Lower face, modelled closed and turned down by the canonical gap about the hinge.
    let j = rotate_yz(p, HINGE, gap);
    let jm = j.abs_x();
    let jw = g.jaw_width;
    let chin_y = -0.31 - g.chin_drop;
    let jaw = capsule(
        &jm,
        [0.175 * jw, -0.13, -0.07],
        [0.05, chin_y + 0.01, 0.08],
        0.075,
    );
    let chin = ellipsoid(&j, [0.0, chin_y, 0.10], [0.072 * jw, 0.07, 0.07]);
    let mentum = ellipsoid(
        &j,
        [0.0, -0.26 - 0.5 * g.chin_drop, 0.12],
        [0.10, 0.07, 0.075],
    );
    let lower_lip = ellipsoid(&j, on_ray(phi_m - 0.012, LIP_RADIUS), lip_radii);
    let lower = smin(smin(smin(jaw, chin, 0.04), mentum, 0.03), lower_lip, 0.012);
    head = smin(head, lower, 0.03);

    // Neck stump, cut flat above the box's floor.
    let neck = capsule(p, [0.0, -0.15, -0.20], [0.0, -0.8, -0.24], 0.19);
    head = smin(head, neck, 0.06);
    head = smax(head, -(p.y.clone() + 0.47), 0.01);

    // Eye sockets, eyeballs, lids.
    let ec = g.eye_centre(1.0);
    let socket = ellipsoid(&m, [ec[0], 0.075, 0.17], [0.068, 0.046, 0.06]);
    head = subtract(head, socket, 0.015);
    let eyeball = sphere(&m, ec, EYE_RADIUS);
    // Lids 3.5 mm thick: a closed lid stands out from the eyeball, as a blink does on a scan.
    let shell = sphere(&m, ec, EYE_RADIUS + 0.009).abs() - 0.007;
    let normal = |a: f32| [0.0, a.cos(), -a.sin()];
    let upper_lid = smax(shell.clone(), -plane(&m, ec, normal(LID_OPEN)), 0.003);
    let lower_lid = smax(shell, plane(&m, ec, normal(LID_LOWER)), 0.003);
    head = smin(head, eyeball, 0.002);
    head = smin(head, smin(upper_lid, lower_lid, 0.002), 0.004);

    // Ears with a concha.
    let es = g.ear_scale;
    let ear_x = 0.262 * hw;
    let ear = subtract(
        ellipsoid(&m, [ear_x, -0.02, -0.035], [0.022, 0.068 * es, 0.042 * es]),
        ellipsoid(
            &m,
            [ear_x + 0.02, -0.03, -0.03],
            [0.014, 0.03 * es, 0.022 * es],
        ),
        0.006,
    );
    head = smin(head, ear, 0.012);

    // Oral cavity: the band between the lips (angles about the hinge), to a depth behind them.
    let (dy, dz) = (p.y.clone() - HINGE[0], p.z.clone() - HINGE[1]);
    let r = (dy.clone().square() + dz.clone().square()).sqrt();
    let phi = dy.atan2(dz);
    let cavity = smax(
        smax(
            r.clone() * (phi.clone() - phi_m),
            r.clone() * phi.sub_from(phi_m - gap),
            0.004,
        ),
        smax(r.sub_from(0.22), m.x.clone() - g.mouth_half_width(), 0.006),
        0.004,
    );
    subtract(head, cavity, 0.003)
}

/// The columns of per-point expression parameters [P, n].
fn columns(e: &Tensor<2>) -> Vec<Tensor<1>> {
    let [p, n] = e.dims();
    (0..n)
        .map(|k| e.clone().slice([0..p, k..k + 1]).reshape([p]))
        .collect()
}

fn gauss<T: Lane>(p: &Points<T>, c: [f32; 3], s: [f32; 3]) -> T {
    let q = p.minus(c);
    (-((q.x / s[0]).square() + (q.y / s[1]).square() + (q.z / s[2]).square())).exp()
}

/// The local displacement field D(x) (posed space) of the expression `e` (one lane per
/// parameter).
fn local_displacement<T: Lane>(p: &Points<T>, e: &[T]) -> Points<T> {
    let mouth = gauss(p, [0.0, MOUTH_Y, 0.21], [0.10, 0.05, 0.07]);
    let lower_lip = gauss(p, [0.0, MOUTH_Y - 0.022, 0.21], [0.08, 0.025, 0.05]);
    let brows = gauss(p, [0.0, 0.15, 0.17], [0.16, 0.05, 0.08]);
    let round = e[LIP_ROUND].clone() * mouth.clone();
    let spread = e[LIP_SPREAD].clone() * mouth.clone();
    let press = e[LIP_PRESS].clone() * mouth;
    let tuck = e[LIP_TUCK].clone() * lower_lip;
    let brow = e[BROW_RAISE].clone() * brows;
    Points {
        x: p.x.clone() * (spread.clone() * 0.22 - round.clone() * 0.35),
        y: spread.clone() * 0.004 + tuck.clone() * 0.008 + brow.clone() * 0.02,
        z: round * 0.012 - spread * 0.006 - press * 0.005 - tuck * 0.014 + brow * 0.006,
    }
}

/// A rotation about an x-parallel axis whose angle depends on the angle around the axis: the map
/// keeps the distance from the axis and x, so it is a 1-D map of the angle.
struct Twist<T, F> {
    axis: [f32; 2],
    /// Per point: a bound on |angle| (brackets the inverse).
    bound: T,
    /// Rotation (radians) and its derivative at a posed angle.
    angle: F,
}

/// Newton's residual (radians) at which a single point stops: ~1 ulp of an angle near 2, 25 nm
/// at the lips.
const NEWTON_TOLERANCE: f32 = 2.5e-7;
/// The fixed-point step (NPHM units) at which a single point stops: ~1 ulp at 0.5.
const FIXED_POINT_TOLERANCE: f32 = 1e-7;

impl<T: Lane, F: Fn(T) -> Dual<T>> Twist<T, F> {
    fn polar(&self, p: &Points<T>) -> (T, T) {
        let (dy, dz) = (p.y.clone() - self.axis[0], p.z.clone() - self.axis[1]);
        let r = (dy.clone().square() + dz.clone().square()).sqrt();
        (r, dy.atan2(dz))
    }

    fn place(&self, p: &Points<T>, r: T, angle: T) -> Points<T> {
        Points {
            x: p.x.clone(),
            y: r.clone() * angle.clone().sin() + self.axis[0],
            z: r * angle.cos() + self.axis[1],
        }
    }

    /// Posed -> canonical: a + angle(a).
    fn backward(&self, p: &Points<T>) -> Points<T> {
        let (r, a) = self.polar(p);
        let turn = (self.angle)(a.clone()).v;
        self.place(p, r, a + turn)
    }

    /// Canonical -> posed: solves f(a) = a + angle(a) - a_c = 0. The root lies in
    /// [a_c - bound, a_c + bound] and f increases there, so Newton steps are kept in a bracket
    /// that shrinks with every evaluation, bisecting where a step would leave it (plain Newton
    /// cycles on the S-shaped ramps).
    fn forward(&self, p: &Points<T>, iterations: usize) -> Points<T> {
        let (r, target) = self.polar(p);
        let mut lo = target.clone() - self.bound.clone();
        let mut hi = target.clone() + self.bound.clone();
        let mut a = target.clone();
        for _ in 0..iterations {
            let turn = (self.angle)(a.clone());
            let f = a.clone() + turn.v - target.clone();
            if T::PER_POINT && f.negligible(NEWTON_TOLERANCE) {
                break;
            }
            let above = f.positive();
            hi = hi.replace_where(above.clone(), a.clone());
            lo = lo.replace_where(T::not(above), a.clone());
            let df = (turn.d + 1.0).clamp_min(0.05);
            let step = a - f / df;
            let outside = step.outside(&lo, &hi);
            a = step.replace_where(outside, (lo.clone() + hi.clone()) * 0.5);
        }
        self.place(p, r, a)
    }
}

/// The jaw twist of expression `e`. The lower face turns by the jaw angle J (plus the rest gap,
/// less the canonical gap); `lip_press` turns the lower lip back up against it by C, bounded so
/// the map stays monotone, leaving the lips a gap G = J + rest - C. A steep ramp across that gap
/// at the mouth, a wide one over the cheeks, off at the throat.
fn jaw_twist<T: Lane>(p: &Points<T>, e: &[T]) -> Twist<T, impl Fn(T) -> Dual<T>> {
    let (phi_m, r_lip, gap_c) = mouth_angles();
    let (rest, pressed) = (REST_GAP_MM * MM / r_lip, PRESSED_GAP_MM * MM / r_lip);
    let jaw: T = e[JAW_OPEN].clone() * JAW_OPEN_RAD + (rest - pressed);
    let press =
        (e[LIP_PRESS].clone() * jaw.clone()).clamp(-LIP_COMPENSATION_RAD, LIP_COMPENSATION_RAD);
    let gap = (jaw.clone() - press.clone() + pressed).clamp_min(0.5 * pressed);
    let jaw = jaw + pressed - gap_c;
    let ax = p.x.clone().abs();
    let lateral = smoothstep(ax.clone(), 0.17, 0.26).complement().v;
    let narrow = smoothstep(ax, 0.05, 0.10).complement().v;
    let bound = (jaw.clone().abs() + press.clone().abs()) * lateral.clone();
    let angle = move |phi: T| {
        let band = ramp(-phi.clone(), -phi_m, gap.clone());
        let band = Dual {
            d: -band.d,
            v: band.v,
        };
        // 1 below the lower lip (posed), 0 over it and above.
        let chin = smoothstep(phi.clone() - phi_m + gap.clone(), -0.07, -0.19);
        let lips = band.times(
            Dual {
                v: jaw.clone() - press.clone(),
                d: jaw.zeros_like(),
            }
            .plus(chin.scale(press.clone())),
        );
        let wide = smoothstep(phi.clone(), phi_m - 0.25, phi_m + 0.12)
            .complement()
            .scale(jaw.clone());
        let mix = lips
            .scale(narrow.clone())
            .plus(wide.scale(narrow.clone().sub_from(1.0)));
        smoothstep(phi, -1.78, -1.30)
            .times(mix)
            .scale(lateral.clone())
    };
    Twist {
        axis: HINGE,
        bound,
        angle,
    }
}

/// The upper-lid twist of one eye (`side` +1: the subject's left, +x).
fn lid_twist<T: Lane>(
    p: &Points<T>,
    e: &[T],
    g: &Geometry,
    side: f32,
) -> Twist<T, impl Fn(T) -> Dual<T>> {
    let c = g.eye_centre(side);
    let blink = e[if side > 0.0 { BLINK_LEFT } else { BLINK_RIGHT }].clone();
    let travel = LID_OPEN - LID_LOWER - 0.02;
    // The open band narrows to its 0.02 floor at blink 1 and stays there beyond, while the lid
    // keeps turning: a code past 1 over-closes instead of folding back to an open eye, whose
    // landmarks would then match an open scan again (a false minimum for fitting).
    let closing: T = blink.clone().sub_from(1.0) * travel;
    let band = closing.clamp_min(0.0) + 0.02;
    let (dy, dz) = (p.y.clone() - c[1], p.z.clone() - c[2]);
    let r = (dy.square() + dz.square()).sqrt();
    let radial = smoothstep(r, EYE_RADIUS + 0.018, EYE_RADIUS + 0.036).complement();
    let lateral = smoothstep((p.x.clone() - c[0]).abs(), 0.055, 0.08).complement();
    let amount = blink * travel * radial.v * lateral.v;
    let bound = amount.clone().abs();
    let angle = move |psi: T| {
        // 0 below the lower lid, a ramp across the open eye, 1 over the lid, off behind the eye.
        let back = smoothstep(psi.clone(), 2.2, 2.9).complement();
        ramp(psi, LID_LOWER, band.clone())
            .times(back)
            .scale(amount.clone())
    };
    Twist {
        axis: [c[1], c[2]],
        bound,
        angle,
    }
}

/// Posed -> canonical points for expressions `e` (one lane per parameter).
pub fn backward<T: Lane>(p: &Points<T>, e: &[T], g: &Geometry) -> Points<T> {
    let d = local_displacement(p, e);
    let x1 = Points {
        x: p.x.clone() - d.x,
        y: p.y.clone() - d.y,
        z: p.z.clone() - d.z,
    };
    let x2 = jaw_twist(&x1, e).backward(&x1);
    let x3 = lid_twist(&x2, e, g, 1.0).backward(&x2);
    lid_twist(&x3, e, g, -1.0).backward(&x3)
}

/// Canonical -> posed points (the inverse of [`backward`], iterated to float precision).
pub fn forward<T: Lane>(c: &Points<T>, e: &[T], g: &Geometry) -> Points<T> {
    const NEWTON: usize = 20;
    const FIXED_POINT: usize = 24;
    let x3 = lid_twist(c, e, g, -1.0).forward(c, NEWTON);
    let x2 = lid_twist(&x3, e, g, 1.0).forward(&x3, NEWTON);
    let x1 = jaw_twist(&x2, e).forward(&x2, NEWTON);
    // x = x1 + D(x): a contraction (|grad D| < 0.6).
    let mut x = x1.clone();
    for _ in 0..FIXED_POINT {
        let d = local_displacement(&x, e);
        let next = Points {
            x: x1.x.clone() + d.x,
            y: x1.y.clone() + d.y,
            z: x1.z.clone() + d.z,
        };
        let settled = T::PER_POINT
            && (next.x.clone() - x.x).negligible(FIXED_POINT_TOLERANCE)
            && (next.y.clone() - x.y).negligible(FIXED_POINT_TOLERANCE)
            && (next.z.clone() - x.z).negligible(FIXED_POINT_TOLERANCE);
        x = next;
        if settled {
            break;
        }
    }
    x
}

/// `f` of every row of `rows` [P, W] as [P, N] ([P] when N = 1), in parallel on the host: the
/// per-point path, where each point's iterations stop once converged.
fn per_row<const N: usize, const D: usize>(
    rows: Tensor<2>,
    f: impl Fn(&[f32]) -> [f32; N] + Sync,
) -> Tensor<D> {
    const ROWS_PER_TASK: usize = 512;
    let [p, width] = rows.dims();
    let device = rows.device();
    let values = HostTensor::from_tensor(rows).data;
    let mut out = vec![0.0f32; p * N];
    if width > 0 {
        out.par_chunks_mut(ROWS_PER_TASK * N)
            .zip(values.par_chunks(ROWS_PER_TASK * width))
            .for_each(|(out, rows)| {
                for (o, r) in out.chunks_exact_mut(N).zip(rows.chunks_exact(width)) {
                    o.copy_from_slice(&f(r));
                }
            });
    }
    let shape: Vec<usize> = if D == 1 { vec![p] } else { vec![p, N] };
    Tensor::from_data(TensorData::new(out, shape), &device)
}

const EXPRESSION_DIM: usize = EXPRESSION_PARAMETERS.len();

/// Fitting's SDF term for one identity on the host, point by point on every core: the posed SDF
/// (bit-equal to the per-point path) and dL/dcodes by forward mode ([`tangent`]).
#[derive(Debug, Clone)]
pub struct HostParametricSdf {
    geometry: Geometry,
}

impl PosedSdfWithGradient for HostParametricSdf {
    fn evaluate(
        &self,
        points: &[f32],
        frame: &[u32],
        codes: &[f32],
        slope: Option<&(dyn Fn(f32) -> f32 + Sync)>,
    ) -> PosedSdfGradient {
        const POINTS_PER_TASK: usize = 512;
        let g = &self.geometry;
        let n = EXPRESSION_DIM;
        let gradient_len = slope.map_or(0, |_| codes.len());
        let parts: Vec<(Vec<f32>, Vec<f32>)> = points
            .par_chunks(POINTS_PER_TASK * 3)
            .zip(frame.par_chunks(POINTS_PER_TASK))
            .map(|(points, frame)| {
                let mut sdf = Vec::with_capacity(frame.len());
                let mut gradient = vec![0.0f32; gradient_len];
                for (x, &f) in points.chunks_exact(3).zip(frame) {
                    let rows = f as usize * n..(f as usize + 1) * n;
                    let x = [x[0], x[1], x[2]];
                    let Some(slope) = slope else {
                        sdf.push(canonical_sdf(
                            &backward(&Points::new(x), &codes[rows], g),
                            g,
                        ));
                        continue;
                    };
                    let (v, dv) = sdf_with_code_gradient(x, &codes[rows.clone()], g);
                    let w = slope(v);
                    for (acc, d) in gradient[rows].iter_mut().zip(dv) {
                        *acc += w * d;
                    }
                    sdf.push(v);
                }
                (sdf, gradient)
            })
            .collect();
        // Partial sums added in task order: the same on any number of threads.
        let mut out = PosedSdfGradient {
            sdf: Vec::with_capacity(frame.len()),
            codes: vec![0.0; gradient_len],
        };
        for (sdf, gradient) in parts {
            out.sdf.extend(sdf);
            for (acc, d) in out.codes.iter_mut().zip(gradient) {
                *acc += d;
            }
        }
        out
    }
}

/// The posed SDF at `x` under expression `e` and its gradient w.r.t. `e`: the canonical point's
/// Jacobian w.r.t. the 8 parameters (forward mode through the backward map) times the canonical
/// SDF's spatial gradient (forward mode along x, y, z), which is cheaper than carrying all 8
/// directions through the many primitives of the canonical SDF.
fn sdf_with_code_gradient(x: [f32; 3], e: &[f32], g: &Geometry) -> (f32, [f32; EXPRESSION_DIM]) {
    let point = Points {
        x: Tangent::constant(x[0]),
        y: Tangent::constant(x[1]),
        z: Tangent::constant(x[2]),
    };
    let e: [Tangent<EXPRESSION_DIM>; EXPRESSION_DIM] =
        std::array::from_fn(|k| Tangent::seed(e[k], k));
    let c = backward(&point, &e, g);
    let sdf = canonical_sdf(
        &Points {
            x: Tangent::<3>::seed(c.x.v, 0),
            y: Tangent::seed(c.y.v, 1),
            z: Tangent::seed(c.z.v, 2),
        },
        g,
    );
    let [sx, sy, sz] = sdf.d;
    (
        sdf.v,
        std::array::from_fn(|k| sx * c.x.d[k] + sy * c.y.d[k] + sz * c.z.d[k]),
    )
}

/// The parametric head as a model: dimensions, landmarks and evaluation options.
#[derive(Debug, Clone)]
pub struct ParametricHead {
    pub info: ModelInfo,
    pub options: EvalOptions,
    device: Device,
}

/// Named landmarks of the identity (canonical space), as a capture's landmark detector reports
/// them: the lip midpoints, the mouth corners and each eye's lid margins at its centre. The
/// identity's anchors are these, then points over the face and head that play the NPHM anchors'
/// role (facial smoothing).
pub const LANDMARKS: [&str; 8] = [
    "upper_lip",
    "lower_lip",
    "mouth_corner_left",
    "mouth_corner_right",
    "upper_lid_left",
    "lower_lid_left",
    "upper_lid_right",
    "lower_lid_right",
];

impl ParametricHead {
    pub fn new(device: &Device) -> Self {
        let info = ModelInfo {
            variant: Variant::Parametric,
            identity_dim: IDENTITY_PARAMETERS.len(),
            expression_dim: EXPRESSION_PARAMETERS.len(),
            n_anchors: LANDMARKS.len() + ANCHOR_POINTS.len(),
            n_symm: 0,
            lat_glob: 0,
            lat_loc: 0,
            id_hidden: 0,
            pos_mlp_dim: 0,
            compressed_dim: 0,
            ex_hidden: 0,
            n_hyper: 0,
            neighbours: None,
            blend_std: None,
            identity_params: 0,
            expression_params: 0,
            identity_macs: 0,
            expression_macs: 0,
        };
        Self {
            info,
            options: EvalOptions::default(),
            device: device.clone(),
        }
    }

    /// The identity and expression codes of an expression state.
    fn split(&self, expression: &ExpressionState) -> (IdentityState, Tensor<1>) {
        let (ni, ne) = (self.info.identity_dim, self.info.expression_dim);
        let c = expression.condition.clone();
        let device = c.device();
        (
            IdentityState {
                code: c.clone().slice(0..ni),
                anchors: Tensor::zeros([1, 3], &device),
            },
            c.slice(ni..ni + ne),
        )
    }

    fn geometry(&self, identity: &IdentityState) -> Geometry {
        Geometry::new(&HostTensor::from_tensor(identity.code.clone()).data)
    }

    /// The posed SDF at `points` [P, 3] with per-point expressions `e` [P, 8]: point by point
    /// on the host when nothing is recorded for autodiff, else in batched chunks (the two
    /// travel together as the columns of one tensor).
    fn posed(&self, points: Tensor<2>, e: Tensor<2>, g: &Geometry) -> Tensor<1> {
        let width = 3 + self.info.expression_dim;
        let rows = Tensor::cat(vec![points, e], 1);
        if host_evaluable(&rows) {
            return per_row(rows, |r| {
                [canonical_sdf(
                    &backward(&Points::new([r[0], r[1], r[2]]), &r[3..], g),
                    g,
                )]
            });
        }
        chunked(rows, self.options.chunk_points, |rows| {
            let [p, _] = rows.dims();
            let x = Points::from_rows(rows.clone().slice([0..p, 0..3]));
            canonical_sdf(&backward(&x, &columns(&rows.slice([0..p, 3..width])), g), g)
        })
    }

    /// Posed positions of canonical `points` [P, 3] under expression `code` [8].
    pub fn forward_points(
        &self,
        points: Tensor<2>,
        identity: &IdentityState,
        code: Tensor<1>,
    ) -> Tensor<2> {
        let g = self.geometry(identity);
        let n = self.info.expression_dim;
        if host_evaluable(&points) && host_evaluable(&code) {
            let e = HostTensor::from_tensor(code).data;
            return per_row(points, |r| {
                forward(&Points::new([r[0], r[1], r[2]]), &e, &g).to_array()
            });
        }
        chunked(points, self.options.chunk_points, |x| {
            let [p, _] = x.dims();
            let e = code.clone().reshape([1, n]).repeat_dim(0, p);
            forward(&Points::from_rows(x), &columns(&e), &g).into_rows()
        })
    }

    /// [`LANDMARKS`] of an identity (canonical space).
    fn canonical_landmarks(&self, g: &Geometry) -> Vec<[f32; 3]> {
        let mut out = self.mouth_landmarks(g).to_vec();
        for side in [1.0, -1.0] {
            // The lid margins on the eye's midline, on the lid's outer surface.
            let c = g.eye_centre(side);
            let r = EYE_RADIUS + 0.016;
            for a in [LID_OPEN, LID_LOWER] {
                out.push([c[0], c[1] + r * a.sin(), c[2] + r * a.cos()]);
            }
        }
        out
    }

    /// Lip midpoints and mouth corners (canonical space) of an identity: surface points found
    /// along rays from the hinge, on the midline just above and below the gap and at the
    /// cavity's edge.
    fn mouth_landmarks(&self, g: &Geometry) -> [[f32; 3]; 4] {
        let (phi_m, _, gap) = mouth_angles();
        // Just off the gap band's edges, so their distance is the gap plus ~0.2 mm.
        let delta = 0.1 * MM / 0.3;
        let corner_x = g.mouth_half_width();
        [
            (0.0, phi_m + delta),
            (0.0, phi_m - gap - delta),
            (corner_x, phi_m - 0.5 * gap),
            (-corner_x, phi_m - 0.5 * gap),
        ]
        .map(|(x, phi)| self.outermost_crossing(g, x, phi))
    }

    /// The outermost surface point along the ray from the hinge at angle `phi` in the plane x.
    fn outermost_crossing(&self, g: &Geometry, x: f32, phi: f32) -> [f32; 3] {
        const SAMPLES: usize = 512;
        let (r0, r1) = (0.15f32, 0.5f32);
        let at = |r: f32| {
            canonical_sdf(
                &Points::new([x, HINGE[0] + r * phi.sin(), HINGE[1] + r * phi.cos()]),
                g,
            )
        };
        let rs: Vec<f32> = (0..SAMPLES)
            .map(|i| r0 + (r1 - r0) * i as f32 / (SAMPLES - 1) as f32)
            .collect();
        let v: Vec<f32> = rs.iter().map(|&r| at(r)).collect();
        let i = (0..SAMPLES - 1)
            .rev()
            .find(|&i| v[i] <= 0.0 && v[i + 1] > 0.0)
            .unwrap_or(0);
        let (mut lo, mut hi) = (rs[i], rs[i + 1]);
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if at(mid) <= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let r = 0.5 * (lo + hi);
        [x, HINGE[0] + r * phi.sin(), HINGE[1] + r * phi.cos()]
    }

    /// [`LANDMARKS`] posed by `code`; `identity` comes from [`HeadModel::identity`], whose
    /// anchors begin with the canonical landmarks (found once per identity, not per frame).
    pub fn landmarks(&self, identity: &IdentityState, code: Tensor<1>) -> Vec<[f32; 3]> {
        let pts = identity
            .anchors
            .clone()
            .slice([0..LANDMARKS.len(), 0..3])
            .to_device(&self.device);
        let posed = HostTensor::from_tensor(self.forward_points(
            pts,
            identity,
            code.to_device(&self.device),
        ))
        .data;
        posed.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
    }
}

/// Further anchor-like points (average head) for the facial-smoothing default: eyes, nose,
/// brows, chin, cheeks, ears, cranium, neck.
const ANCHOR_POINTS: [[f32; 3]; 16] = [
    [0.122, 0.072, 0.146],
    [-0.122, 0.072, 0.146],
    [0.0, -0.035, 0.283],
    [0.0, 0.06, 0.22],
    [0.12, 0.15, 0.19],
    [-0.12, 0.15, 0.19],
    [0.0, -0.375, 0.15],
    [0.15, -0.08, 0.17],
    [-0.15, -0.08, 0.17],
    [0.28, -0.02, -0.035],
    [-0.28, -0.02, -0.035],
    [0.0, 0.47, -0.15],
    [0.0, 0.2, -0.58],
    [0.0, -0.2, -0.45],
    [0.17, -0.42, -0.25],
    [-0.17, -0.42, -0.25],
];

impl HeadModel for ParametricHead {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    fn wants_facial_smoothing(&self) -> bool {
        false
    }

    fn mouth(&self) -> Option<MouthGeometry> {
        Some(MOUTH)
    }

    fn expression_names(&self) -> Option<&'static [&'static str]> {
        Some(&EXPRESSION_PARAMETERS)
    }

    fn identity_names(&self) -> Option<&'static [&'static str]> {
        Some(&IDENTITY_PARAMETERS)
    }

    /// Jaw and lips, then lids and brows.
    fn expression_regions(&self) -> Vec<(&'static str, std::ops::Range<usize>)> {
        vec![
            ("mouth", JAW_OPEN..BLINK_LEFT),
            ("upper_face", BLINK_LEFT..EXPRESSION_PARAMETERS.len()),
        ]
    }

    fn identity(&self, code: Tensor<1>) -> Result<IdentityState> {
        check_code("identity", &code, self.info.identity_dim)?;
        let device = code.device();
        let mut id = IdentityState {
            code: code.clone(),
            anchors: Tensor::zeros([1, 3], &device),
        };
        let g = self.geometry(&id);
        let mut points: Vec<f32> = self.canonical_landmarks(&g).concat();
        points.extend(ANCHOR_POINTS.iter().flatten());
        id.anchors = Tensor::from_data(TensorData::new(points, [self.info.n_anchors, 3]), &device);
        Ok(id)
    }

    /// The condition is [identity code, expression code]: the deformation depends on both.
    fn expression(&self, identity: &IdentityState, code: Tensor<1>) -> Result<ExpressionState> {
        check_code("expression", &code, self.info.expression_dim)?;
        Ok(ExpressionState {
            condition: Tensor::cat(vec![identity.code.clone(), code], 0),
        })
    }

    /// Canonical -> posed offsets (the fixed-topology path moves canonical vertices by them).
    fn deform(&self, points: Tensor<2>, expression: &ExpressionState) -> Result<Deformation> {
        check_points(&points, 3)?;
        let (identity, code) = self.split(expression);
        let posed = self.forward_points(points.clone(), &identity, code);
        Ok(Deformation {
            offsets: posed - points,
            hyper: None,
        })
    }

    fn canonical_sdf(&self, queries: Tensor<2>, identity: &IdentityState) -> Result<Tensor<1>> {
        check_points(&queries, 3)?;
        let g = self.geometry(identity);
        if host_evaluable(&queries) {
            return Ok(per_row(queries, |r| {
                [canonical_sdf(&Points::new([r[0], r[1], r[2]]), &g)]
            }));
        }
        Ok(chunked(queries, self.options.chunk_points, |q| {
            canonical_sdf(&Points::from_rows(q), &g)
        }))
    }

    fn posed_sdf(
        &self,
        points: Tensor<2>,
        identity: &IdentityState,
        expression: &ExpressionState,
    ) -> Result<Tensor<1>> {
        let p = check_points(&points, 3)?;
        let n = self.info.expression_dim;
        let (_, code) = self.split(expression);
        let e = code.reshape([1, n]).repeat_dim(0, p);
        Ok(self.posed(points, e, &self.geometry(identity)))
    }

    fn posed_sdf_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Tensor<1>> {
        check_points(&points, 3)?;
        check_code_rows(&codes, self.info.expression_dim)?;
        let e = codes.select(0, frame);
        Ok(self.posed(points, e, &self.geometry(identity)))
    }

    fn landmark_names(&self) -> &[&'static str] {
        &LANDMARKS
    }

    fn host_sdf_term(
        &self,
        identity: &IdentityState,
    ) -> Result<Option<Box<dyn PosedSdfWithGradient>>> {
        if !self.options.host || !is_flex(&identity.code.device()) {
            return Ok(None);
        }
        Ok(Some(Box::new(HostParametricSdf {
            geometry: self.geometry(identity),
        })))
    }

    fn canonical_points_frames(
        &self,
        points: Tensor<2>,
        frame: Tensor<1, Int>,
        identity: &IdentityState,
        codes: Tensor<2>,
    ) -> Result<Option<Tensor<2>>> {
        check_points(&points, 3)?;
        check_code_rows(&codes, self.info.expression_dim)?;
        let e = codes.select(0, frame);
        let g = self.geometry(identity);
        let rows = Tensor::cat(vec![points, e], 1);
        if host_evaluable(&rows) {
            return Ok(Some(per_row(rows, |r| {
                backward(&Points::new([r[0], r[1], r[2]]), &r[3..], &g).to_array()
            })));
        }
        let [p, width] = rows.dims();
        let x = Points::from_rows(rows.clone().slice([0..p, 0..3]));
        Ok(Some(
            backward(&x, &columns(&rows.slice([0..p, 3..width])), &g).into_rows(),
        ))
    }
}

/// `config` metadata of a parametric head file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileConfig {
    pub variant: String,
    pub identity_parameters: Vec<String>,
    pub expression_parameters: Vec<String>,
}

impl FileConfig {
    pub fn current() -> Self {
        Self {
            variant: "parametric".into(),
            identity_parameters: IDENTITY_PARAMETERS.map(String::from).to_vec(),
            expression_parameters: EXPRESSION_PARAMETERS.map(String::from).to_vec(),
        }
    }
}

/// Writes the parametric head as a model file: `config` metadata naming every parameter, and
/// the average head's landmarks as `mean_anchors` (what `facetalk info` shows).
pub fn write_model_file(path: &std::path::Path, device: &Device) -> Result<()> {
    let head = ParametricHead::new(device);
    let zero = Tensor::<1>::zeros([head.info.identity_dim], device);
    let id = head.identity(zero)?;
    let anchors = HostTensor::from_tensor(id.anchors);
    let config = serde_json::to_string(&FileConfig::current()).map_err(|e| NphmError::Config {
        path: path.into(),
        message: e.to_string(),
    })?;
    let meta = std::collections::BTreeMap::from([("config".to_string(), config)]);
    facetalk_tensor::write_safetensors(path, &[("mean_anchors", &anchors)], meta)?;
    Ok(())
}

/// The parametric head of a model file whose `config` says `"variant": "parametric"`; the
/// parameter names must be this version's.
pub fn from_file_config(
    file: &facetalk_tensor::TensorFile,
    config: &str,
    device: &Device,
) -> Result<ParametricHead> {
    let found: FileConfig = serde_json::from_str(config).map_err(|e| NphmError::Config {
        path: file.path.clone(),
        message: e.to_string(),
    })?;
    let expected = FileConfig::current();
    if found != expected {
        return Err(NphmError::Config {
            path: file.path.clone(),
            message: format!(
                "parametric head with parameters {:?} / {:?}; this version has {:?} / {:?}",
                found.identity_parameters,
                found.expression_parameters,
                expected.identity_parameters,
                expected.expression_parameters
            ),
        });
    }
    Ok(ParametricHead::new(device))
}
