//! `facetalk mesh` through the binary: one file per frame, resume, keyframes.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::fixture;
use facetalk_tensor::{HostTensor, TensorFile, write_safetensors};

/// Writes the backward fixture's expression code scaled by each of `scales` (one frame each) and
/// its identity code into `dir`; returns the model, the codes and the identity file.
fn sequence(dir: &Path, scales: &[f32]) -> [PathBuf; 3] {
    let model = fixture("backward_small.safetensors");
    let io = TensorFile::open(&model).unwrap();
    let z = &io.tensors["in.z_exp"].data;
    let codes: Vec<f32> = scales
        .iter()
        .flat_map(|s| z.iter().map(move |v| v * s))
        .collect();
    let seq = dir.join("codes.safetensors");
    write_safetensors(
        &seq,
        &[(
            "expression",
            &HostTensor::new(vec![scales.len(), z.len()], codes),
        )],
        BTreeMap::new(),
    )
    .unwrap();
    let id = common::identity_file(dir, &io);
    [model, seq, id]
}

/// `facetalk mesh` at 33^3 (unless `extra` says otherwise) with debug logging.
fn mesh_command(files: &[PathBuf; 3], out: &Path, extra: &[&str]) -> Command {
    let [model, seq, id] = files.each_ref().map(|p| p.to_str().unwrap());
    let mut command = Command::new(env!("CARGO_BIN_EXE_facetalk"));
    command
        .args([
            "mesh",
            seq,
            "--nphm",
            model,
            "--id",
            id,
            "--resolution",
            "33",
        ])
        .args(extra)
        .args(["-o", out.to_str().unwrap()])
        .env("RUST_LOG", "facetalk=debug");
    command
}

/// Runs [`mesh_command`].
fn run_mesh(files: &[PathBuf; 3], out: &Path, extra: &[&str]) -> std::process::Output {
    mesh_command(files, out, extra).output().unwrap()
}

/// [`run_mesh`], which must succeed; returns how many frames were tracked.
fn mesh(files: &[PathBuf; 3], out: &Path, extra: &[&str]) -> usize {
    let o = run_mesh(files, out, extra);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    log.matches("tracked: true").count()
}

fn load(path: &Path) -> tobj::Mesh {
    let (models, _) = tobj::load_obj(path, &tobj::LoadOptions::default()).unwrap();
    models.into_iter().next().unwrap().mesh
}

#[test]
fn meshes_every_frame_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let files = sequence(dir.path(), &[1.0, 0.5, 0.0]);
    let out = dir.path().join("meshes");
    mesh(&files, &out, &[]);
    let names: Vec<String> = {
        let mut v: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        names,
        [
            "fingerprint.json",
            "frame_00000.obj",
            "frame_00001.obj",
            "frame_00002.obj",
            "mesh.json"
        ]
    );
    // Resume: delete one frame; only it is written again, the others are left untouched.
    let modified = |name: &str| {
        std::fs::metadata(out.join(name))
            .unwrap()
            .modified()
            .unwrap()
    };
    let kept = modified("frame_00000.obj");
    std::fs::remove_file(out.join("frame_00001.obj")).unwrap();
    mesh(&files, &out, &[]);
    assert!(out.join("frame_00001.obj").exists());
    assert_eq!(modified("frame_00000.obj"), kept);
    assert!(!load(&out.join("frame_00001.obj")).indices.is_empty());

    // Other settings into the same folder: refused, naming them; --overwrite replaces.
    let other = |extra: &[&str]| {
        let mut args = vec!["--keyframe-every", "2"];
        args.extend(extra);
        run_mesh(&files, &out, &args)
    };
    let refused = other(&[]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("another run (different mesh settings)") && err.contains("--overwrite"),
        "{err}"
    );
    assert_eq!(modified("frame_00000.obj"), kept, "nothing touched");
    let replaced = other(&["--overwrite"]);
    assert!(
        replaced.status.success(),
        "{}",
        String::from_utf8_lossy(&replaced.stderr)
    );
    assert_ne!(modified("frame_00000.obj"), kept);
}

#[test]
fn isosurface_tracked_frames_equal_keyframes_through_the_binary() {
    let dir = tempfile::tempdir().unwrap();
    // Codes changing smoothly, as in an animation.
    let files = sequence(dir.path(), &[1.0, 0.97, 0.94]);
    let (tracked, keyframes) = (dir.path().join("tracked"), dir.path().join("keyframes"));
    let iso = ["--track", "isosurface"];
    assert_eq!(mesh(&files, &tracked, &iso), 2, "frames 1 and 2 tracked");
    let every = ["--track", "isosurface", "--keyframe-every", "1"];
    assert_eq!(mesh(&files, &keyframes, &every), 0);
    for f in 0..3 {
        let name = format!("frame_{f:05}.obj");
        let (a, b) = (load(&tracked.join(&name)), load(&keyframes.join(&name)));
        assert!(!a.indices.is_empty());
        assert_eq!(a.indices, b.indices, "{name}: same triangles");
        let max = a
            .positions
            .iter()
            .zip(&b.positions)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(max <= 1e-5, "{name}: vertices differ by {max:e}");
    }
}

