//! Speech as it arrives: 16 kHz 16-bit PCM from a pipe or a file, raw (s16le) or with a WAV
//! header, read in chunks as it comes.
//!
//! A WAV header written to a pipe cannot know the data's length (ffmpeg writes a placeholder),
//! so after the `data` chunk's header everything up to the end of the input is samples.

use std::io::{ErrorKind, Read};

use crate::error::{AudioError, Result};
use crate::wav::WAV2VEC2_RATE;

/// 16 kHz PCM read chunk by chunk, mono (channels averaged).
pub struct PcmStream<R> {
    reader: R,
    channels: usize,
    /// Bytes read ahead of the samples (what the header sniffing consumed).
    carry: Vec<u8>,
    name: String,
}

fn bad(name: &str, message: String) -> AudioError {
    AudioError::Invalid(format!("{name}: {message}"))
}

impl<R: Read> PcmStream<R> {
    /// Reads a WAV header if the input starts with one (it must say 16 kHz, 16-bit PCM);
    /// otherwise the input is raw s16le mono. `name` is for error messages.
    pub fn open(mut reader: R, name: &str) -> Result<Self> {
        let io = |e: std::io::Error| bad(name, format!("reading: {e}"));
        let mut head = [0u8; 12];
        let got = read_up_to(&mut reader, &mut head).map_err(io)?;
        if got < 12 || &head[..4] != b"RIFF" || &head[8..12] != b"WAVE" {
            return Ok(Self {
                reader,
                channels: 1,
                carry: head[..got].to_vec(),
                name: name.into(),
            });
        }
        let mut channels = None;
        loop {
            let mut chunk = [0u8; 8];
            if read_up_to(&mut reader, &mut chunk).map_err(io)? < 8 {
                return Err(bad(name, "WAV header ends before its data chunk".into()));
            }
            let size = u32::from_le_bytes([chunk[4], chunk[5], chunk[6], chunk[7]]) as usize;
            match &chunk[..4] {
                b"fmt " => {
                    if !(16..=1 << 16).contains(&size) {
                        return Err(bad(name, format!("WAV fmt chunk of {size} bytes")));
                    }
                    let mut fmt = vec![0u8; size + size % 2];
                    reader.read_exact(&mut fmt).map_err(io)?;
                    let format = u16::from_le_bytes([fmt[0], fmt[1]]);
                    let n = u16::from_le_bytes([fmt[2], fmt[3]]) as usize;
                    let rate = u32::from_le_bytes([fmt[4], fmt[5], fmt[6], fmt[7]]);
                    let bits = u16::from_le_bytes([fmt[14], fmt[15]]);
                    // 0xFFFE: WAVE_FORMAT_EXTENSIBLE, PCM in its sub-format here.
                    if !(format == 1 || format == 0xFFFE) || bits != 16 || n == 0 {
                        return Err(bad(
                            name,
                            format!(
                                "a streamed WAV must be 16-bit PCM, found format {format}, \
                                 {bits} bits, {n} channels (convert: ffmpeg -i IN -ar 16000 \
                                 -ac 1 -f s16le -)"
                            ),
                        ));
                    }
                    if rate != WAV2VEC2_RATE {
                        return Err(bad(
                            name,
                            format!(
                                "a streamed WAV must be at 16000 Hz, found {rate} Hz (convert: \
                                 ffmpeg -i IN -ar 16000 -ac 1 -f s16le -)"
                            ),
                        ));
                    }
                    channels = Some(n);
                }
                b"data" => {
                    let Some(channels) = channels else {
                        return Err(bad(name, "WAV data chunk before its fmt chunk".into()));
                    };
                    return Ok(Self {
                        reader,
                        channels,
                        carry: Vec::new(),
                        name: name.into(),
                    });
                }
                _ => {
                    let skip = size + size % 2;
                    std::io::copy(&mut (&mut reader).take(skip as u64), &mut std::io::sink())
                        .map_err(io)?;
                }
            }
        }
    }

