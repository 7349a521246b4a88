//! The articulation rule: phoneme timings -> the parametric head's expression parameters per
//! frame (docs/synthetic.md).
//!
//! Mouth: each phoneme has a target (jaw_open, lip_press, lip_round, lip_spread, lip_tuck) and a
//! dominance exp(-d / tau), d the time outside the segment's core (Cohen-Massaro coarticulation with c = 1); the mouth at t is
//! the dominance-weighted mean of the targets. Bilabials and labiodentals dominate strongly and
//! briefly, so p/b/m close the lips and f/v tuck the lower lip even between open vowels.
//! Eyes: blinks as a Poisson process (17 a minute), 100-200 ms each. Brows: a raise on long
//! (stressed) vowels and a slow drift.

use facetalk_nphm::parametric::{
    BLINK_LEFT, BLINK_RIGHT, BROW_RAISE, EXPRESSION_PARAMETERS, JAW_OPEN, LIP_PRESS, LIP_ROUND,
    LIP_SPREAD, LIP_TUCK,
};
use facetalk_tensor::SeededRng;

/// Raised whenever the rule's output changes, so that `synth` refuses to extend a dataset
/// articulated by an older rule (2: every English mnemonic classified, 2026-12-20).
pub const RULE_VERSION: u32 = 2;

/// Mouth target of a phoneme and its dominance (strength, time constant in ms).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// jaw_open, lip_press, lip_round, lip_spread, lip_tuck.
    pub mouth: [f32; 5],
    pub strength: f32,
    pub tau_ms: f32,
}

/// Phoneme classes of espeak-ng's English mnemonics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    Pause,
    Bilabial,
    Labiodental,
    Rounded,
    OpenVowel,
    MidVowel,
    CloseVowel,
    Spread,
    Consonant,
}

/// The class of an espeak-ng mnemonic; one it does not know moves the mouth as a weak consonant.
pub fn classify(phoneme: &str) -> Class {
    known_class(phoneme).unwrap_or(Class::Consonant)
}

/// A mnemonic without the stress marks espeak-ng may put before it (`'` primary, `,`
/// secondary, `%` unstressed, `=` stress on the syllable before): the one rule by which every
/// reader of phoneme timings compares phonemes.
pub fn without_stress(phoneme: &str) -> &str {
    phoneme.trim_start_matches(['\'', ',', '%', '='])
}

/// The class of every mnemonic the English voices speak (stress marks ignored). Variants
/// (`#`, `-`, `[`, a digit, `R` for the rhotic accents, a schwa offglide `@`) follow their base
/// phoneme: `aI2` is `aI`, `i@3` is `i@`, `t#` is `t`.
pub fn known_class(phoneme: &str) -> Option<Class> {
    let p = without_stress(phoneme);
    Some(match p {
        "" | "_" | "_:" | "_!" | "_|" | "_^_" => Class::Pause,
        _ if p.starts_with('_') => Class::Pause,
        "p" | "b" | "m" => Class::Bilabial,
        "f" | "v" => Class::Labiodental,
        "w" | "w#" | "u:" | "U" | "o:" | "O:" | "oU" | "O" | "0" | "O2" | "OI" | "U@" | "u"
        | "O@" | "o@" | "aU" | "S" | "Z" | "tS" | "dZ" | "r" | "r-" => Class::Rounded,
        "a" | "A:" | "aa" | "a#" | "aI" | "aI2" | "aI3" | "aI@" | "A@" | "a@" | "A" => {
            Class::OpenVowel
        }
        "E" | "e" | "e@" | "3:" | "3" | "@" | "@-" | "V" | "VR" | "@L" | "@2" | "@5" | "eI" => {
            Class::MidVowel
        }
        "i:" | "i" | "I" | "I#" | "I2" | "IR" | "I@" | "i@" | "i@3" | "j" => Class::CloseVowel,
        "s" | "z" | "t" | "t#" | "t[" | "t2" | "d" | "n" | "n-" | "l" | "T" | "D" => Class::Spread,
        "k" | "g" | "h" | "N" | "x" | "?" | ";" => Class::Consonant,
        _ => return None,
    })
}

pub fn target(class: Class) -> Target {
    let t = |mouth: [f32; 5], strength: f32, tau_ms: f32| Target {
        mouth,
        strength,
        tau_ms,
    };
    match class {
        Class::Pause => t([0.0; 5], 2.0, 50.0),
        Class::Bilabial => t([0.0, 1.0, 0.0, 0.0, 0.0], 25.0, 25.0),
        Class::Labiodental => t([0.08, 0.0, 0.0, 0.0, 1.0], 12.0, 30.0),
        Class::Rounded => t([0.35, 0.0, 0.9, 0.0, 0.0], 2.5, 80.0),
        Class::OpenVowel => t([1.0, 0.0, 0.0, 0.15, 0.0], 1.8, 90.0),
        Class::MidVowel => t([0.65, 0.0, 0.0, 0.2, 0.0], 1.5, 90.0),
        Class::CloseVowel => t([0.25, 0.0, 0.0, 0.8, 0.0], 1.4, 80.0),
        Class::Spread => t([0.15, 0.0, 0.0, 0.35, 0.0], 0.5, 50.0),
        Class::Consonant => t([0.25, 0.0, 0.0, 0.0, 0.0], 0.35, 50.0),
    }
}

