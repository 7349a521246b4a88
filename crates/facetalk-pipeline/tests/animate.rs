//! The pipeline called as a library: the bundled demo animates held-out speech in memory and
//! into a folder, reproducibly; models that were not trained together are refused.

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use facetalk_diffusion::SamplerKind;
use facetalk_mesh::HeadMeshConfig;
use facetalk_pipeline::{
    AnimateOptions, Animator, ExpressionSequence, Head, Job, Models, PipelineError,
    SamplerOverrides, Silent, demo,
};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

/// Few denoising steps and a coarse grid: the test is about the plumbing, not the look.
fn quick(seed: u64) -> AnimateOptions {
    let mut mesh = HeadMeshConfig::default();
    mesh.grid.resolution = 48;
    AnimateOptions {
        sampler: SamplerOverrides {
            sampler: Some(SamplerKind::Ddim),
            steps: Some(5),
            seed: Some(seed),
            ..SamplerOverrides::default()
        },
        mesh: Some(mesh),
        ..AnimateOptions::default()
    }
}

#[test]
fn the_demo_animates_speech_in_memory_reproducibly() {
    let animator = Animator::demo(Device::flex()).unwrap();
    let wav = repo("examples/speech.wav");
    let identity = demo::identity();
    let a = animator
        .animate(&wav, &identity, &quick(3), &Silent)
        .unwrap();
    let b = animator
        .animate(&wav, &identity, &quick(3), &Silent)
        .unwrap();
    let c = animator
        .animate(&wav, &identity, &quick(4), &Silent)
        .unwrap();
    let codes = &a.codes[0];
    // 4.875 s of speech at 24 fps.
    assert_eq!(codes.codes.shape, vec![117, 8]);
    assert_eq!(codes.fps, 24.0);
    assert_eq!(
        codes.codes, b.codes[0].codes,
        "the same seed, the same codes"
    );
    assert_ne!(codes.codes, c.codes[0].codes, "another seed, other codes");

    let meshes: Vec<_> = a.frames(0).unwrap().take(3).map(Result::unwrap).collect();
    assert!(meshes[0].faces.len() > 1000);
    // The parametric head keeps one topology; its vertices move with the codes.
    assert!(meshes.iter().all(|m| m.faces == meshes[0].faces));
    assert_ne!(meshes[0].positions, meshes[2].positions);
    assert_eq!(a.frames(0).unwrap().len(), 117);
    assert!(a.frames(1).is_err(), "one sample was drawn");

    let dir = tempfile::tempdir().unwrap();
    let run = a
        .write(0, dir.path(), facetalk_mesh::SequenceFormat::Obj, &Silent)
        .unwrap();
    assert_eq!(run.meshed, 117);
    let read = ExpressionSequence::read(dir.path().join("codes.safetensors")).unwrap();
    assert_eq!(read.codes, codes.codes);
    assert_eq!(read.metadata["seed"], "3");
    assert!(dir.path().join("frame_00116.obj").exists());
    let again = a
        .write(0, dir.path(), facetalk_mesh::SequenceFormat::Obj, &Silent)
        .unwrap();
    assert_eq!(again.meshed, 0, "frames already written are kept");
}

#[test]
fn a_job_resumes_its_own_folder_and_refuses_another_run() {
    let animator = Animator::demo(Device::flex()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut job = Job {
        audio: repo("tests/fixtures/audio/speech-5s.wav"),
        identity: repo("assets/demo/identity.bin"),
        output: dir.path().join("out"),
        overwrite: false,
        options: quick(1),
        preview: None,
        rig: None,
    };
    let first = animator.run(&job, &Silent).unwrap();
    assert!(!first.resumed);
    assert_eq!(first.meshing[0].meshed, first.frames);
    assert!(job.output.join("report.json").exists());
    let second = animator.run(&job, &Silent).unwrap();
    assert!(second.resumed);
    assert_eq!(second.meshing[0].meshed, 0);

    job.options = quick(2);
    match animator.run(&job, &Silent) {
        Err(PipelineError::Claimed { why, .. }) => assert!(why.contains("sampler"), "{why}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    job.overwrite = true;
    assert!(!animator.run(&job, &Silent).unwrap().resumed);
}

#[test]
fn a_head_model_of_another_code_size_is_refused() {
    let device = Device::flex();
    let models = Models {
        head: Head::load(
            &repo("tests/fixtures/nphm/backward_small.safetensors"),
            &device,
        )
        .unwrap(),
        ..demo::models(&device).unwrap()
    };
    let e = Animator::new(models, device)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("8-d expression codes") && e.contains("not trained together"),
        "{e}"
    );
}
