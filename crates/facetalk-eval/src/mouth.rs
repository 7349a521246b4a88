//! Lip-sync measurements on meshes (docs/evaluation.md).
//!
//! Mouth opening: on the midline (x = 0), rays aimed at the jaw hinge axis, 0.25 mm apart at
//! the lips, over the angles around the mouth. The jaw turns the lips about that axis without
//! changing their distance from it, and the lips' inner faces lie along such rays, so a ray
//! through the gap reaches far deeper (the back of the mouth) than the lips either side. The
//! opening is the longest run of rays that land more than 8 mm inside both the nearest lip
//! above and the nearest lip below (the deepest-reaching outline within 25 mm either side), as
//! an arc at the lips' radius. It needs no topology, so per-frame meshes of any head model are
//! measured alike, given the head model's mouth geometry ([`MouthGeometry`]).

use facetalk_mesh::Mesh;
use facetalk_nphm::MouthGeometry;

/// Where the mouth is (NPHM units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MouthWindow {
    /// The jaw hinge axis (y, z), parallel to x.
    pub hinge: [f32; 2],
    /// The mouth line's angle about the hinge (from +z towards +y) and the range of ray angles
    /// below and above it (radians).
    pub mouth_angle: f32,
    pub below: f32,
    pub above: f32,
    /// Ray spacing (radians), the depth that makes a ray part of the gap and the reach of the
    /// lip outline either side (radians).
    pub step: f32,
    pub depth: f32,
    pub reach: f32,
    /// The mouth centre (for the lip-vertex region).
    pub centre: [f32; 3],
    /// One millimetre in model units.
    pub mm: f32,
}

impl MouthWindow {
    /// The window around a head model's mouth: rays over 0.4 rad below the mouth line and 0.1
    /// above, 0.25 mm apart at the lips (0.31 units from the hinge on a head of NPHM size).
    pub fn new(mouth: &MouthGeometry) -> Self {
        let (hinge, centre, mm) = (mouth.hinge, mouth.centre, mouth.mm);
        Self {
            hinge,
            mouth_angle: (centre[1] - hinge[0]).atan2(centre[2] - hinge[1]),
            below: 0.4,
            above: 0.1,
            step: 0.25 * mm / 0.31,
            depth: 8.0 * mm,
            reach: 25.0 * mm / 0.31,
            centre,
            mm,
        }
    }
}

/// For rays from outside towards the hinge at `angles`, the distance from the hinge of the
/// outermost surface crossing on the midline (None: no surface on that ray).
fn midline_reach(mesh: &Mesh, w: &MouthWindow, angles: &[f32]) -> Vec<Option<f32>> {
    // The surface's trace in the plane x = 0, as (y, z) segments near the mouth.
    let mut segments: Vec<([f32; 2], [f32; 2])> = Vec::new();
    for f in &mesh.faces {
        let v = f.map(|i| mesh.positions[i as usize]);
        let mut ends = Vec::with_capacity(2);
        for k in 0..3 {
            let (a, b) = (v[k], v[(k + 1) % 3]);
            if (a[0] <= 0.0) != (b[0] <= 0.0) {
                let t = a[0] / (a[0] - b[0]);
                ends.push([a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])]);
            }
        }
        if let [p, q] = ends[..] {
            segments.push((p, q));
        }
    }
    angles
        .iter()
        .map(|&phi| {
            let d = [phi.sin(), phi.cos()];
            let mut best: Option<f32> = None;
            for &(p, q) in &segments {
                // Solve hinge + r d = p + s (q - p) for r >= 0, s in [0, 1].
                let e = [q[0] - p[0], q[1] - p[1]];
                let o = [p[0] - w.hinge[0], p[1] - w.hinge[1]];
                let det = d[0] * (-e[1]) - d[1] * (-e[0]);
                if det.abs() < 1e-12 {
                    continue;
                }
                let r = (o[0] * (-e[1]) - o[1] * (-e[0])) / det;
                let s = (d[0] * o[1] - d[1] * o[0]) / det;
                if r > 0.0 && (0.0..=1.0).contains(&s) && best.is_none_or(|b| r > b) {
                    best = Some(r);
                }
            }
            best
        })
        .collect()
}

