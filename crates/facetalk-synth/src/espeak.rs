//! Phoneme-timed speech from libespeak-ng, loaded at run time (Debian `libespeak-ng1`), so the
//! project builds without it and a missing library is one clear error.
//!
//! C API facts (speak_lib.h, espeak-ng 1.51): `espeak_Initialize(AUDIO_OUTPUT_SYNCHRONOUS = 2,
//! 0, NULL, espeakINITIALIZE_PHONEME_EVENTS = 1)` returns the sample rate; the synth callback
//! receives 16-bit mono samples and an event array ended by type 0; type 7 events are phonemes,
//! `audio_position` their start in ms and `id.string` the mnemonic. The library is global and
//! not thread-safe: one mutex guards every call.
//!
//! Each utterance is spoken by a freshly loaded library with libc's `rand` reseeded: libespeak-ng
//! keeps state from one utterance to the next, in its own statics and in `rand` (srand alone or a
//! reload alone leaves the next utterance different), and `espeak_Terminate` then
//! `espeak_Initialize` hangs the next synth. Loaded
//! afresh (about 10 ms), the same sentence and voice give the same samples whatever was spoken
//! before, so a resumed `synth` writes what an uninterrupted one does.

use std::ffi::{CString, c_char, c_int, c_uint, c_void};
use std::sync::Mutex;

use crate::error::{Result, SynthError};

const LIBRARY: &str = "libespeak-ng.so.1";
const AUDIO_OUTPUT_SYNCHRONOUS: c_int = 2;
const INITIALIZE_PHONEME_EVENTS: c_int = 1;
const POS_CHARACTER: c_int = 1;
const CHARS_UTF8: c_uint = 1;
const PARAMETER_RATE: c_int = 1;
const PARAMETER_PITCH: c_int = 3;
const EVENT_LIST_TERMINATED: c_int = 0;
const EVENT_WORD: c_int = 1;
const EVENT_PHONEME: c_int = 7;

/// `espeak_EVENT` on x86-64 / aarch64 (LP64).
#[repr(C)]
struct Event {
    kind: c_int,
    unique_identifier: c_uint,
    text_position: c_int,
    length: c_int,
    audio_position: c_int,
    sample: c_int,
    user_data: *mut c_void,
    id: [u8; 8],
}

type Callback = unsafe extern "C" fn(*mut i16, c_int, *mut Event) -> c_int;

struct Api {
    lib: libloading::Library,
    set_voice: unsafe extern "C" fn(*const c_char) -> c_int,
    set_parameter: unsafe extern "C" fn(c_int, c_int, c_int) -> c_int,
    synth: unsafe extern "C" fn(
        *const c_void,
        usize,
        c_uint,
        c_int,
        c_uint,
        c_uint,
        *mut c_uint,
        *mut c_void,
    ) -> c_int,
    synchronize: unsafe extern "C" fn() -> c_int,
    terminate: unsafe extern "C" fn() -> c_int,
    sample_rate: u32,
}

unsafe extern "C" {
    /// libc's; libespeak-ng draws from `rand`.
    fn srand(seed: c_uint);
}

/// glibc's seed before any `srand`: what the first utterance of a process always got.
const RAND_SEED: c_uint = 1;

/// What the callback collects during one `espeak_Synth`.
#[derive(Default)]
struct Collected {
    samples: Vec<i16>,
    phonemes: Vec<(u32, String)>,
    word_starts: Vec<usize>,
}

/// Held for a whole utterance: load, synth and unload.
static ENGINE: Mutex<()> = Mutex::new(());
static COLLECTED: Mutex<Collected> = Mutex::new(Collected {
    samples: Vec::new(),
    phonemes: Vec::new(),
    word_starts: Vec::new(),
});

unsafe extern "C" fn collect(wav: *mut i16, n: c_int, events: *mut Event) -> c_int {
    let Ok(mut out) = COLLECTED.lock() else {
        return 1;
    };
    if !wav.is_null() && n > 0 {
        // SAFETY: espeak passes `n` valid samples.
        out.samples
            .extend_from_slice(unsafe { std::slice::from_raw_parts(wav, n as usize) });
    }
    let mut e = events;
    // SAFETY: the array is terminated by an event of type 0.
    while !e.is_null() && unsafe { (*e).kind } != EVENT_LIST_TERMINATED {
        let ev = unsafe { &*e };
        if ev.kind == EVENT_WORD {
            let next = out.phonemes.len();
            out.word_starts.push(next);
        }
        if ev.kind == EVENT_PHONEME {
            let end = ev.id.iter().position(|&b| b == 0).unwrap_or(8);
            let name = String::from_utf8_lossy(&ev.id[..end]).into_owned();
            out.phonemes.push((ev.audio_position.max(0) as u32, name));
        }
        e = unsafe { e.add(1) };
    }
    0
}

