//! Point-cloud sequence reading: every PLY encoding, .npy, ordering, transforms, bad input.

use std::io::Write;
use std::path::Path;

use facetalk_fitting::{FitError, Similarity, read_frame, read_sequence};
use facetalk_tensor::{HostTensor, write_npy};

const POINTS: [[f32; 3]; 3] = [[0.1, -0.2, 0.3], [1.5, 2.5, -3.5], [-0.25, 0.0, 0.125]];

/// A PLY with x/y/z (as `ty`) between other properties, and a face element after the vertices.
fn write_ply(path: &Path, format: &str, ty: &str) {
    let mut f = std::fs::File::create(path).unwrap();
    write!(
        f,
        "ply\nformat {format} 1.0\ncomment test\nelement vertex 3\nproperty uchar red\nproperty {ty} x\n\
         property {ty} y\nproperty float nx\nproperty {ty} z\nelement face 1\n\
         property list uchar int vertex_indices\nend_header\n"
    )
    .unwrap();
    let float = |v: f32, w: &mut Vec<u8>| match (ty, format) {
        ("double", "binary_big_endian") => w.extend((v as f64).to_be_bytes()),
        ("double", _) => w.extend((v as f64).to_le_bytes()),
        (_, "binary_big_endian") => w.extend(v.to_be_bytes()),
        _ => w.extend(v.to_le_bytes()),
    };
    if format == "ascii" {
        for p in POINTS {
            writeln!(f, "7 {} {} 0.5 {}", p[0], p[1], p[2]).unwrap();
        }
        writeln!(f, "3 0 1 2").unwrap();
        return;
    }
    let mut body = Vec::new();
    for p in POINTS {
        body.push(7u8);
        float(p[0], &mut body);
        float(p[1], &mut body);
        if format == "binary_big_endian" {
            body.extend(0.5f32.to_be_bytes());
        } else {
            body.extend(0.5f32.to_le_bytes());
        }
        float(p[2], &mut body);
    }
    body.push(3);
    for i in 0..3i32 {
        body.extend(if format == "binary_big_endian" {
            i.to_be_bytes()
        } else {
            i.to_le_bytes()
        });
    }
    f.write_all(&body).unwrap();
}

#[test]
fn every_ply_encoding_and_npy_layout_reads_the_same_points() {
    let dir = tempfile::tempdir().unwrap();
    for format in ["ascii", "binary_little_endian", "binary_big_endian"] {
        for ty in ["float", "double"] {
            let p = dir.path().join(format!("{format}_{ty}.ply"));
            write_ply(&p, format, ty);
            assert_eq!(read_frame(&p).unwrap(), POINTS, "{format} {ty}");
        }
    }
    let p3 = dir.path().join("a.npy");
    write_npy(
        &p3,
        &HostTensor::new(vec![3, 3], POINTS.iter().flatten().copied().collect()),
    )
    .unwrap();
    assert_eq!(read_frame(&p3).unwrap(), POINTS);
    let p6 = dir.path().join("b.npy");
    let with_normals: Vec<f32> = POINTS
        .iter()
        .flat_map(|p| [p[0], p[1], p[2], 0.0, 0.0, 1.0])
        .collect();
    write_npy(&p6, &HostTensor::new(vec![3, 6], with_normals)).unwrap();
    assert_eq!(read_frame(&p6).unwrap(), POINTS);
}

#[test]
fn sequences_are_ordered_by_frame_number_and_transformed() {
    let dir = tempfile::tempdir().unwrap();
    for (n, scale) in [(10, 3.0f32), (2, 1.0), (7, 2.0)] {
        let pts: Vec<f32> = POINTS.iter().flatten().map(|v| v * scale).collect();
        write_npy(
            dir.path().join(format!("frame_{n}.npy")),
            &HostTensor::new(vec![3, 3], pts),
        )
        .unwrap();
    }
    std::fs::write(dir.path().join("audio.wav"), b"ignored").unwrap();
    let frames = read_sequence(dir.path(), None).unwrap();
    assert_eq!(
        frames.iter().map(|f| f.number).collect::<Vec<_>>(),
        [2, 7, 10]
    );
    assert_eq!(frames[1].points[1], [3.0, 5.0, -7.0]);

    let t = dir.path().join("to_nphm.toml");
    // Metres to NPHM units, a quarter turn about z, then a shift.
    std::fs::write(&t, "scale = 4.0\nrotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation = [0.0, 0.0, 1.0]\n").unwrap();
    let similarity = Similarity::load(&t).unwrap();
    let frames = read_sequence(dir.path(), Some(&similarity)).unwrap();
    let [x, y, z] = POINTS[0];
    assert_eq!(frames[0].points[0], [-4.0 * y, 4.0 * x, 4.0 * z + 1.0]);
    let json = dir.path().join("t.json");
    std::fs::write(&json, r#"{"scale": 4.0}"#).unwrap();
    assert_eq!(Similarity::load(&json).unwrap().scale, 4.0);
}

#[test]
fn bad_inputs_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    assert!(matches!(
        read_sequence(&missing, None),
        Err(FitError::Io { .. })
    ));
    assert!(matches!(
        read_sequence(dir.path(), None),
        Err(FitError::EmptySequence { .. })
    ));

    let nan = dir.path().join("frame_1.npy");
    write_npy(
        &nan,
        &HostTensor::new(vec![2, 3], vec![f32::NAN, 0.0, 0.0, 1.0, 2.0, 3.0]),
    )
    .unwrap();
    assert_eq!(
        read_frame(&nan).unwrap(),
        [[1.0, 2.0, 3.0]],
        "non-finite points dropped"
    );
    write_npy(
        &nan,
        &HostTensor::new(vec![1, 3], vec![f32::INFINITY, 0.0, 0.0]),
    )
    .unwrap();
    let e = read_frame(&nan).unwrap_err().to_string();
    assert!(
        e.contains("frame_1.npy") && e.contains("no usable points"),
        "{e}"
    );

    let good = dir.path().join("good.ply");
    write_ply(&good, "binary_little_endian", "float");
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.ply");
    std::fs::write(&cut, &bytes[..bytes.len() - 30]).unwrap();
    let e = read_frame(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.ply") && e.contains("truncated"), "{e}");
    let text = dir.path().join("text.ply");
    std::fs::write(&text, "hello").unwrap();
    assert!(
        read_frame(&text)
            .unwrap_err()
            .to_string()
            .contains("text.ply")
    );

    let twice = tempfile::tempdir().unwrap();
    write_npy(
        twice.path().join("f_3.npy"),
        &HostTensor::new(vec![1, 3], vec![0.0; 3]),
    )
    .unwrap();
    write_ply(&twice.path().join("g_3.ply"), "ascii", "float");
    assert!(matches!(
        read_sequence(twice.path(), None),
        Err(FitError::DuplicateFrame { number: 3, .. })
    ));

    let bad_rotation = dir.path().join("r.toml");
    std::fs::write(
        &bad_rotation,
        "rotation = [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
    )
    .unwrap();
    let e = Similarity::load(&bad_rotation).unwrap_err().to_string();
    assert!(e.contains("r.toml") && e.contains("orthonormal"), "{e}");
}