/// The mouth opening of `mesh` in mm (0: closed).
pub fn mouth_opening_mm(mesh: &Mesh, w: &MouthWindow) -> f32 {
    let n = ((w.below + w.above) / w.step).round() as usize + 1;
    let angles: Vec<f32> = (0..n)
        .map(|k| w.mouth_angle - w.below + k as f32 * w.step)
        .collect();
    let reach: Vec<f32> = midline_reach(mesh, w, &angles)
        .into_iter()
        .map(|r| r.unwrap_or(0.0))
        .collect();
    let span = (w.reach / w.step).round() as usize;
    let outline = |range: std::ops::Range<usize>| reach[range].iter().copied().fold(0.0, f32::max);
    let (mut best, mut run, mut radius) = (0usize, 0usize, 0.0f32);
    for (k, &r) in reach.iter().enumerate() {
        let below = outline(k.saturating_sub(span)..k);
        let above = outline((k + 1).min(n)..(k + 1 + span).min(n));
        let lips = below.min(above);
        if lips > 0.0 && r < lips - w.depth {
            run += 1;
            if run > best {
                best = run;
                radius = lips;
            }
        } else {
            run = 0;
        }
    }
    best as f32 * w.step * radius / w.mm
}

/// Pearson correlation; 0 when either series is constant.
pub fn pearson(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 0.0;
    }
    let mean = |s: &[f32]| s[..n].iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let (ma, mb) = (mean(a), mean(b));
    let (mut sab, mut saa, mut sbb) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..n {
        let (x, y) = (a[i] as f64 - ma, b[i] as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return 0.0;
    }
    (sab / (saa * sbb).sqrt()) as f32
}

/// Lip vertex error (FaceFormer / CodeTalker): per frame the largest distance over `lip`
/// vertices between `ours` and `truth` (same topology), averaged over frames; mm.
pub fn lip_vertex_error_mm(ours: &[Mesh], truth: &[Mesh], lip: &[usize], w: &MouthWindow) -> f32 {
    let frames = ours.len().min(truth.len());
    if frames == 0 || lip.is_empty() {
        return 0.0;
    }
    let total: f64 = (0..frames)
        .map(|f| {
            lip.iter()
                .map(|&v| {
                    let (p, q) = (ours[f].positions[v], truth[f].positions[v]);
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(0.0f32, f32::max) as f64
        })
        .sum();
    (total / frames as f64) as f32 / w.mm
}

/// Vertices of `mesh` in the lip region: 60 mm wide, 30 mm high around the mouth centre, in the
/// front 12.5 mm of the face.
pub fn lip_vertices(mesh: &Mesh, w: &MouthWindow) -> Vec<usize> {
    let (c, mm) = (w.centre, w.mm);
    mesh.positions
        .iter()
        .enumerate()
        .filter(|(_, p)| {
            (p[0] - c[0]).abs() < 30.0 * mm
                && (p[1] - c[1]).abs() < 15.0 * mm
                && p[2] > c[2] - 12.5 * mm
        })
        .map(|(i, _)| i)
        .collect()
}

/// Mean absolute and RMS difference between consecutive values (Tab. 4's jitter).
pub fn jitter(values: &[f32]) -> (f32, f32) {
    if values.len() < 2 {
        return (0.0, 0.0);
    }
    let d: Vec<f64> = values.windows(2).map(|w| (w[1] - w[0]) as f64).collect();
    let n = d.len() as f64;
    (
        (d.iter().map(|x| x.abs()).sum::<f64>() / n) as f32,
        (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt() as f32,
    )
}
