//! [`Animator::run`]: an animation into a folder, resumable. The folder is claimed by a
//! fingerprint of every input and setting before any work; a rerun keeps the sampled codes and
//! the finished frames, and another run's folder is refused unless overwriting.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use facetalk_diffusion::SampleConfig;
use facetalk_kernels::Precision;
use facetalk_mesh::HeadMeshConfig;
use facetalk_nphm::HeadModel as _;
use facetalk_render::PreviewOptions;

use crate::animate::{AnimateOptions, Animator};
use crate::codes::{CODES_FILE, ExpressionSequence};
use crate::error::{PipelineError, Result};
use crate::fingerprint::{self, Claim, Fingerprint};
use crate::meshing::{MeshRun, mesh_frames};
use crate::preview::write_preview;
use crate::progress::Progress;
use crate::rig::{ArkitMapping, ArkitRig, LIVE_LINK_FILE, write_live_link_csv};
use crate::source::Source;

/// Sample `k` of several written to one file name: `NAME.EXT` -> `NAME.k.EXT` (`sample`'s codes,
/// `animate`'s previews; `animate` puts each sample's frames in `OUT/sample_k/`).
pub fn numbered(path: &Path, k: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!("{stem}.{k}{ext}"))
}

/// Everything that determines an animation: inputs by content, sampler and mesh settings.
fn fingerprint(animator: &Animator, job: &Job, mesh: &HeadMeshConfig) -> Result<Fingerprint> {
    let o = &job.options;
    let m = &animator.models;
    Fingerprint::default()
        .input("audio", &job.audio)?
        .input("identity", &job.identity)?
        .source("head model", &m.head.source)?
        .source("diffusion model", &m.diffusion.source)?
        .source("wav2vec2", &m.encoder.source)?
        .setting("sampler", &animator.sample_config(o))?
        .setting("samples", &o.samples)?
        .setting("mesh settings", mesh)?
        .setting("mesh format", &o.format.name())?
        .setting_unless_default("precision", &o.precision)?
        .setting_unless_default("rig", &job.rig)
}

