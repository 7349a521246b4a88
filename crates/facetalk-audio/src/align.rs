//! Forced alignment: a known phoneme sequence placed in time by a Viterbi pass over an
//! encoder's frame log-posteriors. Each phoneme takes at least its minimum number of frames
//! (one chain of states per phoneme, the last with a self-loop); pauses may be skipped, since
//! a speaker pauses where the text has a comma only if they do. Transitions carry no cost: the
//! path is the one whose frames are most likely under the classifier, within the durations.

use crate::error::{AudioError, Result};

/// One phoneme of the sequence to place.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// The classifier's class, or `None` for a phoneme its vocabulary lacks (scored as the
    /// uniform distribution: such a phoneme takes what no neighbour claims).
    pub class: Option<usize>,
    /// The fewest frames it may take (at least 1).
    pub min_frames: usize,
    /// Whether it may take no frames at all (pauses).
    pub optional: bool,
}

/// Where a placed segment lies: its first frame and its frame count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Placed {
    pub start: usize,
    pub frames: usize,
}

/// The most likely placement of `segments`, in order, over `log_posteriors` ([frames x
/// classes], row-major): per segment its frames, or `None` for a skipped optional one.
pub fn viterbi(
    log_posteriors: &[f32],
    classes: usize,
    segments: &[Segment],
) -> Result<Vec<Option<Placed>>> {
    if classes == 0 || !log_posteriors.len().is_multiple_of(classes) {
        return Err(AudioError::Invalid(format!(
            "{} log-posteriors are not whole frames of {classes} classes",
            log_posteriors.len()
        )));
    }
    if let Some(s) = segments
        .iter()
        .find(|s| s.class.is_some_and(|c| c >= classes))
    {
        return Err(AudioError::Invalid(format!(
            "segment class {:?} is outside the {classes} classes",
            s.class
        )));
    }
    let frames = log_posteriors.len() / classes;
    let required: usize = segments
        .iter()
        .filter(|s| !s.optional)
        .map(|s| s.min_frames.max(1))
        .sum();
    if segments.iter().all(|s| s.optional) || required > frames {
        return Err(AudioError::Invalid(format!(
            "{} phonemes need at least {required} frames, the audio has {frames}",
            segments.len()
        )));
    }
    let states = States::new(segments);
    let n = states.segment_of.len();
    let uniform = -(classes as f32).ln();
    let emission = |t: usize, state: usize| match segments[states.segment_of[state]].class {
        Some(c) => log_posteriors[t * classes + c],
        None => uniform,
    };
    // score[state] after frame t; back[t][state] the state at frame t - 1.
    let mut score = vec![f32::NEG_INFINITY; n];
    for (state, s) in score.iter_mut().enumerate() {
        if states.may_start(state) {
            *s = emission(0, state);
        }
    }
    let mut back = vec![u32::MAX; frames * n];
    let mut next = vec![f32::NEG_INFINITY; n];
    for t in 1..frames {
        for state in 0..n {
            let (best, from) = states.predecessors(state).map(|p| (score[p], p)).fold(
                (f32::NEG_INFINITY, u32::MAX as usize),
                |a, b| {
                    if b.0 > a.0 { b } else { a }
                },
            );
            next[state] = best + emission(t, state);
            back[t * n + state] = from as u32;
        }
        std::mem::swap(&mut score, &mut next);
    }
    let end = (0..n)
        .filter(|&state| states.may_end(state))
        .max_by(|&a, &b| score[a].total_cmp(&score[b]))
        .filter(|&state| score[state].is_finite())
        .ok_or_else(|| AudioError::Invalid("no placement of the phonemes fits".into()))?;
    let mut placed: Vec<Option<Placed>> = vec![None; segments.len()];
    let mut state = end;
    for t in (0..frames).rev() {
        let segment = states.segment_of[state];
        let p = placed[segment].get_or_insert(Placed {
            start: t,
            frames: 0,
        });
        p.start = t;
        p.frames += 1;
        if t > 0 {
            state = back[t * n + state] as usize;
        }
    }
    Ok(placed)
}

/// The state chain: segment `s` owns states `first[s] .. first[s] + min_frames`.
struct States<'a> {
    segments: &'a [Segment],
    first: Vec<usize>,
    segment_of: Vec<usize>,
    /// Per state, the states a path may be in one frame before.
    preds: Vec<Vec<usize>>,
}