impl Api {
    /// Loads and initialises the library. Call only under `ENGINE`'s lock.
    fn load() -> std::result::Result<Self, String> {
        // SAFETY: loading a C library and resolving symbols of the documented signatures.
        unsafe {
            let lib = libloading::Library::new(LIBRARY).map_err(|e| e.to_string())?;
            fn get<T: Copy>(lib: &libloading::Library, name: &str) -> Result<T, String> {
                // SAFETY: the caller names the symbol's C signature as T.
                unsafe { lib.get::<T>(name.as_bytes()) }
                    .map(|s| *s)
                    .map_err(|e| format!("{name}: {e}"))
            }
            let initialize: unsafe extern "C" fn(c_int, c_int, *const c_char, c_int) -> c_int =
                get(&lib, "espeak_Initialize")?;
            let set_callback: unsafe extern "C" fn(Option<Callback>) =
                get(&lib, "espeak_SetSynthCallback")?;
            let (set_voice, set_parameter, synth, synchronize, terminate) = (
                get(&lib, "espeak_SetVoiceByName")?,
                get(&lib, "espeak_SetParameter")?,
                get(&lib, "espeak_Synth")?,
                get(&lib, "espeak_Synchronize")?,
                get(&lib, "espeak_Terminate")?,
            );
            srand(RAND_SEED);
            let rate = initialize(
                AUDIO_OUTPUT_SYNCHRONOUS,
                0,
                std::ptr::null(),
                INITIALIZE_PHONEME_EVENTS,
            );
            if rate <= 0 {
                return Err(format!(
                    "espeak_Initialize returned {rate} (no espeak-ng-data?)"
                ));
            }
            set_callback(Some(collect));
            Ok(Api {
                lib,
                set_voice,
                set_parameter,
                synth,
                synchronize,
                terminate,
                sample_rate: rate as u32,
            })
        }
    }

    /// Frees the library's buffers and unloads it, so the next `load` starts from its initial
    /// state.
    fn unload(self) {
        // SAFETY: initialised by `load`; nothing of the library is used after this.
        unsafe {
            (self.terminate)();
        }
        drop(self.lib);
    }
}

/// How one utterance is spoken.
#[derive(Debug, Clone, PartialEq)]
pub struct Voice {
    /// espeak-ng voice and variant, e.g. `en-us+f3`.
    pub name: String,
    /// Words per minute (espeak-ng's default is 175).
    pub rate: u32,
    /// Base pitch 0-100 (default 50).
    pub pitch: u32,
}

/// Speech and its phonemes: `(start_ms, mnemonic)`, pauses `_` / `_:`.
#[derive(Debug, Clone, PartialEq)]
pub struct Utterance {
    pub sample_rate: u32,
    pub samples: Vec<i16>,
    pub phonemes: Vec<(u32, String)>,
    /// Where each word begins: the index of its first phoneme in `phonemes` (word events).
    pub word_starts: Vec<usize>,
}

impl Utterance {
    pub fn seconds(&self) -> f64 {
        self.samples.len() as f64 / self.sample_rate as f64
    }
}

/// Speaks `text` with `voice`: the same samples for the same arguments, whatever was spoken
/// before in the process.
pub fn speak(text: &str, voice: &Voice) -> Result<Utterance> {
    let name = CString::new(voice.name.as_str())
        .map_err(|_| SynthError::UnknownVoice(voice.name.clone()))?;
    let text_c = CString::new(text).map_err(|_| SynthError::Unspeakable(text.into()))?;
    let _engine = ENGINE
        .lock()
        .map_err(|_| SynthError::Espeak("a previous call panicked".into()))?;
    let api = Api::load().map_err(SynthError::EspeakMissing)?;
    let sample_rate = api.sample_rate;
    let spoken = synthesize(&api, &text_c, &name, voice);
    api.unload();
    spoken.map_err(|status| match status {
        Status::UnknownVoice => SynthError::UnknownVoice(voice.name.clone()),
        Status::Failed(code) => SynthError::Espeak(format!("espeak_Synth returned {code}")),
    })?;
    let collected = std::mem::take(
        &mut *COLLECTED
            .lock()
            .map_err(|_| SynthError::Espeak("callback panicked".into()))?,
    );
    let speech = collected.phonemes.iter().any(|(_, p)| !p.starts_with('_'));
    if collected.samples.is_empty() || !speech {
        return Err(SynthError::Unspeakable(text.into()));
    }
    Ok(Utterance {
        sample_rate,
        samples: collected.samples,
        phonemes: collected.phonemes,
        word_starts: collected.word_starts,
    })
}

/// How an `espeak_Synth` failed.
enum Status {
    UnknownVoice,
    Failed(c_int),
}

/// One `espeak_Synth` into `COLLECTED`.
fn synthesize(
    api: &Api,
    text: &CString,
    name: &CString,
    voice: &Voice,
) -> std::result::Result<(), Status> {
    // SAFETY: valid C strings; the callback only touches COLLECTED.
    unsafe {
        if (api.set_voice)(name.as_ptr()) != 0 {
            return Err(Status::UnknownVoice);
        }
        (api.set_parameter)(PARAMETER_RATE, voice.rate as c_int, 0);
        (api.set_parameter)(PARAMETER_PITCH, voice.pitch as c_int, 0);
        if let Ok(mut c) = COLLECTED.lock() {
            *c = Collected::default();
        }
        let bytes = text.as_bytes_with_nul();
        let status = (api.synth)(
            bytes.as_ptr().cast(),
            bytes.len(),
            0,
            POS_CHARACTER,
            0,
            CHARS_UTF8,
            std::ptr::null_mut(),
            std::ptr::null_mut(),
        );
        (api.synchronize)();
        if status != 0 {
            return Err(Status::Failed(status));
        }
    }
    Ok(())
}
