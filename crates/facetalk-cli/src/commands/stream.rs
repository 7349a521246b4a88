//! `facetalk stream`: speech as it arrives (a pipe or a file) to one JSON line per frame, each
//! printed as soon as it is final ([`facetalk_pipeline::Streamer`]); optionally meshes or a
//! Live Link Face CSV into a folder, written frame by frame.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use facetalk_audio::{PcmStream, WAV2VEC2_RATE, load_wav_16k};
use facetalk_pipeline::stream::{Arrivals, StreamConfig};
use facetalk_pipeline::{AnimateOptions, Streamer};
use facetalk_tensor::load_toml;

use crate::args::{DeviceArgs, ModelArgs, PrecisionArgs, SamplerArgs};

mod sinks;

/// Audio is read and handed on in chunks of this much (10 ms).
const CHUNK: usize = 160;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Identity code of the head (`.bin`, `.npy` or `.safetensors`).
    #[arg(long)]
    pub id: PathBuf,
    /// The speech: 16 kHz s16le PCM or a WAV stream (a WAV file may have any rate); `-` or
    /// absent: standard input.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Read the input at the speed of speech (a file as if it were spoken now).
    #[arg(long)]
    pub realtime: bool,
    /// Stream settings (TOML, see configs/stream.toml); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Audio after a frame's instant awaited before drawing it, ms [config: lookahead_ms].
    #[arg(long)]
    pub lookahead_ms: Option<f64>,
    /// Audio between two updates, ms [config: update_ms].
    #[arg(long)]
    pub update_ms: Option<f64>,
    /// Past audio the encoder sees, s [config: audio_context_s].
    #[arg(long)]
    pub audio_context_s: Option<f64>,
    /// Emitted frames each update continues [config: motion_context_frames].
    #[arg(long)]
    pub motion_context_frames: Option<usize>,
    #[command(flatten)]
    pub models: ModelArgs,
    #[command(flatten)]
    pub sampler: SamplerArgs,
    #[command(flatten)]
    pub precision: PrecisionArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Also write into this folder, frame by frame: meshes (`--format obj|ply`) or a Live Link
    /// Face CSV (`--format arkit-csv`: arkit.csv); codes.safetensors at the end.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// obj, ply or arkit-csv (what --output receives).
    #[arg(long, default_value = "obj")]
    pub format: String,
    /// ARKit mapping (TOML, see configs/arkit.toml) [default: the parametric head's].
    #[arg(long)]
    pub arkit_config: Option<PathBuf>,
    /// Write a summary (frames, latency percentiles, update times) as JSON here.
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

impl Args {
    fn stream_config(&self) -> Result<StreamConfig> {
        let mut c: StreamConfig = match &self.config {
            Some(path) => load_toml(path)?,
            None => StreamConfig::default(),
        };
        c.lookahead_ms = self.lookahead_ms.unwrap_or(c.lookahead_ms);
        c.update_ms = self.update_ms.unwrap_or(c.update_ms);
        c.audio_context_s = self.audio_context_s.unwrap_or(c.audio_context_s);
        c.motion_context_frames = self
            .motion_context_frames
            .unwrap_or(c.motion_context_frames);
        c.validate()?;
        Ok(c)
    }
}

