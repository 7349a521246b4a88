//! Headless previews of head meshes: an orthographic z-buffer rasteriser with per-vertex
//! normals, Lambert key light + ambient + a soft rim light, framed once for a whole sequence so
//! the head does not jump between frames; PNG frames, labelled contact sheets, GIF and MP4
//! (with the speech) animations.

use std::path::{Path, PathBuf};

use facetalk_mesh::Mesh;
use rayon::prelude::*;

pub mod encode;
pub mod preview;

pub use encode::{GifWriter, Mp4Writer, ffmpeg_available, write_gif, write_mp4};
pub use preview::{
    KeptMeshes, MeshSource, PreviewOptions, check_preview_path, png_frames, preview,
    preview_with_progress,
};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Tensor(#[from] facetalk_tensor::TensorError),
    #[error(transparent)]
    Mesh(#[from] facetalk_mesh::MeshError),
    #[error("{path}: PNG encoding failed: {message}")]
    Png { path: PathBuf, message: String },
    #[error("nothing to render: {0}")]
    Empty(String),
    #[error("{path}: {message}")]
    Encode { path: PathBuf, message: String },
    #[error(
        "MP4 previews need ffmpeg on PATH (Debian package ffmpeg); PNG and GIF work without it"
    )]
    FfmpegMissing,
}

/// Camera direction around the head (the face looks along +z, y is up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    Front,
    ThreeQuarter,
    Side,
}

impl View {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "front" => Some(Self::Front),
            "three-quarter" => Some(Self::ThreeQuarter),
            "side" => Some(Self::Side),
            _ => None,
        }
    }

    /// Rotation about y (degrees) that brings the camera's view onto -z.
    fn azimuth(self) -> f32 {
        match self {
            Self::Front => 0.0,
            Self::ThreeQuarter => 35.0,
            Self::Side => 90.0,
        }
    }
}

/// An RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: background.repeat(width * height),
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let i = 3 * (y * self.width + x);
        self.rgb[i..i + 3].copy_from_slice(&c);
    }

    /// Writes a PNG atomically.
    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let png_err = |e: png::EncodingError| RenderError::Png {
                path: path.into(),
                message: e.to_string(),
            };
            let mut w = enc.write_header().map_err(png_err)?;
            w.write_image_data(&self.rgb).map_err(png_err)?;
        }
        facetalk_tensor::atomic_write(path, |w| std::io::Write::write_all(w, &bytes))?;
        Ok(())
    }
}

pub const BACKGROUND: [u8; 3] = [38, 40, 46];

/// What a frame is rendered with: view, size and a framing shared by all frames.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub view: View,
    pub width: usize,
    pub height: usize,
    /// Centre of the framed box (view space) and world units per pixel.
    center: [f32; 2],
    scale: f32,
}

impl Camera {
    /// Frames every vertex of `meshes` with a 6 % margin.
    pub fn framing<'a>(
        view: View,
        width: usize,
        height: usize,
        meshes: impl IntoIterator<Item = &'a Mesh>,
    ) -> Result<Self, RenderError> {
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        let rot = Rotation::new(view.azimuth());
        for m in meshes {
            for p in &m.positions {
                let q = rot.apply(*p);
                for a in 0..2 {
                    lo[a] = lo[a].min(q[a]);
                    hi[a] = hi[a].max(q[a]);
                }
            }
        }
        if !(lo[0].is_finite() && hi[0] > lo[0] && hi[1] > lo[1]) {
            return Err(RenderError::Empty("the meshes have no extent".into()));
        }
        let scale = ((hi[0] - lo[0]) / width as f32).max((hi[1] - lo[1]) / height as f32) * 1.12;
        Ok(Self {
            view,
            width,
            height,
            center: [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])],
            scale,
        })
    }

    /// World units per pixel.
    pub fn pixel_size(&self) -> f32 {
        self.scale
    }

    /// Pixel coordinates (x right, y down, continuous) and depth (towards the camera).
    fn project(&self, rot: &Rotation, p: [f32; 3]) -> [f32; 3] {
        let q = rot.apply(p);
        [
            (q[0] - self.center[0]) / self.scale + 0.5 * self.width as f32,
            0.5 * self.height as f32 - (q[1] - self.center[1]) / self.scale,
            q[2],
        ]
    }
}

/// Rotation about y by the view's azimuth (camera on +z after it).
struct Rotation {
    c: f32,
    s: f32,
}

impl Rotation {
    fn new(degrees: f32) -> Self {
        let (s, c) = degrees.to_radians().sin_cos();
        Self { c, s }
    }

    fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        [
            self.c * p[0] - self.s * p[2],
            p[1],
            self.s * p[0] + self.c * p[2],
        ]
    }
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n, v[2] / n]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Shade of a unit normal in view space (camera looks along -z).
fn shade(n: [f32; 3]) -> [u8; 3] {
    const KEY: [f32; 3] = [-0.35, 0.45, 0.82];
    const ALBEDO: [f32; 3] = [0.86, 0.74, 0.66];
    let key = normalize(KEY);
    let facing = n[2];
    // Back faces (inside of the mouth seen through the lips) are dark.
    let (n, dim) = if facing < 0.0 {
        ([-n[0], -n[1], -n[2]], 0.35)
    } else {
        (n, 1.0)
    };
    let lambert = dot(n, key).max(0.0);
    let rim = (1.0 - n[2].abs()).powi(3) * 0.35;
    let light = (0.16 + 0.78 * lambert) * dim;
    ALBEDO.map(|a| ((a * light + rim * 0.8).clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0) as u8)
}

/// Renders one mesh.
pub fn render(mesh: &Mesh, camera: &Camera) -> Image {
    let rot = Rotation::new(camera.view.azimuth());
    let (w, h) = (camera.width, camera.height);
    let screen: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|&p| camera.project(&rot, p))
        .collect();
    let normals: Vec<[f32; 3]> = if mesh.normals.len() == mesh.positions.len() {
        mesh.normals
            .iter()
            .map(|&n| normalize(rot.apply(n)))
            .collect()
    } else {
        let mut with = mesh.clone();
        with.compute_normals();
        with.normals
            .iter()
            .map(|&n| normalize(rot.apply(n)))
            .collect()
    };
    let mut depth = vec![f32::NEG_INFINITY; w * h];
    let mut normal_at = vec![[0.0f32; 3]; w * h];
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| screen[i as usize]);
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
        let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize;
        let x1 = (a[0].max(b[0]).max(c[0]).ceil() as usize).min(w.saturating_sub(1));
        let y1 = (a[1].max(b[1]).max(c[1]).ceil() as usize).min(h.saturating_sub(1));
        let [na, nb, nc] = f.map(|i| normals[i as usize]);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let wa = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) / area;
                let wb = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let z = wa * a[2] + wb * b[2] + wc * c[2];
                let i = y * w + x;
                if z > depth[i] {
                    depth[i] = z;
                    normal_at[i] = [0, 1, 2].map(|k| wa * na[k] + wb * nb[k] + wc * nc[k]);
                }
            }
        }
    }
    let mut img = Image::new(w, h, BACKGROUND);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if depth[i].is_finite() {
                img.put(x, y, shade(normalize(normal_at[i])));
            }
        }
    }
    img
}

/// Renders frames in parallel.
pub fn render_all(meshes: &[Mesh], camera: &Camera) -> Vec<Image> {
    meshes.par_iter().map(|m| render(m, camera)).collect()
}

/// 3 x 5 bitmap digits for frame labels.
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

/// Draws `n` in the top-left corner of the tile at (x0, y0), `scale` pixels per font pixel.
fn label(img: &mut Image, x0: usize, y0: usize, n: usize, scale: usize) {
    let text = n.to_string();
    for (k, ch) in text.bytes().enumerate() {
        let glyph = DIGITS[(ch - b'0') as usize];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let x = x0 + scale * (1 + 4 * k + col) + dx;
                        let y = y0 + scale * (1 + row) + dy;
                        if x < img.width && y < img.height {
                            img.put(x, y, [235, 235, 235]);
                        }
                    }
                }
            }
        }
    }
}

/// A grid of `tiles` (frame number, image; all the same size), `columns` wide, each labelled
/// with its frame number.
pub fn contact_sheet(tiles: &[(usize, Image)], columns: usize) -> Result<Image, RenderError> {
    let Some((_, first)) = tiles.first() else {
        return Err(RenderError::Empty("no frames for the contact sheet".into()));
    };
    let (tw, th) = (first.width, first.height);
    let columns = columns.clamp(1, tiles.len());
    let rows = tiles.len().div_ceil(columns);
    let mut sheet = Image::new(tw * columns, th * rows, BACKGROUND);
    let scale = (tw / 100).max(1);
    for (k, (frame, tile)) in tiles.iter().enumerate() {
        let (x0, y0) = ((k % columns) * tw, (k / columns) * th);
        for y in 0..th.min(tile.height) {
            let src = &tile.rgb[3 * y * tile.width..3 * (y * tile.width + tw.min(tile.width))];
            let dst = 3 * ((y0 + y) * sheet.width + x0);
            sheet.rgb[dst..dst + src.len()].copy_from_slice(src);
        }
        label(&mut sheet, x0, y0, *frame, scale);
    }
    Ok(sheet)
}

/// `count` frame indices evenly spaced over `frames` (first and last included).
pub fn evenly_spaced(frames: usize, count: usize) -> Vec<usize> {
    if frames == 0 || count == 0 {
        return Vec::new();
    }
    let count = count.min(frames);
    if count == 1 {
        return vec![0];
    }
    (0..count)
        .map(|i| (i * (frames - 1) + (count - 1) / 2) / (count - 1))
        .collect()
}
