//! The synthetic world's parts: espeak-ng timings, the articulation rule, the corpus.

use facetalk_nphm::parametric::{BLINK_LEFT, BROW_RAISE, JAW_OPEN, LIP_PRESS, LIP_ROUND, LIP_TUCK};
use facetalk_synth::articulation::{Class, articulate, classify, frame_count, known_class};
use facetalk_synth::espeak::{Voice, speak};
use facetalk_synth::lexicon::{WORDS_PER_SENTENCE, free_sentences, words};
use facetalk_synth::{CorpusSpec, SynthError, corpus::generate_sentences};

fn voice(name: &str) -> Voice {
    Voice {
        name: name.into(),
        rate: 165,
        pitch: 50,
    }
}

#[test]
fn espeak_gives_timed_phonemes() {
    let u = speak("Bob made a map.", &voice("en-us")).unwrap();
    assert_eq!(u.sample_rate, 22050);
    assert!((0.8..3.0).contains(&u.seconds()), "{} s", u.seconds());
    let names: Vec<&str> = u.phonemes.iter().map(|(_, p)| p.as_str()).collect();
    for p in ["b", "m", "p"] {
        assert!(names.contains(&p), "{p} missing from {names:?}");
    }
    assert!(
        u.phonemes.windows(2).all(|w| w[0].0 <= w[1].0),
        "times increase"
    );
    let last = u.phonemes.last().unwrap().0 as f64 / 1000.0;
    assert!(last <= u.seconds() + 0.05, "phonemes end within the audio");
}