pub fn run(args: Args) -> Result<()> {
    args.sampler.validate()?;
    if args.sampler.samples != 1 {
        bail!("stream draws one sequence: --samples must be 1");
    }
    if !["obj", "ply", "arkit-csv"].contains(&args.format.as_str()) {
        bail!(
            "--format {:?}: a stream writes obj or ply frame by frame, or arkit-csv",
            args.format
        );
    }
    let config = args.stream_config()?;
    let precision = args.precision.precision;
    let animator = args.models.animator(precision, args.device.device()?)?;
    let options = AnimateOptions {
        sampler: args.sampler.overrides(),
        precision,
        producer: format!("facetalk {} stream", env!("CARGO_PKG_VERSION")),
        ..AnimateOptions::default()
    };
    let mut streamer = Streamer::new(&animator, config, &options)?;
    let identity = animator.identity_file(&args.id)?;
    let audio = read_input(args.input.clone(), args.realtime);
    std::thread::scope(|scope| -> Result<()> {
        let mut sinks = sinks::Sinks::open(scope, &args, &animator, identity)?;
        let mut arrivals = Arrivals::default();
        let mut report = sinks::Report::default();
        let started = Instant::now();
        // A chunk of audio in (none: the end), and each frame's line out as soon as the update
        // that drew it returns.
        let mut step = |chunk: Option<(Vec<f32>, Instant)>| -> Result<()> {
            let frames = match chunk {
                Some((samples, at)) => {
                    arrivals.record(samples.len(), at);
                    streamer.push(&samples)?
                }
                None => streamer.finish()?,
            };
            for frame in frames {
                let now = Instant::now();
                let arrived = arrivals.of(frame.sample()).unwrap_or(now);
                let latency_ms = now.saturating_duration_since(arrived).as_secs_f64() * 1e3;
                report.latencies_ms.push(latency_ms);
                report.frame(&frame);
                sinks.frame(&frame, latency_ms)?;
            }
            let updates = streamer.take_update_seconds();
            report.update_ms.extend(updates.iter().map(|s| s * 1e3));
            Ok(())
        };
        for chunk in audio {
            step(Some(chunk?))?;
        }
        step(None)?;
        report.seconds = started.elapsed().as_secs_f64();
        report.log();
        if let Some(path) = &args.stats {
            report.write(path, streamer.config(), animator.fps())?;
        }
        sinks.finish(&streamer, &report)
    })
}

/// The input's samples in 10 ms chunks with the instant each arrived, read on a thread of its
/// own so that arrival times do not wait for the sampler.
fn read_input(
    path: Option<PathBuf>,
    realtime: bool,
) -> mpsc::Receiver<Result<(Vec<f32>, Instant)>> {
    let (tx, rx) = mpsc::sync_channel(1024);
    std::thread::spawn(move || {
        let send = |r| tx.send(r).is_ok();
        let mut pace = Pacing::new(realtime);
        let stdin = path.as_deref().is_none_or(|p| p == Path::new("-"));
        let result = (|| -> Result<()> {
            if !stdin {
                let path = path.as_deref().expect("a file");
                if is_wav_file(path)? {
                    // A WAV file may have any rate: decoded whole and resampled.
                    let wav = load_wav_16k(path)?;
                    for chunk in wav.samples.chunks(CHUNK) {
                        pace.wait(chunk.len());
                        if !send(Ok((chunk.to_vec(), Instant::now()))) {
                            return Ok(());
                        }
                    }
                    return Ok(());
                }
            }
            let (reader, name): (Box<dyn std::io::Read>, String) = match &path {
                Some(p) if !stdin => (
                    Box::new(std::fs::File::open(p).with_context(|| p.display().to_string())?),
                    p.display().to_string(),
                ),
                _ => (Box::new(std::io::stdin().lock()), "standard input".into()),
            };
            let mut pcm = PcmStream::open(reader, &name)?;
            while let Some(chunk) = pcm.next_chunk(CHUNK)? {
                pace.wait(chunk.len());
                if !send(Ok((chunk, Instant::now()))) {
                    return Ok(());
                }
            }
            Ok(())
        })();
        if let Err(e) = result {
            send(Err(e));
        }
    });
    rx
}

fn is_wav_file(path: &Path) -> Result<bool> {
    let mut head = [0u8; 4];
    let mut file = std::fs::File::open(path).with_context(|| path.display().to_string())?;
    let n =
        std::io::Read::read(&mut file, &mut head).with_context(|| path.display().to_string())?;
    Ok(n == 4 && &head == b"RIFF")
}

/// Holds each chunk back until the speech it holds would have been spoken.
struct Pacing {
    start: Option<Instant>,
    sent: usize,
}

impl Pacing {
    fn new(realtime: bool) -> Self {
        Self {
            start: realtime.then(Instant::now),
            sent: 0,
        }
    }

    fn wait(&mut self, samples: usize) {
        self.sent += samples;
        if let Some(start) = self.start {
            let due = start + Duration::from_secs_f64(self.sent as f64 / WAV2VEC2_RATE as f64);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
    }
}

/// Flushes standard output after each line: a reader downstream gets each frame at once.
pub(crate) fn print_line(line: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(line.as_bytes())?;
    out.write_all(b"\n")?;
    out.flush()?;
    Ok(())
}