impl Animator {
    /// The resumable job of `facetalk animate`: see [`Job`].
    pub fn run(&self, job: &Job, progress: &dyn Progress) -> Result<Report> {
        let animator = self;
        let started = Instant::now();
        let mut seconds: BTreeMap<String, f64> = BTreeMap::new();
        let options = &job.options;
        options.validate()?;
        if let Some((path, _)) = &job.preview {
            // Checked before any work: a run of minutes must not fail at its last step.
            facetalk_render::check_preview_path(path)?;
            if job.rig.is_some() {
                return Err(PipelineError::Invalid(
                    "a preview draws meshes; an animation written as ARKit weights has none".into(),
                ));
            }
        }
        let identity = animator.identity_file(&job.identity)?;
        let rig = match &job.rig {
            Some(mapping) => Some(ArkitRig::new(
                mapping,
                animator.models.head.model.expression_names(),
            )?),
            None => None,
        };
        let mesh_config = options
            .mesh
            .unwrap_or_else(|| animator.default_mesh_config());
        let print = fingerprint(animator, job, &mesh_config)?;
        let claim = print.claim_dir(&job.output, job.overwrite, has_animation, clear_animation)?;

        let samples = options.samples;
        let folders: Vec<PathBuf> = if samples == 1 {
            vec![job.output.clone()]
        } else {
            (0..samples)
                .map(|k| job.output.join(format!("sample_{k}")))
                .collect()
        };
        let code_paths: Vec<PathBuf> = folders.iter().map(|f| f.join(CODES_FILE)).collect();
        let codes_resumed = claim == Claim::Resume && code_paths.iter().all(|p| p.exists());
        let codes = if codes_resumed {
            tracing::info!(output = %job.output.display(), "resuming: codes already sampled");
            code_paths
                .iter()
                .map(ExpressionSequence::read)
                .collect::<Result<Vec<_>, _>>()?
        } else {
            let t = Instant::now();
            let features = animator.features(&job.audio, progress)?;
            seconds.insert("features".into(), t.elapsed().as_secs_f64());
            let t = Instant::now();
            let source = job.audio.display().to_string();
            let codes = animator.sample(&features, &source, options, progress)?;
            seconds.insert("sample".into(), t.elapsed().as_secs_f64());
            for (folder, (path, c)) in folders.iter().zip(code_paths.iter().zip(&codes)) {
                std::fs::create_dir_all(folder).map_err(|e| PipelineError::io(folder, e))?;
                c.write(path)?;
            }
            codes
        };
        let preview = job.preview.as_ref().map(|(path, look)| {
            let options = facetalk_render::PreviewOptions {
                frames: 12,
                audio: Some(job.audio.clone()),
                fps: animator.fps(),
                ..look.clone()
            };
            let path = move |k: usize| {
                if samples == 1 {
                    path.clone()
                } else {
                    numbered(path, k)
                }
            };
            (path, options)
        });
        let mut runs = Vec::new();
        let mut kept = Vec::new();
        if let Some(rig) = &rig {
            for (folder, c) in folders.iter().zip(&codes) {
                write_live_link_csv(&folder.join(LIVE_LINK_FILE), c, rig)?;
            }
        }
        let meshed = if rig.is_some() { &[][..] } else { &folders[..] };
        for (k, (folder, c)) in meshed.iter().zip(&codes).enumerate() {
            // A contact sheet's frames stay in memory for the preview; a video reads them back.
            let keep = match &preview {
                Some((path, o)) => {
                    facetalk_render::png_frames(&path(k), c.frames(), o).unwrap_or_default()
                }
                None => Vec::new(),
            };
            let (run, meshes) = mesh_frames(
                &animator.models.head.model,
                identity.clone(),
                c,
                mesh_config,
                folder,
                options.format,
                animator.device(),
                &keep,
                progress,
            )?;
            runs.push(run);
            kept.push(meshes);
        }
        seconds.insert("mesh".into(), runs.iter().map(|r| r.seconds_meshing).sum());
        seconds.insert("write".into(), runs.iter().map(|r| r.seconds_writing).sum());
        let t = Instant::now();
        if let Some((path, o)) = &preview {
            for (k, (folder, meshes)) in folders.iter().zip(kept).enumerate() {
                let files = facetalk_mesh::sequence_files(folder)?.open()?;
                let source = facetalk_render::KeptMeshes {
                    kept: meshes,
                    files: &files,
                };
                write_preview(&source, &path(k), o, progress)?;
            }
            seconds.insert("preview".into(), t.elapsed().as_secs_f64());
        }
        let total = started.elapsed().as_secs_f64();
        seconds.insert("total".into(), total);
        let frames = codes.first().map_or(0, |c| c.frames());
        let audio_seconds = frames as f64 / animator.fps();
        let m = &animator.models;
        let report = Report {
            producer: options.producer.clone(),
            inputs: Inputs {
                audio: Input::new(&Source::File(job.audio.clone()), &print, "audio"),
                identity: Input::new(&Source::File(job.identity.clone()), &print, "identity"),
                head_model: Input::new(&m.head.source, &print, "head model"),
                diffusion_model: Input::new(&m.diffusion.source, &print, "diffusion model"),
                wav2vec2: Input::new(&m.encoder.source, &print, "wav2vec2"),
            },
            frames,
            fps: animator.fps(),
            audio_seconds,
            samples,
            sampler: animator.sample_config(options),
            mesh_resolution: mesh_config.grid.resolution,
            mesh_format: match job.rig {
                Some(_) => "arkit-csv".into(),
                None => options.format.name().to_string(),
            },
            precision: options.precision,
            seconds,
            real_time_factor: total / audio_seconds.max(1e-9),
            resumed: codes_resumed || runs.iter().any(|r| r.meshed < r.frames),
            meshing: runs,
            peak_memory_mb: peak_memory_mb(),
        };
        let path = job.output.join(REPORT_FILE);
        report.write(&path)?;
        tracing::info!(
            real_time_factor = format!("{:.2}", report.real_time_factor),
            "report written to {}",
            path.display()
        );
        Ok(report)
    }
}

