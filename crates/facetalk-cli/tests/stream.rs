//! `facetalk stream` fed through a pipe: frames come out in order while the speech is still
//! going in, none before the audio it needs, and the streamed mouth follows a held-out clip's
//! true motion about as well as offline `animate` does (docs/streaming.md).

mod common;

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{facetalk, ok, root};

/// Correlation of the streamed mouth opening with clip1's truth and the share of its bilabials
/// the lips close at (measured with the default settings: 0.636 and 9 of 11; offline `animate`:
/// 0.651 and 10 of 11). One clip is one draw: docs/streaming.md measures 24 a held-out set.
const CORRELATION: f64 = 0.55;
const CLOSURE: f64 = 0.7;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_piped_stream_emits_frames_in_order_as_the_speech_arrives() {
    let clip = root().join("examples/heldout/clip1.wav");
    let wav = facetalk_audio::load_wav_16k(&clip).unwrap();
    let pcm: Vec<u8> = wav
        .samples
        .iter()
        .flat_map(|&x| ((x.clamp(-1.0, 1.0) * 32767.0).round() as i16).to_le_bytes())
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stream");
    let mut child = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args([
            "stream",
            "--id",
            s(&root().join("assets/demo/identity.bin")),
            "--format",
            "arkit-csv",
            "-o",
            s(&out),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The speech goes in at twice its speed, 10 ms at a time; `written` is how many samples
    // have gone in.
    let written = Arc::new(Mutex::new(0usize));
    let mut stdin = child.stdin.take().unwrap();
    let writer = {
        let written = written.clone();
        std::thread::spawn(move || {
            let start = Instant::now();
            for (i, chunk) in pcm.chunks(320).enumerate() {
                let due = start + Duration::from_micros(5_000 * i as u64);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                stdin.write_all(chunk).unwrap();
                stdin.flush().unwrap();
                *written.lock().unwrap() += chunk.len() / 2;
            }
            Instant::now()
        })
    };
    let mut lines = Vec::new();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        lines.push((line, *written.lock().unwrap(), Instant::now()));
    }
    let input_closed = writer.join().unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );

    let frames = (wav.samples.len() as f64 * 24.0 / 16_000.0).round() as usize;
    assert_eq!(lines.len(), frames);
    let lookahead = 80.0 * 16.0;
    for (i, (line, written, _)) in lines.iter().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["frame"].as_u64(), Some(i as u64), "in order");
        assert_eq!(v["code"].as_array().unwrap().len(), 8);
        assert!(v["parameters"]["jaw_open"].is_number());
        assert!(v["latency_ms"].as_f64().unwrap() >= 0.0);
        // Not before the audio at its instant and look-ahead went in (the last frames come
        // when the input ends).
        let needed = v["time"].as_f64().unwrap() * 16_000.0 + lookahead;
        assert!(
            *written as f64 >= needed.min(wav.samples.len() as f64),
            "frame {i} after {written} samples"
        );
    }
    // Streaming, not reading everything first: most frames are out before the input closes.
    let early = lines.iter().filter(|(_, _, at)| *at < input_closed).count();
    assert!(
        early * 2 > frames,
        "{early} of {frames} frames before the input closed"
    );

    // The streamed mouth against the truth, as the offline demo test measures it.
    let csv = std::fs::read_to_string(out.join("arkit.csv")).unwrap();
    assert_eq!(csv.lines().count(), frames + 1);
    let meshes = dir.path().join("meshes");
    let head = root().join("assets/demo/nphm.safetensors");
    let id = root().join("assets/demo/identity.bin");
    let mesh = |codes: &Path, to: &Path| {
        let args = ["--nphm", s(&head), "--id", s(&id), "--resolution", "64"];
        let mut all = vec!["mesh", s(codes)];
        all.extend(args);
        all.extend(["--format", "pc2", "-o", s(to)]);
        ok(&facetalk(&all));
    };
    mesh(&out.join("codes.safetensors"), &meshes);
    let truth = dir.path().join("truth");
    mesh(
        &root().join("examples/heldout/clip1.truth.safetensors"),
        &truth,
    );
    let metrics = dir.path().join("metrics.json");
    let phonemes = root().join("examples/heldout/clip1.phonemes.tsv");
    ok(&facetalk(&[
        "evaluate",
        s(&meshes),
        "--truth",
        s(&truth),
        "--phonemes",
        s(&phonemes),
        "-o",
        s(&metrics),
    ]));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&metrics).unwrap()).unwrap();
    let correlation = m["truth"]["correlation"].as_f64().unwrap();
    let closure = &m["bilabial_closure"];
    let (closed, bilabials) = (
        closure["closed"].as_u64().unwrap(),
        closure["bilabials"].as_u64().unwrap(),
    );
    eprintln!("streamed: correlation {correlation:.3}, closed at {closed} of {bilabials}");
    assert!(correlation >= CORRELATION, "{correlation}");
    assert!(
        closed as f64 >= CLOSURE * bilabials as f64,
        "{closed} / {bilabials}"
    );
}

#[test]
fn stream_input_errors_name_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("44k.wav");
    // A WAV header at 44.1 kHz on standard input: refused with the conversion to use.
    let mut header = Vec::new();
    header.extend(b"RIFF\xff\xff\xff\xffWAVEfmt ");
    header.extend(16u32.to_le_bytes());
    header.extend(1u16.to_le_bytes());
    header.extend(1u16.to_le_bytes());
    header.extend(44_100u32.to_le_bytes());
    header.extend(88_200u32.to_le_bytes());
    header.extend(2u16.to_le_bytes());
    header.extend(16u16.to_le_bytes());
    header.extend(b"data\0\0\0\0");
    header.extend([0u8; 4000]);
    std::fs::write(&wav, &header).unwrap();
    let id = root().join("assets/demo/identity.bin");
    let mut child = Command::new(env!("CARGO_BIN_EXE_facetalk"))
        .args(["stream", "--id", s(&id)])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The stream may refuse before reading it all: a broken pipe here is fine.
    let _ = child.stdin.take().unwrap().write_all(&header);
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("standard input") && err.contains("44100 Hz"),
        "{err}"
    );
    // A missing file.
    let o = facetalk(&["stream", "--id", s(&id), "--input", "no-such.pcm"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such.pcm"));
    // Mesh formats that need the whole sequence.
    let o = facetalk(&[
        "stream",
        "--id",
        s(&id),
        "--input",
        s(&root().join("examples/heldout/clip1.wav")),
        "--format",
        "pc2",
        "-o",
        s(&dir.path().join("x")),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("obj or ply"));
}
