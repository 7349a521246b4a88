//! The speech corpus: sentences (generated from a seeded grammar, free text from a lexicon, plus
//! any given verbatim) and the voices, rates and pitches they are spoken with (a TOML spec,
//! `configs/corpus.toml`).

use std::path::Path;

use facetalk_tensor::SeededRng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SynthError};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorpusSpec {
    /// Seed of the sentence grammar and of the voice choice.
    pub seed: u64,
    /// Generated sentences (distinct).
    pub generated: usize,
    /// Free-text sentences (distinct): 5-10 words drawn from a lexicon of common English
    /// words (`lexicon`), after the generated ones; the phoneme sequences the grammar lacks.
    pub free_text: usize,
    /// Sentences used verbatim, before the generated ones.
    pub sentences: Vec<String>,
    /// espeak-ng voices with variants (`en-us+f3`).
    pub voices: Vec<String>,
    /// Words per minute and base pitches; each utterance draws one of each.
    pub rates: Vec<u32>,
    pub pitches: Vec<u32>,
    /// Sentences per subject (each subject speaks a different slice of the corpus).
    pub per_subject: usize,
}

impl Default for CorpusSpec {
    fn default() -> Self {
        let bases = ["en-us", "en", "en-gb-scotland", "en-gb-x-rp", "en-029"];
        let variants = [
            "", "+f1", "+f2", "+f3", "+f4", "+m1", "+m2", "+m3", "+m4", "+m5",
        ];
        let voices = bases
            .iter()
            .flat_map(|b| variants.iter().map(move |v| format!("{b}{v}")))
            .collect();
        Self {
            seed: 7,
            generated: 500,
            free_text: 0,
            sentences: Vec::new(),
            voices,
            rates: vec![140, 165, 190],
            pitches: vec![35, 50, 65],
            per_subject: 20,
        }
    }
}

/// One utterance of the corpus.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    pub text: String,
    pub voice: crate::espeak::Voice,
}

impl CorpusSpec {
    pub fn load(path: &Path) -> Result<Self> {
        let spec: Self = facetalk_tensor::load_toml(path)?;
        spec.validate(path)?;
        Ok(spec)
    }

    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |message: &str| SynthError::Corpus {
            path: path.into(),
            message: message.into(),
        };
        if self.voices.is_empty() {
            return Err(bad("`voices` is empty"));
        }
        if self.rates.is_empty() || self.rates.iter().any(|&r| !(80..=450).contains(&r)) {
            return Err(bad("`rates` must be words per minute in 80..=450"));
        }
        if self.pitches.is_empty() || self.pitches.iter().any(|&p| p > 100) {
            return Err(bad("`pitches` must be in 0..=100"));
        }
        if self.per_subject == 0 {
            return Err(bad("`per_subject` must be at least 1"));
        }
        if self.sentences.is_empty() && self.generated == 0 && self.free_text == 0 {
            return Err(bad(
                "no sentences: set `generated`, `free_text` or `sentences`",
            ));
        }
        if let Some(s) = self.sentences.iter().find(|s| s.trim().is_empty()) {
            return Err(bad(&format!("empty sentence {s:?}")));
        }
        Ok(())
    }

    /// Every sentence: the verbatim ones, then the generated ones, then the free text.
    pub fn texts(&self) -> Vec<String> {
        let mut out = self.sentences.clone();
        out.extend(generate_sentences(self.generated, self.seed));
        out.extend(crate::lexicon::free_sentences(self.free_text, self.seed));
        out
    }

    /// The utterances of subject `s`: `per_subject` consecutive sentences (wrapping), each with
    /// a voice, rate and pitch drawn from the seed.
    pub fn subject_items(&self, texts: &[String], s: usize) -> Vec<Item> {
        let mut rng = SeededRng::new(self.seed ^ (0x5bd1e995u64.wrapping_mul(s as u64 + 1)));
        (0..self.per_subject)
            .map(|k| {
                let text = texts[(s * self.per_subject + k) % texts.len()].clone();
                let pick = |rng: &mut SeededRng, n: usize| (rng.next_u64() % n as u64) as usize;
                let name = self.voices[pick(&mut rng, self.voices.len())].clone();
                let rate = self.rates[pick(&mut rng, self.rates.len())];
                let pitch = self.pitches[pick(&mut rng, self.pitches.len())];
                Item {
                    text,
                    voice: crate::espeak::Voice { name, rate, pitch },
                }
            })
            .collect()
    }
}

