//! Speech and a head identity to a mesh sequence (paper Fig. 2): wav2vec 2.0 features ->
//! diffusion sampling of expression codes -> one head mesh per frame.
//!
//! [`Animator::animate`] keeps everything in memory ([`Animation`]: the codes, a frame
//! iterator); [`Animator::run`] is the resumable job of `facetalk animate`, writing the codes,
//! the frames, a preview and `report.json` into a folder it claims by fingerprint (`job`).

use std::path::Path;

use burn::prelude::*;
use facetalk_diffusion::SampleConfig;
use facetalk_kernels::Precision;
use facetalk_mesh::{HeadMeshConfig, HeadMesher, Mesh, SequenceFormat};
use facetalk_nphm::{HeadModel as _, IdentityState};
use facetalk_tensor::HostTensor;

use crate::codes::{CODES_FILE, CodeKind, ExpressionSequence};
use crate::error::{Context, PipelineError, Result};
use crate::fingerprint::Fingerprint;
use crate::meshing::{MeshRun, mesh_frames};
use crate::models::Models;
use crate::progress::Progress;
use crate::sampling::SamplerOverrides;
use crate::source::Source;

/// How to animate: sampler, samples, precision, meshing.
#[derive(Debug, Clone)]
pub struct AnimateOptions {
    pub sampler: SamplerOverrides,
    /// Sequences drawn for the same audio (diversity).
    pub samples: usize,
    /// Of wav2vec 2.0's and the denoiser's products (the encoder is set when loading).
    pub precision: Precision,
    /// `None`: [`Animator::default_mesh_config`].
    pub mesh: Option<HeadMeshConfig>,
    pub format: SequenceFormat,
    /// What files written with the codes name as their producer.
    pub producer: String,
}

