//! The rasteriser on analytic shapes: silhouette area, shading direction, contact sheets.

use facetalk_mesh::{Grid, Mesh, evaluate_dense, marching_cubes};
use facetalk_render::{BACKGROUND, Camera, Image, View, contact_sheet, evenly_spaced, render};

fn sphere(radius: f32) -> Mesh {
    let grid = Grid {
        min: [-0.5; 3],
        max: [0.5; 3],
        resolution: 96,
    };
    let mut sdf = |p: &[[f32; 3]]| -> Result<Vec<f32>, ()> {
        Ok(p.iter()
            .map(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - radius)
            .collect())
    };
    let mut mesh = marching_cubes(&grid, &evaluate_dense(&grid, &mut sdf).unwrap()).unwrap();
    mesh.compute_normals();
    mesh
}

fn covered(img: &Image) -> usize {
    (0..img.height)
        .flat_map(|y| (0..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y) != BACKGROUND)
        .count()
}

fn luminance(img: &Image, x: usize, y: usize) -> f32 {
    img.pixel(x, y).iter().map(|&c| c as f32).sum::<f32>() / 3.0
}

#[test]
fn a_sphere_covers_its_disc_and_is_lit_from_the_upper_left() {
    let r = 0.3;
    let mesh = sphere(r);
    for view in [View::Front, View::ThreeQuarter, View::Side] {
        let camera = Camera::framing(view, 256, 256, [&mesh]).unwrap();
        let img = render(&mesh, &camera);
        let px = camera.pixel_size();
        let expected = std::f32::consts::PI * r * r / (px * px);
        let found = covered(&img) as f32;
        assert!(
            (found / expected - 1.0).abs() < 0.01,
            "{view:?}: {found} pixels, disc {expected}"
        );
    }
    let camera = Camera::framing(View::Front, 256, 256, [&mesh]).unwrap();
    let img = render(&mesh, &camera);
    let (c, d) = (128, 50);
    let upper_left = luminance(&img, c - d, c - d);
    let lower_right = luminance(&img, c + d, c + d);
    assert!(
        upper_left > lower_right + 40.0,
        "{upper_left} vs {lower_right}"
    );
}

#[test]
fn contact_sheets_place_and_label_tiles_in_rows() {
    let tile = |v: u8| Image::new(40, 30, [v, v, v]);
    let tiles: Vec<(usize, Image)> = (0..5).map(|k| (k * 10, tile(60 + 30 * k as u8))).collect();
    let sheet = contact_sheet(&tiles, 3).unwrap();
    assert_eq!((sheet.width, sheet.height), (120, 60));
    for (k, (_, t)) in tiles.iter().enumerate() {
        let (x0, y0) = ((k % 3) * 40, (k / 3) * 30);
        assert_eq!(sheet.pixel(x0 + 30, y0 + 25), t.pixel(0, 0), "tile {k}");
        let label = (0..12)
            .flat_map(|y| (0..20).map(move |x| (x, y)))
            .filter(|&(x, y)| sheet.pixel(x0 + x, y0 + y) == [235, 235, 235])
            .count();
        assert!(label > 0, "tile {k} has its frame number");
    }
    assert_eq!(sheet.pixel(110, 50), BACKGROUND, "the empty sixth tile");
    assert_eq!(evenly_spaced(120, 4), [0, 40, 79, 119]);
    assert_eq!(evenly_spaced(3, 8), [0, 1, 2]);
}

/// Five frames of a sphere moving right.
fn moving_sphere_frames() -> Vec<Image> {
    let base = sphere(0.2);
    let meshes: Vec<Mesh> = (0..5)
        .map(|k| Mesh {
            positions: base
                .positions
                .iter()
                .map(|p| [p[0] + 0.05 * k as f32, p[1], p[2]])
                .collect(),
            ..base.clone()
        })
        .collect();
    let camera = Camera::framing(View::Front, 96, 64, &meshes).unwrap();
    meshes.iter().map(|m| render(m, &camera)).collect()
}

#[test]
fn gifs_hold_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.gif");
    let frames = moving_sphere_frames();
    facetalk_render::write_gif(&frames, 24.0, &path).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(&path).unwrap())
        .unwrap();
    assert_eq!((decoder.width(), decoder.height()), (96, 64));
    let mut n = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 4, "24 fps as GIF's 1/100 s");
        n += 1;
    }
    assert_eq!(n, frames.len());
}