/// Fraction of a segment over which its dominance is flat.
fn plateau(c: Class) -> f32 {
    match c {
        Class::Pause => 1.0,
        c if is_vowel(c) || c == Class::Rounded => 0.5,
        _ => 0.0,
    }
}

fn is_vowel(c: Class) -> bool {
    matches!(c, Class::OpenVowel | Class::MidVowel | Class::CloseVowel)
}

/// Frame count of `seconds` of audio at `fps` (the rule of `facetalk features`).
pub fn frame_count(seconds: f64, fps: f64) -> usize {
    (seconds * fps).round() as usize
}

/// Expression parameters of every frame: `phonemes` are `(start_ms, mnemonic)`, the last one
/// lasting to `seconds`; `seed` draws the blinks and brow drift.
pub fn articulate(phonemes: &[(u32, String)], seconds: f64, fps: f64, seed: u64) -> Vec<[f32; 8]> {
    let n = frame_count(seconds, fps);
    let total_ms = (seconds * 1000.0) as f32;
    // (centre ms, duration ms, class) per phoneme.
    let segments: Vec<(f32, f32, Class)> = phonemes
        .iter()
        .enumerate()
        .map(|(i, (start, name))| {
            let s = *start as f32;
            let e = phonemes
                .get(i + 1)
                .map_or(total_ms, |(next, _)| *next as f32)
                .max(s);
            (0.5 * (s + e), e - s, classify(name))
        })
        .collect();
    let mut rng = SeededRng::new(seed);
    let blinks = blink_times(&mut rng, total_ms);
    let drift_phase = rng.uniform() as f32 * std::f32::consts::TAU;
    (0..n)
        .map(|f| {
            let t = (f as f64 * 1000.0 / fps) as f32;
            let mut acc = [0.0f32; 5];
            let mut weight = 1e-3f32;
            // A weak relaxed target keeps silence neutral.
            for &(centre, duration, class) in &segments {
                let tg = target(class);
                // Dominance is flat over a core of the segment (all of a pause, half a vowel)
                // and decays outside it, so long sounds reach their targets.
                let core = 0.5 * duration * plateau(class);
                let distance = ((t - centre).abs() - core).max(0.0);
                let d = tg.strength * (-distance / tg.tau_ms).exp();
                weight += d;
                for (a, m) in acc.iter_mut().zip(tg.mouth) {
                    *a += d * m;
                }
            }
            let mut e = [0.0f32; 8];
            for (k, idx) in [JAW_OPEN, LIP_PRESS, LIP_ROUND, LIP_SPREAD, LIP_TUCK]
                .into_iter()
                .enumerate()
            {
                e[idx] = acc[k] / weight;
            }
            let blink = blinks
                .iter()
                .map(|&(start, dur)| {
                    let u = (t - start) / dur;
                    if (0.0..1.0).contains(&u) {
                        (std::f32::consts::PI * u).sin().powi(2)
                    } else {
                        0.0
                    }
                })
                .fold(0.0f32, f32::max);
            e[BLINK_LEFT] = blink;
            e[BLINK_RIGHT] = blink;
            let stress: f32 = segments
                .iter()
                .filter(|(_, dur, c)| is_vowel(*c) && *dur > 110.0)
                .map(|&(centre, _, _)| 0.35 * (-((t - centre) / 150.0).powi(2)).exp())
                .fold(0.0, f32::max);
            let drift = 0.12 * (t / 1700.0 + drift_phase).sin();
            e[BROW_RAISE] = (stress + drift).clamp(-1.0, 1.0);
            e
        })
        .collect()
}

/// Blink (start ms, duration ms) pairs: exponential gaps with a mean of 60 / 17 s.
fn blink_times(rng: &mut SeededRng, total_ms: f32) -> Vec<(f32, f32)> {
    let mean_gap = 60_000.0 / 17.0;
    let mut out = Vec::new();
    let mut t = -(1.0 - rng.uniform()).ln() as f32 * mean_gap * 0.5;
    while t < total_ms {
        let dur = 100.0 + 100.0 * rng.uniform() as f32;
        out.push((t, dur));
        t += dur + 200.0 - (1.0 - rng.uniform()).ln() as f32 * mean_gap;
    }
    out
}

/// Mouth-parameter names in the order of [`Target::mouth`].
pub const MOUTH: [&str; 5] = [
    EXPRESSION_PARAMETERS[JAW_OPEN],
    EXPRESSION_PARAMETERS[LIP_PRESS],
    EXPRESSION_PARAMETERS[LIP_ROUND],
    EXPRESSION_PARAMETERS[LIP_SPREAD],
    EXPRESSION_PARAMETERS[LIP_TUCK],
];