    /// Up to `frames` samples (fewer only at the end of the input); `None` at the end.
    pub fn next_chunk(&mut self, frames: usize) -> Result<Option<Vec<f32>>> {
        let frame_bytes = 2 * self.channels;
        let want = frames.max(1) * frame_bytes;
        let mut bytes = std::mem::take(&mut self.carry);
        if bytes.len() > want {
            self.carry = bytes.split_off(want);
        }
        let have = bytes.len();
        if have < want {
            bytes.resize(want, 0);
            let got = read_up_to(&mut self.reader, &mut bytes[have..])
                .map_err(|e| bad(&self.name, format!("reading: {e}")))?;
            bytes.truncate(have + got);
        }
        let whole = bytes.len() / frame_bytes * frame_bytes;
        let mut rest = bytes[whole..].to_vec();
        rest.append(&mut self.carry);
        self.carry = rest;
        if whole == 0 {
            return Ok(None);
        }
        let scale = 1.0 / (32768.0 * self.channels as f32);
        Ok(Some(
            bytes[..whole]
                .chunks_exact(frame_bytes)
                .map(|frame| {
                    let sum: f32 = frame
                        .chunks_exact(2)
                        .map(|s| i16::from_le_bytes([s[0], s[1]]) as f32)
                        .sum();
                    sum * scale
                })
                .collect(),
        ))
    }
}

/// Reads until `buf` is full or the input ends; the bytes read.
fn read_up_to(reader: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match reader.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wav_header(rate: u32, channels: u16, bits: u16, data_len: u32) -> Vec<u8> {
        let mut h = Vec::new();
        h.extend(b"RIFF");
        h.extend(u32::MAX.to_le_bytes());
        h.extend(b"WAVE");
        h.extend(b"LIST");
        h.extend(3u32.to_le_bytes());
        h.extend([1, 2, 3, 0]); // odd chunk, padded
        h.extend(b"fmt ");
        h.extend(16u32.to_le_bytes());
        h.extend(1u16.to_le_bytes());
        h.extend(channels.to_le_bytes());
        h.extend(rate.to_le_bytes());
        h.extend((rate * channels as u32 * 2).to_le_bytes());
        h.extend((channels * 2).to_le_bytes());
        h.extend(bits.to_le_bytes());
        h.extend(b"data");
        h.extend(data_len.to_le_bytes());
        h
    }

    fn read_all(bytes: Vec<u8>, chunk: usize) -> Result<Vec<f32>> {
        let mut s = PcmStream::open(std::io::Cursor::new(bytes), "input")?;
        let mut out = Vec::new();
        while let Some(c) = s.next_chunk(chunk)? {
            assert!(c.len() <= chunk);
            out.extend(c);
        }
        Ok(out)
    }

    #[test]
    fn raw_and_wav_input_give_the_same_samples_in_any_chunks() {
        let values: Vec<i16> = (0..1001).map(|i| (i * 37 % 2000 - 1000) as i16).collect();
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let expected: Vec<f32> = values.iter().map(|&v| v as f32 / 32768.0).collect();
        for chunk in [1, 7, 160, 5000] {
            assert_eq!(read_all(raw.clone(), chunk).unwrap(), expected);
            // A pipe's header: the data length is a placeholder.
            let mut wav = wav_header(16_000, 1, 16, 0);
            wav.extend(&raw);
            assert_eq!(read_all(wav, chunk).unwrap(), expected);
        }
        // Stereo is averaged.
        let mut wav = wav_header(16_000, 2, 16, 8);
        for (l, r) in [(1000i16, 3000i16), (-2000, 0)] {
            wav.extend(l.to_le_bytes());
            wav.extend(r.to_le_bytes());
        }
        let got = read_all(wav, 10).unwrap();
        assert_eq!(got, vec![2000.0 / 32768.0, -1000.0 / 32768.0]);
        // An odd trailing byte is not a sample.
        assert_eq!(read_all(vec![0, 64, 7], 4).unwrap(), vec![0.5]);
    }

    #[test]
    fn wav_streams_at_other_rates_or_depths_are_refused_with_the_fix() {
        let e = read_all(wav_header(44_100, 1, 16, 0), 10).unwrap_err();
        assert!(
            e.to_string().contains("44100 Hz") && e.to_string().contains("ffmpeg"),
            "{e}"
        );
        let e = read_all(wav_header(16_000, 1, 24, 0), 10).unwrap_err();
        assert!(e.to_string().contains("24 bits"), "{e}");
        let mut cut = wav_header(16_000, 1, 16, 0);
        cut.truncate(30);
        assert!(read_all(cut, 10).is_err());
    }
}
