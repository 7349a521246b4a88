//! Where a stream's frames go: a JSON line each on standard output, and optionally meshes or
//! Live Link Face CSV rows in a folder, with the codes at the end.

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::ScopedJoinHandle;

use anyhow::{Context, Result, anyhow, bail};
use facetalk_mesh::{HeadMesher, SequenceFormat, write_frame_file};
use facetalk_nphm::{HeadModel as _, IdentityState};
use facetalk_pipeline::codes::{CODES_FILE, ExpressionSequence};
use facetalk_pipeline::rig::LIVE_LINK_FILE;
use facetalk_pipeline::stream::{StreamConfig, StreamFrame};
use facetalk_pipeline::{Animator, ArkitMapping, ArkitRig, LiveLinkCsv, Streamer};
use facetalk_tensor::{HostTensor, load_toml};
use serde_json::json;

use super::{Args, print_line};

/// Frames a mesh writer may fall behind before the stream waits for it.
const MESH_BACKLOG: usize = 240;

enum Folder<'scope> {
    Meshes {
        frames: mpsc::SyncSender<(usize, Vec<f32>)>,
        /// Taken when joined.
        writer: Option<ScopedJoinHandle<'scope, Result<()>>>,
    },
    Csv {
        file: BufWriter<File>,
        csv: LiveLinkCsv,
        rig: ArkitRig,
    },
}

pub struct Sinks<'scope> {
    names: Option<&'static [&'static str]>,
    folder: Option<(PathBuf, Folder<'scope>)>,
    codes: Vec<f32>,
    dim: usize,
    fps: f64,
}

impl<'scope> Sinks<'scope> {
    pub fn open<'env>(
        scope: &'scope std::thread::Scope<'scope, 'env>,
        args: &Args,
        animator: &'env Animator,
        identity: IdentityState,
    ) -> Result<Self> {
        let head = &animator.models.head.model;
        let names = head.expression_names();
        let folder = match &args.output {
            None => None,
            Some(dir) => {
                std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
                let folder = if args.format == "arkit-csv" {
                    let mapping: ArkitMapping = match &args.arkit_config {
                        Some(path) => load_toml(path)?,
                        None => ArkitMapping::default(),
                    };
                    let path = dir.join(LIVE_LINK_FILE);
                    let mut file = BufWriter::new(
                        File::create(&path).with_context(|| path.display().to_string())?,
                    );
                    file.write_all(LiveLinkCsv::header().as_bytes())?;
                    Folder::Csv {
                        file,
                        csv: LiveLinkCsv::new(animator.fps())?,
                        rig: ArkitRig::new(&mapping, names)?,
                    }
                } else {
                    let format = match args.format.as_str() {
                        "ply" => SequenceFormat::Ply,
                        _ => SequenceFormat::Obj,
                    };
                    let (frames, received) = mpsc::sync_channel::<(usize, Vec<f32>)>(MESH_BACKLOG);
                    let dir = dir.clone();
                    let config = animator.default_mesh_config();
                    let writer = scope.spawn(move || {
                        let device = animator.device();
                        let mut mesher = HeadMesher::new(head, identity, config, device)?;
                        for (f, code) in received {
                            let len = code.len();
                            let code = burn::prelude::Tensor::<1>::from_data(
                                burn::prelude::TensorData::new(code, [len]),
                                device,
                            );
                            let (mesh, _) = mesher.frame(code)?;
                            write_frame_file(&dir, f, format, &mesh)?;
                        }
                        Ok(())
                    });
                    Folder::Meshes {
                        frames,
                        writer: Some(writer),
                    }
                };
                Some((dir.clone(), folder))
            }
        };
        Ok(Self {
            names,
            folder,
            codes: Vec::new(),
            dim: animator.models.diffusion.model.config.model.expression_dim,
            fps: animator.fps(),
        })
    }

    pub fn frame(&mut self, frame: &StreamFrame, latency_ms: f64) -> Result<()> {
        let line = Line {
            frame: frame.index,
            time: frame.time_s,
            latency_ms: (latency_ms * 10.0).round() / 10.0,
            update: frame.update,
            code: &frame.code,
            parameters: self.names.map(|names| Named(names, &frame.code)),
        };
        print_line(&serde_json::to_string(&line)?)?;
        match &mut self.folder {
            None => return Ok(()),
            Some((_, Folder::Meshes { frames, writer })) => {
                if frames.send((frame.index, frame.code.clone())).is_err() {
                    // The writer ended early: its error says why.
                    join(writer.take())?;
                    bail!("the mesh writer stopped");
                }
            }
            Some((_, Folder::Csv { file, csv, rig })) => {
                file.write_all(csv.row(frame.index, &rig.weights(&frame.code)).as_bytes())?;
                file.flush()?;
            }
        }
        self.codes.extend_from_slice(&frame.code);
        Ok(())
    }

    /// Waits for the mesh writer and writes the codes.
    pub fn finish(self, streamer: &Streamer, report: &Report) -> Result<()> {
        let Some((dir, folder)) = self.folder else {
            return Ok(());
        };
        match folder {
            Folder::Meshes { frames, writer } => {
                drop(frames);
                join(writer)?;
            }
            Folder::Csv { mut file, .. } => file.flush()?,
        }
        let n = streamer.emitted();
        let mut metadata = std::collections::BTreeMap::new();
        metadata.insert(
            "producer".into(),
            format!("facetalk {} stream", env!("CARGO_PKG_VERSION")),
        );
        metadata.insert(
            "stream".into(),
            serde_json::to_string(streamer.config()).unwrap_or_default(),
        );
        let sequence = ExpressionSequence {
            codes: HostTensor::new(vec![n, self.dim], self.codes),
            fps: self.fps,
            metadata,
        };
        let path = dir.join(CODES_FILE);
        sequence
            .write(&path)
            .with_context(|| path.display().to_string())?;
        tracing::info!(
            frames = n,
            output = %dir.display(),
            seconds = format!("{:.2}", report.seconds),
            "stream written"
        );
        Ok(())
    }
}