impl Default for AnimateOptions {
    fn default() -> Self {
        Self {
            sampler: SamplerOverrides::default(),
            samples: 1,
            precision: Precision::default(),
            mesh: None,
            format: SequenceFormat::Obj,
            producer: format!("facetalk {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

impl AnimateOptions {
    pub fn validate(&self) -> Result<()> {
        if self.samples == 0 {
            return Err(PipelineError::Invalid(
                "--samples must be at least 1".into(),
            ));
        }
        self.sampler.validate()?;
        if let Some(mesh) = &self.mesh {
            mesh.grid.validate()?;
        }
        Ok(())
    }
}

/// The models of an animation on one device.
pub struct Animator {
    pub models: Models,
    device: Device,
}

impl Animator {
    /// Refuses models that were not trained together.
    pub fn new(models: Models, device: Device) -> Result<Self> {
        models.check()?;
        Ok(Self { models, device })
    }

    /// The bundled demo models (no download).
    pub fn demo(device: Device) -> Result<Self> {
        Self::new(crate::demo::models(&device)?, device)
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Frames per second of the animation (the diffusion model's).
    pub fn fps(&self) -> f64 {
        self.models.diffusion.model.fps
    }

    /// The mesh settings a run without any uses: the defaults, at [`crate::demo::RESOLUTION`]
    /// for the bundled head.
    pub fn default_mesh_config(&self) -> HeadMeshConfig {
        let mut config = HeadMeshConfig::default();
        if matches!(self.models.head.source, Source::Bundled { .. }) {
            config.grid.resolution = crate::demo::RESOLUTION;
        }
        config
    }

    /// The diffusion model's sampling config with `options`' overrides.
    pub fn sample_config(&self, options: &AnimateOptions) -> SampleConfig {
        options.sampler.apply(
            &self.models.diffusion.model.config.sampling,
            options.precision,
        )
    }

    /// An identity code of the head model's length, as the head model's state.
    pub fn identity(&self, code: &[f32]) -> Result<IdentityState> {
        let len = code.len();
        let code = Tensor::<1>::from_data(TensorData::new(code.to_vec(), [len]), &self.device);
        Ok(self.models.head.model.identity(code)?)
    }

    /// An identity code file (`.bin`, `.npy`, `.safetensors`) as the head model's state.
    pub fn identity_file(&self, path: &Path) -> Result<IdentityState> {
        let head = &self.models.head;
        let code = head.code(path, CodeKind::Identity, &self.device)?;
        Ok(head.model.identity(code)?)
    }

    /// wav2vec 2.0 features of a WAV file at the animation's frame rate.
    pub fn features(&self, wav: &Path, progress: &dyn Progress) -> Result<HostTensor> {
        let m = &self.models;
        m.encoder.features_for(&m.diffusion.model, wav, progress)
    }

    /// `options.samples` expression sequences for `features` [N, hidden], recording `source`.
    pub fn sample(
        &self,
        features: &HostTensor,
        source: &str,
        options: &AnimateOptions,
        progress: &dyn Progress,
    ) -> Result<Vec<ExpressionSequence>> {
        options.validate()?;
        self.models.diffusion.sample(
            features,
            source,
            &self.sample_config(options),
            options.samples,
            &options.producer,
            &self.device,
            progress,
        )
    }

    /// Speech to expression codes in memory: features, then `options.samples` sequences.
    pub fn animate(
        &self,
        wav: &Path,
        identity: &[f32],
        options: &AnimateOptions,
        progress: &dyn Progress,
    ) -> Result<Animation<'_>> {
        options.validate()?;
        let identity_code = identity.to_vec();
        let identity = self.identity(identity)?;
        let features = self.features(wav, progress)?;
        let codes = self.sample(&features, &wav.display().to_string(), options, progress)?;
        Ok(Animation {
            animator: self,
            identity,
            identity_code,
            mesh: options.mesh.unwrap_or_else(|| self.default_mesh_config()),
            codes,
        })
    }
}

/// Sampled expression codes of one identity, meshed on demand.
pub struct Animation<'a> {
    animator: &'a Animator,
    identity: IdentityState,
    identity_code: Vec<f32>,
    mesh: HeadMeshConfig,
    /// One sequence per sample.
    pub codes: Vec<ExpressionSequence>,
}

impl Animation<'_> {
    fn sequence(&self, sample: usize) -> Result<&ExpressionSequence> {
        self.codes.get(sample).ok_or_else(|| {
            PipelineError::Invalid(format!(
                "sample {sample} of an animation of {}",
                self.codes.len()
            ))
        })
    }

    /// Sample `sample`'s meshes, frame by frame, meshed as they are asked for.
    pub fn frames(&self, sample: usize) -> Result<Frames<'_>> {
        let a = self.animator;
        Ok(Frames {
            mesher: HeadMesher::new(
                &a.models.head.model,
                self.identity.clone(),
                self.mesh,
                &a.device,
            )?,
            codes: self.sequence(sample)?,
            next: 0,
            device: &a.device,
        })
    }

    /// Writes sample `sample`'s codes (`codes.safetensors`) and meshes into `dir` in `format`.
    /// The folder is claimed by fingerprint (the codes, the head model and identity, the mesh
    /// settings): writing the same animation again keeps the frames already there, and a folder
    /// holding another animation is refused.
    pub fn write(
        &self,
        sample: usize,
        dir: &Path,
        format: SequenceFormat,
        progress: &dyn Progress,
    ) -> Result<MeshRun> {
        let codes = self.sequence(sample)?;
        let a = self.animator;
        let bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        Fingerprint::default()
            .bytes("codes", &bytes(&codes.codes.data))
            .bytes("identity", &bytes(&self.identity_code))
            .source("head model", &a.models.head.source)?
            .setting("mesh settings", &self.mesh)?
            .setting("mesh format", &format.name())?
            .claim_dir(dir, false, has_sequence, facetalk_mesh::clear_sequence)?;
        codes.write(dir.join(CODES_FILE))?;
        let (run, _) = mesh_frames(
            &a.models.head.model,
            self.identity.clone(),
            codes,
            self.mesh,
            dir,
            format,
            &a.device,
            &[],
            progress,
        )?;
        Ok(run)
    }
}

fn has_sequence(dir: &Path) -> bool {
    dir.join(CODES_FILE).exists() || facetalk_mesh::sequence_files(dir).is_ok()
}

/// The meshes of one sequence, in order.
pub struct Frames<'a> {
    mesher: HeadMesher<'a, facetalk_nphm::NphmModel>,
    codes: &'a ExpressionSequence,
    next: usize,
    device: &'a Device,
}

impl Iterator for Frames<'_> {
    type Item = Result<Mesh>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.codes.frames() {
            return None;
        }
        let f = self.next;
        self.next += 1;
        let code = self.codes.frame(f);
        let code =
            Tensor::<1>::from_data(TensorData::new(code.to_vec(), [code.len()]), self.device);
        Some(
            self.mesher
                .frame(code)
                .map(|(mesh, _)| mesh)
                .context(|| format!("frame {f}")),
        )
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.codes.frames() - self.next;
        (left, Some(left))
    }
}

impl ExactSizeIterator for Frames<'_> {}