/// A resumable animation into a folder: `codes.safetensors`, the frames, an optional preview
/// and `report.json` (per sample `sample_k/` with `samples` > 1).
#[derive(Debug, Clone)]
pub struct Job {
    pub audio: PathBuf,
    /// Identity code file.
    pub identity: PathBuf,
    pub output: PathBuf,
    /// Replace another run's output in `output` (otherwise refused).
    pub overwrite: bool,
    pub options: AnimateOptions,
    /// A preview to write at the end (`.png` contact sheet, `.gif`, `.mp4`) and its look.
    pub preview: Option<(PathBuf, PreviewOptions)>,
    /// ARKit weights instead of meshes: `arkit.csv` (Live Link Face's layout) beside the codes.
    pub rig: Option<ArkitMapping>,
}

/// `report.json`: what went in, what came out, where the time went.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct Report {
    pub producer: String,
    pub inputs: Inputs,
    pub frames: usize,
    pub fps: f64,
    pub audio_seconds: f64,
    pub samples: usize,
    pub sampler: SampleConfig,
    pub mesh_resolution: usize,
    pub mesh_format: String,
    /// Of wav2vec 2.0's and the denoiser's products.
    pub precision: Precision,
    /// Per stage (features, sample, mesh, write, preview; a resumed run lacks the skipped ones)
    /// and in total.
    pub seconds: BTreeMap<String, f64>,
    /// Wall time over audio time (< 1: faster than real time).
    pub real_time_factor: f64,
    /// Whether codes or frames of an earlier run were kept (the times then cover less).
    pub resumed: bool,
    /// Per sample: frames meshed and tracked, queries per frame, meshing and writing seconds.
    pub meshing: Vec<MeshRun>,
    /// Peak resident memory of the process (Linux; 0 elsewhere).
    pub peak_memory_mb: f64,
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct Inputs {
    pub audio: Input,
    pub identity: Input,
    pub head_model: Input,
    pub diffusion_model: Input,
    pub wav2vec2: Input,
}

/// A file (or a model folder's `config.json` and `model.safetensors`) with its SHA-256, or a
/// bundled model by name.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct Input {
    pub path: String,
    pub sha256: Option<String>,
}

/// The report's name in a run's folder.
pub const REPORT_FILE: &str = "report.json";

impl Report {
    pub fn write(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_vec_pretty(self).expect("the report serializes");
        Ok(facetalk_tensor::atomic_write(path, |w| {
            std::io::Write::write_all(w, &json)
        })?)
    }

    /// A `report.json` as [`Self::write`] wrote it.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            PipelineError::Invalid(format!("{}: not an animate report: {e}", path.display()))
        })
    }
}

impl Input {
    /// `source`, its hash taken from the run's fingerprint part `part` (hashed once).
    fn new(source: &Source, print: &Fingerprint, part: &str) -> Self {
        Self {
            path: source.name(),
            sha256: source
                .path()
                .and_then(|_| print.sha256_of(part))
                .map(String::from),
        }
    }
}

/// Whether `dir` holds any output of an animation.
fn has_animation(dir: &Path) -> bool {
    dir.join(CODES_FILE).exists()
        || dir.join("sample_0").exists()
        || facetalk_mesh::sequence_files(dir).is_ok()
}

/// Removes an animation's outputs from `dir` (and nothing else).
fn clear_animation(dir: &Path) -> Result<()> {
    for name in [CODES_FILE, REPORT_FILE] {
        fingerprint::remove(&dir.join(name))?;
    }
    let entries = std::fs::read_dir(dir).map_err(|e| PipelineError::io(dir, e))?;
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name
            .strip_prefix("sample_")
            .is_some_and(|k| k.parse::<usize>().is_ok())
        {
            fingerprint::remove(&entry.path())?;
        }
    }
    facetalk_mesh::clear_sequence(dir)?;
    Ok(())
}

fn peak_memory_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}
