//! glTF sequences (`--format gltf`): written through `SequenceWriter` (interrupted and resumed),
//! then read back by the `gltf` crate, which validates the document, and by our own reader.

use facetalk_mesh::{Mesh, SequenceFormat, SequenceWriter, read_glb, sequence_files};

/// An octahedron whose top vertex rises and whose sides widen with the frame number.
fn frame(f: usize) -> Mesh {
    let (h, w) = (1.0 + 0.1 * f as f32, 1.0 + 0.05 * f as f32);
    let mut m = Mesh {
        positions: vec![
            [w, 0.0, 0.0],
            [-w, 0.0, 0.0],
            [0.0, h, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, w],
            [0.0, 0.0, -w],
        ],
        normals: Vec::new(),
        faces: vec![
            [0, 2, 4],
            [4, 2, 1],
            [1, 2, 5],
            [5, 2, 0],
            [4, 3, 0],
            [1, 3, 4],
            [5, 3, 1],
            [0, 3, 5],
        ],
    };
    m.compute_normals();
    m
}

#[test]
fn gltf_sequences_validate_resume_and_play_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, fps) = (6, 24.0);
    // An interrupted run: three frames staged, no animation.glb yet.
    let mut w = SequenceWriter::open(dir.path(), SequenceFormat::Gltf, frames)
        .unwrap()
        .with_fps(fps);
    for f in 0..3 {
        w.write(f, &frame(f)).unwrap();
    }
    w.finish().unwrap();
    assert!(!dir.path().join("animation.glb").exists());
    // The rerun resumes after them.
    let mut w = SequenceWriter::open(dir.path(), SequenceFormat::Gltf, frames)
        .unwrap()
        .with_fps(fps);
    assert!(w.done(2) && !w.done(3));
    for f in 3..frames {
        w.write(f, &frame(f)).unwrap();
    }
    w.finish().unwrap();
    let mut left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["animation.glb"], "staging files are removed");

    let bytes = std::fs::read(dir.path().join("animation.glb")).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).expect("a valid glTF document");
    let blob = gltf.blob.as_deref().expect("a binary chunk");
    let mesh = gltf.meshes().next().expect("a mesh");
    let primitive = mesh.primitives().next().expect("a primitive");
    let reader = primitive.reader(|_| Some(blob));
    let base: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(base, frame(0).positions);
    let normals: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
    assert_eq!(normals.len(), base.len());
    let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    let expected: Vec<u32> = frame(0).faces.iter().flatten().copied().collect();
    assert_eq!(indices, expected);
    let targets: Vec<Vec<[f32; 3]>> = reader
        .read_morph_targets()
        .map(|(positions, _, _)| positions.expect("position deltas").collect())
        .collect();
    assert_eq!(targets.len(), frames);
    for (f, delta) in targets.iter().enumerate() {
        for ((b, d), want) in base.iter().zip(delta).zip(&frame(f).positions) {
            for a in 0..3 {
                assert!((b[a] + d[a] - want[a]).abs() < 1e-6, "frame {f}");
            }
        }
    }

    let animation = gltf.animations().next().expect("an animation");
    let channel = animation.channels().next().expect("a channel");
    assert_eq!(channel.target().node().index(), 0);
    assert_eq!(
        channel.target().property(),
        gltf::animation::Property::MorphTargetWeights
    );
    assert_eq!(
        channel.sampler().interpolation(),
        gltf::animation::Interpolation::Linear
    );
    let keys = channel.reader(|_| Some(blob));
    let times: Vec<f32> = keys.read_inputs().unwrap().collect();
    let expected: Vec<f32> = (0..frames).map(|f| (f as f64 / fps) as f32).collect();
    assert_eq!(times, expected);
    let weights: Vec<f32> = match keys.read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::MorphTargetWeights(w) => w.into_f32().collect(),
        _ => panic!("the channel keys morph weights"),
    };
    assert_eq!(weights.len(), frames * frames);
    for key in 0..frames {
        for target in 0..frames {
            let want = if key == target { 1.0 } else { 0.0 };
            assert_eq!(
                weights[key * frames + target],
                want,
                "key {key}, target {target}"
            );
        }
    }

    // Our reader, and the sequence reader previews use.
    let (topology, positions) = read_glb(&dir.path().join("animation.glb")).unwrap();
    assert_eq!(topology.faces, frame(0).faces);
    assert_eq!(positions.len(), frames);
    let files = sequence_files(dir.path()).unwrap();
    assert_eq!(files.len().unwrap(), frames);
    let last = files.read(&[frames - 1]).unwrap().remove(0);
    for (got, want) in last.positions.iter().zip(&frame(frames - 1).positions) {
        for a in 0..3 {
            assert!((got[a] - want[a]).abs() < 1e-6);
        }
    }
    assert_eq!(last.normals.len(), last.positions.len());

    // A truncated file is an error naming it, not a panic.
    let cut = dir.path().join("cut.glb");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_glb(&cut).unwrap_err().to_string();
    assert!(err.contains("cut.glb"), "{err}");
}
