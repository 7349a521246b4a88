//! `facetalk render` through the binary: contact sheets from a mesh folder, and a clear message
//! when ffmpeg is missing for MP4 (PNG still works).

mod common;

use std::process::Command;

use common::{facetalk, fixture, ok};

/// `facetalk mesh` of `dir`'s codes and identity with the forward fixture, at 32^3.
fn mesh(dir: &std::path::Path, out: &std::path::Path, format: &str) {
    ok(&facetalk(&[
        "mesh",
        dir.join("codes.safetensors").to_str().unwrap(),
        "--nphm",
        fixture("forward_small.safetensors").to_str().unwrap(),
        "--id",
        dir.join("id.safetensors").to_str().unwrap(),
        "--resolution",
        "32",
        "--format",
        format,
        "-o",
        out.to_str().unwrap(),
    ]));
}

/// `facetalk render` of the four frames in `meshes` as a small contact sheet.
fn contact_sheet(meshes: &std::path::Path, sheet: &std::path::Path) {
    ok(&facetalk(&[
        "render",
        meshes.to_str().unwrap(),
        "-o",
        sheet.to_str().unwrap(),
        "--frames",
        "4",
        "--size",
        "32x32",
    ]));
}

/// A few frames of the forward fixture (constant topology), written as PLY.
fn frames(dir: &std::path::Path) -> std::path::PathBuf {
    let io = facetalk_tensor::TensorFile::open(fixture("forward_small.safetensors")).unwrap();
    let code = &io.tensors["in.z_ex"];
    let n = code.data.len();
    let rows: Vec<f32> = (0..4)
        .flat_map(|f| code.data.iter().map(move |v| v * 0.25 * f as f32))
        .collect();
    let codes = dir.join("codes.safetensors");
    facetalk_tensor::write_safetensors(
        &codes,
        &[(
            "expression",
            &facetalk_tensor::HostTensor::new(vec![4, n], rows),
        )],
        Default::default(),
    )
    .unwrap();
    let id = dir.join("id.safetensors");
    facetalk_tensor::write_safetensors(
        &id,
        &[("identity", &io.tensors["in.z_id"])],
        Default::default(),
    )
    .unwrap();
    let out = dir.join("meshes");
    mesh(dir, &out, "ply");
    out
}

#[test]
fn renders_contact_sheets_and_names_a_missing_ffmpeg() {
    let dir = tempfile::tempdir().unwrap();
    let meshes = frames(dir.path());
    let sheet = dir.path().join("sheet.png");
    let run = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args([
            "render",
            meshes.to_str().unwrap(),
            "-o",
            sheet.to_str().unwrap(),
        ])
        .args(["--frames", "4", "--columns", "2", "--size", "64x48"])
        .env("PATH", "")
        .output()
        .unwrap();
    ok(&run);
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&sheet).unwrap(),
    ));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (128, 96));

    let video = dir.path().join("a.mp4");
    let run = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args([
            "render",
            meshes.to_str().unwrap(),
            "-o",
            video.to_str().unwrap(),
        ])
        .env("PATH", "")
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("Debian package ffmpeg"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!video.exists(), "no partial file");
}

#[test]
fn point_caches_match_per_frame_meshes_and_resume_after_a_torn_frame() {
    let dir = tempfile::tempdir().unwrap();
    let obj = frames(dir.path());
    let pc2 = dir.path().join("pc2");
    mesh(dir.path(), &pc2, "pc2");
    let cache = pc2.join("animation.pc2");
    let frames = facetalk_mesh::sequence::read_point_cache(&cache).unwrap();
    assert_eq!(frames.len(), 4);
    let topology = facetalk_mesh::Mesh::read_obj(pc2.join("topology.obj")).unwrap();
    for (f, positions) in frames.iter().enumerate() {
        let per_frame = facetalk_mesh::Mesh::read(obj.join(format!("frame_{f:05}.ply"))).unwrap();
        assert_eq!(per_frame.faces, topology.faces);
        assert_eq!(&per_frame.positions, positions, "frame {f}");
    }

    // Interrupted after two frames and a half: the rerun drops the torn frame and completes.
    let bytes = std::fs::read(&cache).unwrap();
    let frame_bytes = 12 * frames[0].len();
    std::fs::remove_file(&cache).unwrap();
    std::fs::write(
        pc2.join("animation.pc2.partial"),
        &bytes[..32 + 2 * frame_bytes + frame_bytes / 2],
    )
    .unwrap();
    mesh(dir.path(), &pc2, "pc2");
    assert_eq!(std::fs::read(&cache).unwrap(), bytes);
    assert!(!pc2.join("animation.pc2.partial").exists());

    // Read frame by frame, in any order, as a streamed preview reads it.
    let reader = facetalk_mesh::sequence_files(&pc2).unwrap().open().unwrap();
    for (mesh, f) in reader.read(&[3, 0, 2]).unwrap().iter().zip([3, 0, 2]) {
        assert_eq!(mesh.positions, frames[f], "frame {f}");
        assert_eq!(mesh.faces, topology.faces);
    }
    let err = reader.read(&[4]).unwrap_err().to_string();
    assert!(
        err.contains("animation.pc2") && err.contains("frame 4"),
        "{err}"
    );

    // Previews read point caches too.
    contact_sheet(&pc2, &dir.path().join("sheet.png"));
}

#[test]
fn gltf_animations_match_per_frame_meshes_and_the_mesh_flags_agree() {
    let dir = tempfile::tempdir().unwrap();
    let ply = frames(dir.path());
    let glb = dir.path().join("gltf");
    mesh(dir.path(), &glb, "gltf");
    let (topology, positions) = facetalk_mesh::read_glb(&glb.join("animation.glb")).unwrap();
    assert_eq!(positions.len(), 4);
    for (f, frame) in positions.iter().enumerate() {
        let per_frame = facetalk_mesh::Mesh::read(ply.join(format!("frame_{f:05}.ply"))).unwrap();
        assert_eq!(per_frame.faces, topology.faces);
        // Stored as frame 0 plus a delta: equal to rounding.
        for (a, b) in frame.iter().zip(&per_frame.positions) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-6, "frame {f}");
            }
        }
    }
    // Previews read glTF animations too.
    let sheet = dir.path().join("sheet.png");
    contact_sheet(&glb, &sheet);
    assert!(sheet.exists());

    // `--ply` is `--format ply`, and a `--config` file's grid is the `--resolution` flag's.
    let config = dir.path().join("mesh.toml");
    std::fs::write(&config, "[grid]\nresolution = 32\n").unwrap();
    let flags = dir.path().join("flags");
    ok(&facetalk(&[
        "mesh",
        dir.path().join("codes.safetensors").to_str().unwrap(),
        "--nphm",
        fixture("forward_small.safetensors").to_str().unwrap(),
        "--id",
        dir.path().join("id.safetensors").to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--ply",
        "-o",
        flags.to_str().unwrap(),
    ]));
    for f in 0..4 {
        let name = format!("frame_{f:05}.ply");
        assert_eq!(
            std::fs::read(flags.join(&name)).unwrap(),
            std::fs::read(ply.join(&name)).unwrap(),
            "{name}"
        );
    }
}