impl<'a> States<'a> {
    fn new(segments: &'a [Segment]) -> Self {
        let mut first = Vec::with_capacity(segments.len());
        let mut segment_of = Vec::new();
        for (s, seg) in segments.iter().enumerate() {
            first.push(segment_of.len());
            segment_of.extend(std::iter::repeat_n(s, seg.min_frames.max(1)));
        }
        let mut states = Self {
            segments,
            first,
            segment_of,
            preds: Vec::new(),
        };
        states.preds = (0..states.segment_of.len())
            .map(|state| states.predecessors_of(state))
            .collect();
        states
    }

    fn last(&self, segment: usize) -> usize {
        self.first[segment] + self.segments[segment].min_frames.max(1) - 1
    }

    /// A path may begin at the first state of a segment that only optional ones precede.
    fn may_start(&self, state: usize) -> bool {
        let s = self.segment_of[state];
        state == self.first[s] && self.segments[..s].iter().all(|x| x.optional)
    }

    /// A path may end at the last state of a segment that only optional ones follow.
    fn may_end(&self, state: usize) -> bool {
        let s = self.segment_of[state];
        state == self.last(s) && self.segments[s + 1..].iter().all(|x| x.optional)
    }

    fn predecessors(&self, state: usize) -> impl Iterator<Item = usize> + '_ {
        self.preds[state].iter().copied()
    }

    fn predecessors_of(&self, state: usize) -> Vec<usize> {
        let s = self.segment_of[state];
        let mut preds = Vec::new();
        if state == self.last(s) {
            preds.push(state);
        }
        if state != self.first[s] {
            preds.push(state - 1);
            return preds;
        }
        // Entering segment s: from the end of s - 1, or of an earlier one when every segment
        // between is optional (skipped).
        for p in (0..s).rev() {
            preds.push(self.last(p));
            if !self.segments[p].optional {
                break;
            }
        }
        preds
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(class: usize, min_frames: usize, optional: bool) -> Segment {
        Segment {
            class: Some(class),
            min_frames,
            optional,
        }
    }

    /// Log-posteriors of frames that each say one class with probability 0.9 (of 3).
    fn frames_saying(classes: &[usize]) -> Vec<f32> {
        classes
            .iter()
            .flat_map(|&c| (0..3).map(move |k| if k == c { 0.9f32.ln() } else { 0.05f32.ln() }))
            .collect()
    }

    #[test]
    fn segments_take_the_frames_that_say_them() {
        let lp = frames_saying(&[0, 0, 1, 1, 1, 2]);
        let placed = viterbi(
            &lp,
            3,
            &[seg(0, 1, false), seg(1, 1, false), seg(2, 1, false)],
        )
        .unwrap();
        let spans: Vec<(usize, usize)> = placed
            .iter()
            .map(|p| p.map(|p| (p.start, p.frames)).unwrap())
            .collect();
        assert_eq!(spans, vec![(0, 2), (2, 3), (5, 1)]);
    }

    #[test]
    fn minimum_durations_hold_against_the_evidence() {
        // Class 1 is heard for one frame only, but must last three.
        let lp = frames_saying(&[0, 0, 0, 1, 2, 2]);
        let placed = viterbi(
            &lp,
            3,
            &[seg(0, 1, false), seg(1, 3, false), seg(2, 1, false)],
        )
        .unwrap();
        assert_eq!(placed[1].unwrap().frames, 3);
        let total: usize = placed.iter().map(|p| p.unwrap().frames).sum();
        assert_eq!(total, 6);
    }

    #[test]
    fn an_unheard_pause_is_skipped_and_a_heard_one_kept() {
        let segments = [seg(0, 1, false), seg(2, 2, true), seg(1, 1, false)];
        let without = viterbi(&frames_saying(&[0, 0, 1, 1]), 3, &segments).unwrap();
        assert_eq!(without[1], None);
        assert_eq!(without[2].unwrap().start, 2);
        let with = viterbi(&frames_saying(&[0, 2, 2, 2, 1]), 3, &segments).unwrap();
        assert_eq!(
            with[1],
            Some(Placed {
                start: 1,
                frames: 3
            })
        );
        // Leading and trailing pauses may be skipped too.
        let edges = [seg(2, 1, true), seg(0, 1, false), seg(2, 1, true)];
        let placed = viterbi(&frames_saying(&[0, 0]), 3, &edges).unwrap();
        assert_eq!(placed[0], None);
        assert_eq!(placed[2], None);
    }

    #[test]
    fn impossible_requests_are_errors() {
        let lp = frames_saying(&[0, 1]);
        let err = viterbi(&lp, 3, &[seg(0, 2, false), seg(1, 1, false)]).unwrap_err();
        assert!(err.to_string().contains("at least 3 frames"), "{err}");
        assert!(viterbi(&lp, 3, &[seg(5, 1, false)]).is_err());
        assert!(viterbi(&lp[..5], 3, &[seg(0, 1, false)]).is_err());
    }
}