const SUBJECTS: [&str; 24] = [
    "The old man",
    "My mother",
    "A busy baker",
    "Every pupil",
    "The young woman",
    "Bob",
    "The farmer",
    "Our neighbour",
    "A famous poet",
    "The blue bird",
    "Maria",
    "The doctor",
    "Peter",
    "A tall boy",
    "The quiet monk",
    "Five friends",
    "The pilot",
    "Mabel",
    "The fisherman",
    "Uncle Paul",
    "The weaver",
    "A brave mouse",
    "The barber",
    "Violet",
];
const VERBS: [&str; 24] = [
    "bought",
    "found",
    "painted",
    "moved",
    "borrowed",
    "fixed",
    "watched",
    "opened",
    "played with",
    "pushed",
    "carried",
    "brought",
    "loved",
    "measured",
    "wove",
    "polished",
    "followed",
    "visited",
    "mapped",
    "believed in",
    "forgot",
    "shaped",
    "bumped into",
    "whispered about",
];
const OBJECTS: [&str; 32] = [
    "a purple umbrella",
    "the broken mirror",
    "a map of Boston",
    "my favourite movie",
    "the big brown box",
    "a bowl of soup",
    "the moon",
    "five fresh plums",
    "a very fine violin",
    "the wooden boat",
    "a pair of blue shoes",
    "the beautiful valley",
    "some warm bread",
    "the family photo",
    "a heavy suitcase",
    "the football",
    "an empty bottle",
    "a funny poem",
    "the museum map",
    "a woollen sweater",
    "the old piano",
    "a bag of apples",
    "the yellow balloon",
    "the happy puppy",
    "a few pebbles",
    "the morning paper",
    "a bamboo flute",
    "the marble statue",
    "a cheap watch",
    "the smooth pebble",
    "his own boots",
    "a new phone",
];
const PLACES: [&str; 24] = [
    "by the bridge",
    "on Monday morning",
    "in the park",
    "before lunch",
    "at the market",
    "near the harbour",
    "after the movie",
    "in February",
    "beside the fountain",
    "over the hill",
    "under the bed",
    "at the bus stop",
    "during the rain",
    "behind the barn",
    "by the window",
    "in the museum",
    "at noon",
    "on the beach",
    "for my brother",
    "with great pleasure",
    "without a word",
    "above the office",
    "in a hurry",
    "every evening",
];

/// `count` distinct sentences "subject verb object place." from a seeded grammar (24 x 24 x 32
/// x 24 = 442,368 possible), rich in bilabials, labiodentals and rounded vowels.
pub fn generate_sentences(count: usize, seed: u64) -> Vec<String> {
    let total = SUBJECTS.len() * VERBS.len() * OBJECTS.len() * PLACES.len();
    let count = count.min(total);
    let mut rng = SeededRng::new(seed);
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let k = (rng.next_u64() % total as u64) as usize;
        if !seen.insert(k) {
            continue;
        }
        let (s, rest) = (k % SUBJECTS.len(), k / SUBJECTS.len());
        let (v, rest) = (rest % VERBS.len(), rest / VERBS.len());
        let (o, p) = (rest % OBJECTS.len(), rest / OBJECTS.len());
        out.push(format!(
            "{} {} {} {}.",
            SUBJECTS[s], VERBS[v], OBJECTS[o], PLACES[p]
        ));
    }
    out
}
