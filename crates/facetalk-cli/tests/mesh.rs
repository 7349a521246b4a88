//! `facetalk mesh` through the binary: one file per frame, resume.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

use facetalk_core::{HostTensor, TensorFile, write_safetensors};

#[test]
fn meshes_every_frame_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/nphm/backward_small.safetensors");
    let io = TensorFile::open(&model).unwrap();
    let z = &io.tensors["in.z_exp"].data;
    let codes: Vec<f32> = [1.0f32, 0.5, 0.0]
        .iter()
        .flat_map(|s| z.iter().map(move |v| v * s))
        .collect();
    let seq = dir.path().join("codes.safetensors");
    write_safetensors(
        &seq,
        &[("expression", &HostTensor::new(vec![3, 16], codes))],
        BTreeMap::new(),
    )
    .unwrap();
    let id = dir.path().join("id.safetensors");
    write_safetensors(
        &id,
        &[("identity", &io.tensors["in.z_geo"])],
        BTreeMap::new(),
    )
    .unwrap();
    let out = dir.path().join("meshes");
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_facetalk"))
            .args([
                "mesh",
                seq.to_str().unwrap(),
                "--nphm",
                model.to_str().unwrap(),
                "--id",
                id.to_str().unwrap(),
            ])
            .args(["--resolution", "33", "-o", out.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let o = run();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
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
        ["frame_00000.obj", "frame_00001.obj", "frame_00002.obj"]
    );
    // Resume: delete one frame; only it is written again, the others are left untouched.
    let kept = std::fs::metadata(out.join("frame_00000.obj"))
        .unwrap()
        .modified()
        .unwrap();
    std::fs::remove_file(out.join("frame_00001.obj")).unwrap();
    assert!(run().status.success());
    assert!(out.join("frame_00001.obj").exists());
    assert_eq!(
        std::fs::metadata(out.join("frame_00000.obj"))
            .unwrap()
            .modified()
            .unwrap(),
        kept
    );
    let (models, _) =
        tobj::load_obj(out.join("frame_00001.obj"), &tobj::LoadOptions::default()).unwrap();
    assert!(!models[0].mesh.indices.is_empty());
}