#[test]
fn a_resumed_run_writes_the_bytes_of_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let files = sequence(dir.path(), &[1.0, 0.97, 0.94, 0.91, 0.88]);
    let (whole, resumed) = (dir.path().join("whole"), dir.path().join("resumed"));
    let extra = ["--keyframe-every", "3"];
    mesh(&files, &whole, &extra);
    mesh(&files, &resumed, &extra);
    // A finished run keeps no tracking state.
    assert!(!resumed.join(".tracking").exists());
    // Frames missing from a finished run (frames are renamed into place whole, so some are
    // there and others missing): correspondence tracking carries its vertices through
    // keyframes, and with no state saved it replays from frame 0 (frames 1-4 tracked).
    for f in [1, 4] {
        std::fs::remove_file(resumed.join(format!("frame_{f:05}.obj"))).unwrap();
    }
    assert_eq!(mesh(&files, &resumed, &extra), 4);
    // Isosurface tracking restarts at the keyframe before each missing frame: frames 1 and 4
    // are tracked again.
    let iso = [
        "--keyframe-every",
        "3",
        "--track",
        "isosurface",
        "--overwrite",
    ];
    mesh(&files, &whole, &iso);
    mesh(&files, &resumed, &iso);
    for f in [1, 4] {
        std::fs::remove_file(resumed.join(format!("frame_{f:05}.obj"))).unwrap();
    }
    assert_eq!(mesh(&files, &resumed, &iso[..4]), 2);
    for f in 0..5 {
        let name = format!("frame_{f:05}.obj");
        let (a, b) = (
            std::fs::read(whole.join(&name)).unwrap(),
            std::fs::read(resumed.join(&name)).unwrap(),
        );
        assert!(a == b, "{name} differs from the uninterrupted run's");
    }
}

#[test]
fn a_killed_correspondence_run_resumes_from_its_saved_state_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let scales: Vec<f32> = (0..40).map(|f| 1.0 - 0.01 * f as f32).collect();
    let files = sequence(dir.path(), &scales);
    let (whole, killed) = (dir.path().join("whole"), dir.path().join("killed"));
    let extra = ["--keyframe-every", "4"];
    mesh(&files, &whole, &extra);
    // Killed (as by a crash) once a state past frame 0 is saved and frames after it are
    // written.
    let mut child = mesh_command(&files, &killed, &extra)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let saved = |dir: &Path| -> Vec<usize> {
        let mut frames: Vec<usize> = std::fs::read_dir(dir.join(".tracking"))
            .into_iter()
            .flatten()
            .filter_map(|e| {
                let name = e.ok()?.file_name().to_string_lossy().into_owned();
                name.strip_prefix("keyframe_")?
                    .strip_suffix(".safetensors")?
                    .parse()
                    .ok()
            })
            .collect();
        frames.sort();
        frames
    };
    let frame = |f: usize| killed.join(format!("frame_{f:05}.obj"));
    let killed_in_time = loop {
        if let Some(&k) = saved(&killed).last()
            && (0..=k + 1).all(|f| frame(f).exists())
        {
            child.kill().unwrap();
            break true;
        }
        if child.try_wait().unwrap().is_some() {
            break false;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    child.wait().unwrap();
    assert!(killed_in_time, "the run finished before it was killed");
    let n = scales.len();
    let missing: Vec<usize> = (0..n).filter(|&f| !frame(f).exists()).collect();
    assert!(!missing.is_empty(), "killed with frames left to mesh");
    // The first missing frame restarts at the latest state before it (a state is kept until
    // every frame from it to the next state is written): not at frame 0.
    let restart = saved(&killed)
        .into_iter()
        .filter(|&k| k <= missing[0])
        .max()
        .expect("a state before the first missing frame");
    let tracked = mesh(&files, &killed, &extra);
    assert!(
        restart >= 4 && tracked >= missing.len() && tracked <= n - restart,
        "restart {restart}, {tracked} frames tracked, missing {missing:?}"
    );
    assert!(
        !killed.join(".tracking").exists(),
        "states removed at the end"
    );
    for f in 0..scales.len() {
        let name = format!("frame_{f:05}.obj");
        let (a, b) = (
            std::fs::read(whole.join(&name)).unwrap(),
            std::fs::read(killed.join(&name)).unwrap(),
        );
        assert!(a == b, "{name} differs from the uninterrupted run's");
    }
}