fn ffprobe(path: &std::path::Path, stream: &str, entry: &str) -> String {
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", stream, "-count_frames"])
        .args([
            "-show_entries",
            &format!("stream={entry}"),
            "-of",
            "csv=p=0",
        ])
        .arg(path)
        .output()
        .expect("ffprobe (Debian package ffmpeg) runs");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn mp4s_have_every_frame_and_the_speech() {
    assert!(
        facetalk_render::ffmpeg_available(),
        "ffmpeg is needed for this test (Debian package ffmpeg; .ci/run installs it)"
    );
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("a.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    for i in 0..3400 {
        w.write_sample(((i as f32 * 0.07).sin() * 8000.0) as i16)
            .unwrap();
    }
    w.finalize().unwrap();
    let frames = moving_sphere_frames();
    let path = dir.path().join("a.mp4");
    // 5 frames at 24 fps = 0.208 s; the speech is 0.2125 s and is cut to the video.
    facetalk_render::write_mp4(&frames, 24.0, Some(&wav), &path).unwrap();
    assert_eq!(ffprobe(&path, "v:0", "nb_read_frames"), "5");
    assert_eq!(ffprobe(&path, "v:0", "codec_name"), "h264");
    assert_eq!(ffprobe(&path, "a:0", "codec_name"), "aac");
    let audio: f64 = ffprobe(&path, "a:0", "duration").parse().unwrap();
    assert!((audio - 5.0 / 24.0).abs() < 0.03, "audio {audio} s");
    let leftovers = std::fs::read_dir(dir.path()).unwrap().count();
    assert_eq!(leftovers, 2, "only the WAV and the MP4, no temporary file");
}

/// A point-cache sequence of `frames` frames of a small sphere moving to the right.
fn moving_sphere_sequence(dir: &std::path::Path, frames: usize) {
    use facetalk_mesh::{SequenceFormat, SequenceWriter};
    let base = sphere(0.2);
    let mut writer = SequenceWriter::open(dir, SequenceFormat::Pc2, frames).unwrap();
    for k in 0..frames {
        let moved = Mesh {
            positions: base
                .positions
                .iter()
                .map(|p| [p[0] + 0.01 * k as f32, p[1], p[2]])
                .collect(),
            ..base.clone()
        };
        writer.write(k, &moved).unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn video_previews_stream_every_frame_of_a_long_sequence() {
    use facetalk_render::{PreviewOptions, preview};
    // 70 frames: more than two of the chunks a video preview holds at a time.
    let dir = tempfile::tempdir().unwrap();
    let sequence = dir.path().join("anim");
    moving_sphere_sequence(&sequence, 70);
    let files = facetalk_mesh::sequence_files(&sequence)
        .unwrap()
        .open()
        .unwrap();
    let options = PreviewOptions {
        width: 48,
        height: 32,
        ..PreviewOptions::default()
    };
    let gif_path = dir.path().join("a.gif");
    assert_eq!(preview(&files, &gif_path, &options).unwrap(), 70);
    let mut decoder = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    let (mut n, mut first_and_last) = (0, Vec::new());
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        if n == 0 || n == 69 {
            first_and_last.push(frame.buffer.to_vec());
        }
        n += 1;
    }
    assert_eq!(n, 70);
    assert_ne!(first_and_last[0], first_and_last[1], "the sphere moves");
    if facetalk_render::ffmpeg_available() {
        let mp4 = dir.path().join("a.mp4");
        assert_eq!(preview(&files, &mp4, &options).unwrap(), 70);
        assert_eq!(ffprobe(&mp4, "v:0", "nb_read_frames"), "70");
    }
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("partial"))
        .collect();
    assert!(names.is_empty(), "temporary files left: {names:?}");
}

#[test]
fn an_unfinished_video_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.gif");
    {
        let mut gif = facetalk_render::GifWriter::create(&path, 96, 64, 24.0).unwrap();
        gif.push(&moving_sphere_frames()).unwrap();
        // Dropped without finish(), as when reading a later frame fails.
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