fn join(writer: Option<ScopedJoinHandle<'_, Result<()>>>) -> Result<()> {
    match writer {
        Some(w) => w.join().map_err(|_| anyhow!("the mesh writer panicked"))?,
        None => Ok(()),
    }
}

/// One frame on standard output.
#[derive(serde::Serialize)]
struct Line<'a> {
    frame: usize,
    /// The frame's instant in the audio, s.
    time: f64,
    /// From the arrival of the audio at the frame's instant to this line.
    latency_ms: f64,
    /// The update that drew it.
    update: u64,
    code: &'a [f32],
    /// The head model's named parameters, where it has them.
    #[serde(skip_serializing_if = "Option::is_none")]
    parameters: Option<Named<'a>>,
}

/// Names and values as one JSON object, in the model's order.
struct Named<'a>(&'static [&'static str], &'a [f32]);

impl serde::Serialize for Named<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap as _;
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (name, value) in self.0.iter().zip(self.1) {
            map.serialize_entry(name, value)?;
        }
        map.end()
    }
}

/// Latencies and update times of a stream, and its jitter at the seams between updates.
#[derive(Debug, Default)]
pub struct Report {
    pub latencies_ms: Vec<f64>,
    pub update_ms: Vec<f64>,
    pub seconds: f64,
    seams: Jitter,
    elsewhere: Jitter,
    /// The last two frames' codes and updates.
    previous: Vec<(Vec<f32>, u64)>,
}

/// Mean size of the codes' second difference |x[f+1] - 2 x[f] + x[f-1]| over some frames.
#[derive(Debug, Default, Clone, Copy)]
struct Jitter {
    sum: f64,
    frames: usize,
}

impl Jitter {
    fn mean(self) -> f64 {
        self.sum / self.frames.max(1) as f64
    }
}

impl Report {
    /// Frame `frame` was emitted: its second difference is charged to the seams where an
    /// update boundary lies among its three frames, elsewhere otherwise.
    pub fn frame(&mut self, frame: &StreamFrame) {
        if let [(a, ua), (b, ub)] = &self.previous[..] {
            let size = a
                .iter()
                .zip(b)
                .zip(&frame.code)
                .map(|((a, b), c)| ((c - 2.0 * b + a) as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            let part = if *ua == frame.update && *ub == frame.update {
                &mut self.elsewhere
            } else {
                &mut self.seams
            };
            part.sum += size;
            part.frames += 1;
        }
        self.previous.push((frame.code.clone(), frame.update));
        if self.previous.len() > 2 {
            self.previous.remove(0);
        }
    }
}

/// Median, 95th percentile and largest of some values.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Spread {
    median: f64,
    p95: f64,
    max: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Self {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let at = |q| facetalk_eval::quantile(&sorted, q);
        Self {
            median: at(0.5),
            p95: at(0.95),
            max: at(1.0),
        }
    }
}

impl Report {
    pub fn log(&self) {
        let (latency, update) = (Spread::of(&self.latencies_ms), Spread::of(&self.update_ms));
        tracing::info!(
            frames = self.latencies_ms.len(),
            seconds = format!("{:.2}", self.seconds),
            latency_median_ms = format!("{:.0}", latency.median),
            latency_p95_ms = format!("{:.0}", latency.p95),
            update_median_ms = format!("{:.0}", update.median),
            jitter_at_seams = format!("{:.4}", self.seams.mean()),
            jitter_elsewhere = format!("{:.4}", self.elsewhere.mean()),
            "streamed"
        );
    }

    pub fn write(&self, path: &Path, config: &StreamConfig, fps: f64) -> Result<()> {
        let value = json!({
            "frames": self.latencies_ms.len(),
            "fps": fps,
            "seconds": self.seconds,
            "threads": rayon::current_num_threads(),
            "config": config,
            "latency_ms": Spread::of(&self.latencies_ms),
            "update_ms": Spread::of(&self.update_ms),
            "updates": self.update_ms.len(),
            "jitter": {
                "seams": self.seams.mean(),
                "elsewhere": self.elsewhere.mean(),
                "seam_frames": self.seams.frames,
                "other_frames": self.elsewhere.frames,
            },
        });
        let text = serde_json::to_string_pretty(&value)?;
        facetalk_tensor::atomic_write(path, |w| w.write_all(text.as_bytes()))
            .with_context(|| path.display().to_string())?;
        Ok(())
    }
}