#[test]
fn bad_voices_and_sentences_are_named() {
    match speak("hello", &voice("en-xx-nonexistent")) {
        Err(SynthError::UnknownVoice(v)) => assert_eq!(v, "en-xx-nonexistent"),
        other => panic!("{other:?}"),
    }
    match speak("?!", &voice("en-us")) {
        Err(SynthError::Unspeakable(s)) => assert_eq!(s, "?!"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_same_sentence_and_voice_give_the_same_samples_whatever_came_before() {
    let text = "Maybe Bob will paint a map of the harbour.";
    let first = speak(text, &voice("en-us+f2")).unwrap();
    // libespeak-ng's state would carry over from these into the repeat.
    speak(
        "The quick brown fox jumps over the lazy dog.",
        &voice("en-gb-scotland+m3"),
    )
    .unwrap();
    speak(text, &voice("en-us+f2")).unwrap();
    let again = speak(text, &voice("en-us+f2")).unwrap();
    assert_eq!(first.phonemes, again.phonemes);
    assert_eq!(first.samples.len(), again.samples.len());
    assert!(first.samples == again.samples, "samples differ");
}

#[test]
fn every_mnemonic_the_english_accents_speak_has_a_class() {
    // The seven accents of espeak-ng's gmw/en family, grammar and free text.
    let accents = [
        "en-us",
        "en",
        "en-gb-scotland",
        "en-gb-x-rp",
        "en-gb-x-gbclan",
        "en-gb-x-gbcwmd",
        "en-029",
        "en-us-nyc",
    ];
    let mut texts = generate_sentences(12, 5);
    texts.extend(free_sentences(24, 5));
    let mut unknown = std::collections::BTreeSet::new();
    for accent in accents {
        for text in &texts {
            for (_, p) in speak(text, &voice(accent)).unwrap().phonemes {
                if known_class(&p).is_none() {
                    unknown.insert(format!("{p} ({accent})"));
                }
            }
        }
    }
    assert!(unknown.is_empty(), "no class for {unknown:?}");
    // Variants follow their base phoneme.
    for (variant, base) in [("aI2", "aI"), ("i@3", "i@"), ("t#", "t")] {
        assert_eq!(classify(variant), classify(base), "{variant}");
    }
}

/// (start ms, phoneme) with a pause on both sides.
fn timeline(phonemes: &[(&str, u32)]) -> (Vec<(u32, String)>, f64) {
    let mut t = 300;
    let mut out = vec![(0, "_:".to_string())];
    for &(p, dur) in phonemes {
        out.push((t, p.to_string()));
        t += dur;
    }
    out.push((t, "_:".to_string()));
    (out, (t + 300) as f64 / 1000.0)
}

#[test]
fn bilabials_close_vowels_open_rounded_vowels_round() {
    // "a ba ma fa oo" with 150 ms vowels and 80 ms consonants.
    let (ph, secs) = timeline(&[
        ("a", 150),
        ("b", 80),
        ("a", 150),
        ("m", 80),
        ("a", 150),
        ("f", 80),
        ("a", 150),
        ("u:", 200),
    ]);
    let frames = articulate(&ph, secs, 24.0, 1);
    assert_eq!(frames.len(), frame_count(secs, 24.0));
    let at = |ms: f64| &frames[(ms * 24.0 / 1000.0).round() as usize];
    for centre in [300.0 + 150.0 + 40.0, 300.0 + 380.0 + 40.0] {
        let e = at(centre);
        assert!(
            e[LIP_PRESS] > 0.9 && e[JAW_OPEN] < 0.1,
            "bilabial at {centre}: {e:?}"
        );
    }
    let f = at(300.0 + 610.0 + 40.0);
    assert!(f[LIP_TUCK] > 0.6, "f tucks the lower lip: {f:?}");
    let a = at(300.0 + 75.0);
    assert!(
        a[JAW_OPEN] > 0.6 && a[LIP_PRESS] < 0.15,
        "open vowel: {a:?}"
    );
    let u = at(300.0 + 840.0 + 100.0);
    assert!(u[LIP_ROUND] > 0.6, "rounded vowel: {u:?}");
    let pause = &frames[0];
    assert!(
        pause[JAW_OPEN] < 0.05 && pause[LIP_PRESS] < 0.05,
        "silence relaxes: {pause:?}"
    );
    assert!(frames.iter().all(|e| e[BROW_RAISE].abs() <= 1.0));
}

#[test]
fn blinks_come_about_seventeen_a_minute_and_last_100_to_200_ms() {
    let (ph, _) = timeline(&[]);
    let (mut blinks, mut closed_frames) = (0usize, 0usize);
    let seeds = 20;
    for seed in 0..seeds {
        let frames = articulate(&ph, 60.0, 100.0, seed);
        let closed: Vec<bool> = frames.iter().map(|e| e[BLINK_LEFT] > 0.5).collect();
        blinks += closed.windows(2).filter(|w| !w[0] && w[1]).count();
        closed_frames += closed.iter().filter(|&&c| c).count();
    }
    let per_minute = blinks as f64 / seeds as f64;
    assert!(
        (13.0..21.0).contains(&per_minute),
        "{per_minute} blinks a minute"
    );
    // Closed beyond half for half of each blink: 50-100 ms at 100 fps.
    let half_closed_ms = closed_frames as f64 * 10.0 / blinks as f64;
    assert!(
        (45.0..110.0).contains(&half_closed_ms),
        "{half_closed_ms} ms"
    );
}

#[test]
fn the_corpus_has_500_distinct_sentences_and_20_voices() {
    let spec = CorpusSpec::default();
    let texts = spec.texts();
    assert!(texts.len() >= 500);
    let distinct: std::collections::HashSet<&String> = texts.iter().collect();
    assert_eq!(distinct.len(), texts.len());
    assert!(spec.voices.len() >= 20);
    assert_eq!(
        generate_sentences(50, 3),
        generate_sentences(50, 3),
        "seeded"
    );
    let bilabial = texts
        .iter()
        .filter(|t| t.contains('b') || t.contains('m'))
        .count();
    assert!(bilabial * 10 > texts.len() * 9, "rich in bilabials");
    assert_eq!(classify("p"), Class::Bilabial);
    assert_eq!(classify("'aI"), Class::OpenVowel);
    let shipped: CorpusSpec = facetalk_tensor::load_toml(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/corpus.toml"
    ))
    .unwrap();
    assert_eq!(shipped, spec, "configs/corpus.toml holds the defaults");
}

/// Distinct phoneme pairs (diphones, pauses dropped) of `texts` spoken by one voice.
fn diphones(texts: &[String]) -> std::collections::HashSet<(String, String)> {
    let mut out = std::collections::HashSet::new();
    for text in texts {
        let phonemes: Vec<String> = speak(text, &voice("en-us"))
            .unwrap()
            .phonemes
            .into_iter()
            .map(|(_, p)| p)
            .filter(|p| !p.starts_with('_'))
            .collect();
        for pair in phonemes.windows(2) {
            out.insert((pair[0].clone(), pair[1].clone()));
        }
    }
    out
}

#[test]
fn free_text_is_seeded_distinct_drawn_from_the_lexicon_and_richer_than_the_grammar() {
    let (function, content) = words();
    assert!(
        function.len() >= 90 && content.len() >= 700,
        "{} + {} words",
        function.len(),
        content.len()
    );
    let texts = free_sentences(200, 5);
    assert_eq!(texts, free_sentences(200, 5), "seeded");
    assert_ne!(texts, free_sentences(200, 6));
    let distinct: std::collections::HashSet<&String> = texts.iter().collect();
    assert_eq!(distinct.len(), texts.len());
    let mut function_words = 0;
    let mut total = 0;
    for text in &texts {
        let body = text.strip_suffix('.').expect("ends in a full stop");
        assert!(body.starts_with(|c: char| c.is_uppercase()), "{text}");
        let sentence: Vec<String> = body.split(' ').map(|w| w.to_lowercase()).collect();
        assert!(WORDS_PER_SENTENCE.contains(&sentence.len()), "{text}");
        for word in &sentence {
            let is_function = function.iter().any(|f| f.to_lowercase() == *word);
            assert!(
                is_function || content.contains(&word.as_str()),
                "{word} in {text}"
            );
            function_words += is_function as usize;
            total += 1;
        }
    }
    let share = function_words as f64 / total as f64;
    assert!((0.28..0.39).contains(&share), "function words {share}");
    // The point of free text: for the same number of sentences it holds phoneme pairs the
    // grammar never speaks.
    let free = diphones(&free_sentences(60, 1));
    let grammar = diphones(&generate_sentences(60, 1));
    let new = free.difference(&grammar).count();
    eprintln!(
        "diphones: free text {}, grammar {}, new {new}",
        free.len(),
        grammar.len()
    );
    assert!(
        free.len() as f64 > 1.3 * grammar.len() as f64 && new * 2 > free.len(),
        "{} free vs {} grammar diphones, {new} not in the grammar",
        free.len(),
        grammar.len()
    );
    let spec = CorpusSpec {
        generated: 3,
        free_text: 4,
        ..CorpusSpec::default()
    };
    let all = spec.texts();
    assert_eq!(all.len(), 7);
    assert_eq!(
        all[3..],
        free_sentences(4, spec.seed)[..],
        "free text after the grammar"
    );
}

#[test]
fn a_corpus_spec_with_no_voices_is_rejected_with_its_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(&path, "voices = []\n").unwrap();
    let e = CorpusSpec::load(&path).unwrap_err().to_string();
    assert!(e.contains("c.toml") && e.contains("voices"), "{e}");
}
