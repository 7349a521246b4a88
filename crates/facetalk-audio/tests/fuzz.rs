//! The WAV reader under random and mutated input (`facetalk_test_support::fuzz`).

use std::io::Cursor;
use std::path::Path;

use facetalk_test_support::fuzz::{CASES, config, input, names};
use proptest::prelude::*;

/// Stereo 16-bit PCM at 16 kHz, 64 frames.
fn wav_seed() -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::new(&mut out, spec).unwrap();
    for i in 0..64i16 {
        w.write_sample(i * 100).unwrap();
        w.write_sample(-i * 50).unwrap();
    }
    w.finalize().unwrap();
    out.into_inner()
}

proptest! {
    #![proptest_config(config(CASES))]

    #[test]
    fn wav(bytes in input(wav_seed())) {
        let path = Path::new("speech.wav");
        let r = facetalk_audio::decode_wav(Cursor::new(bytes), path).map(|_| ());
        names(r.map_err(|e| e.to_string()), path)?;
    }
}
