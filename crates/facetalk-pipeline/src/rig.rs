//! Rig output: a head's named expression parameters as ARKit blendshape weights, written in
//! the CSV layout of Epic's Live Link Face app (what MetaHuman and DCC importers read).
//!
//! The mapping is a table ([`ArkitMapping`], `configs/arkit.toml`): each ARKit weight is the sum
//! of `scale * parameter` terms, clamped to [0, 1] and, where a term says so, to at most another
//! weight (ARKit's `mouthClose` closes the lips against an open jaw, so it never exceeds
//! `jawOpen`). Weights no term names stay 0, as do head and eye rotations: our heads do not
//! turn.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::codes::ExpressionSequence;
use crate::error::{PipelineError, Result};

/// The 52 ARKit blendshapes, in the order Live Link Face writes them.
pub const ARKIT_BLENDSHAPES: [&str; 52] = [
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawRight",
    "jawLeft",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthRight",
    "mouthLeft",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
];

/// The rotations after the blendshapes in a Live Link Face CSV (radians).
pub const LIVE_LINK_ROTATIONS: [&str; 9] = [
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
];

/// One term of an ARKit weight: `scale * parameter`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArkitTerm {
    /// ARKit blendshape name (camelCase, as Apple names it).
    pub arkit: String,
    /// The head model's expression parameter.
    pub parameter: String,
    #[serde(default = "one")]
    pub scale: f32,
    /// The weight is at most this other ARKit weight (after its own terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_most: Option<String>,
}

fn one() -> f32 {
    1.0
}

/// Named expression parameters to ARKit weights (`configs/arkit.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArkitMapping {
    pub term: Vec<ArkitTerm>,
}

impl Default for ArkitMapping {
    /// The parametric head's eight parameters (`jaw_open` ... `brow_raise`).
    fn default() -> Self {
        let t = |arkit: &str, parameter: &str, scale: f32| ArkitTerm {
            arkit: arkit.into(),
            parameter: parameter.into(),
            scale,
            at_most: None,
        };
        let mut close = t("mouthClose", "lip_press", 1.0);
        close.at_most = Some("jawOpen".into());
        Self {
            term: vec![
                t("jawOpen", "jaw_open", 1.0),
                close,
                t("mouthPressLeft", "lip_press", 1.0),
                t("mouthPressRight", "lip_press", 1.0),
                t("mouthPucker", "lip_round", 1.0),
                t("mouthFunnel", "lip_round", 0.5),
                t("mouthStretchLeft", "lip_spread", 1.0),
                t("mouthStretchRight", "lip_spread", 1.0),
                t("mouthSmileLeft", "lip_spread", 0.3),
                t("mouthSmileRight", "lip_spread", 0.3),
                t("mouthRollLower", "lip_tuck", 1.0),
                t("mouthRollUpper", "lip_tuck", 0.5),
                t("eyeBlinkLeft", "blink_left", 1.0),
                t("eyeBlinkRight", "blink_right", 1.0),
                t("browInnerUp", "brow_raise", 1.0),
                t("browOuterUpLeft", "brow_raise", 1.0),
                t("browOuterUpRight", "brow_raise", 1.0),
                t("browDownLeft", "brow_raise", -1.0),
                t("browDownRight", "brow_raise", -1.0),
            ],
        }
    }
}

/// A mapping checked against a head's parameter names, ready to apply.
#[derive(Debug, Clone)]
pub struct ArkitRig {
    /// (ARKit index, parameter index, scale)
    terms: Vec<(usize, usize, f32)>,
    /// (ARKit index, the index it is at most)
    limits: Vec<(usize, usize)>,
}

fn arkit_index(name: &str) -> Result<usize> {
    ARKIT_BLENDSHAPES
        .iter()
        .position(|&n| n == name)
        .ok_or_else(|| {
            PipelineError::Invalid(format!(
                "{name:?} is not one of the 52 ARKit blendshapes (eyeBlinkLeft ... tongueOut)"
            ))
        })
}

impl ArkitRig {
    /// `parameters`: the head model's expression names, in code order; `None` for a head
    /// without named parameters, which is refused.
    pub fn new(mapping: &ArkitMapping, parameters: Option<&[&str]>) -> Result<Self> {
        let Some(parameters) = parameters else {
            return Err(PipelineError::Invalid(
                "ARKit output needs a head model with named expression parameters (the \
                 parametric head); this head's expression codes are latent"
                    .into(),
            ));
        };
        let mut terms = Vec::new();
        let mut limits = Vec::new();
        for term in &mapping.term {
            let arkit = arkit_index(&term.arkit)?;
            let parameter = parameters
                .iter()
                .position(|&p| p == term.parameter)
                .ok_or_else(|| {
                    PipelineError::Invalid(format!(
                        "ARKit term {}: the head model has no parameter {:?} (it has {})",
                        term.arkit,
                        term.parameter,
                        parameters.join(", ")
                    ))
                })?;
            if !term.scale.is_finite() {
                return Err(PipelineError::Invalid(format!(
                    "ARKit term {} <- {}: scale {} is not finite",
                    term.arkit, term.parameter, term.scale
                )));
            }
            terms.push((arkit, parameter, term.scale));
            if let Some(limit) = &term.at_most {
                limits.push((arkit, arkit_index(limit)?));
            }
        }
        Ok(Self { terms, limits })
    }

    /// The 52 weights of one frame's expression parameters.
    pub fn weights(&self, code: &[f32]) -> [f32; 52] {
        let mut w = [0.0f32; 52];
        for &(a, p, scale) in &self.terms {
            w[a] += scale * code.get(p).copied().unwrap_or(0.0);
        }
        for v in &mut w {
            *v = v.clamp(0.0, 1.0);
        }
        for &(a, limit) in &self.limits {
            w[a] = w[a].min(w[limit]);
        }
        w
    }
}

/// Live Link Face CSV: `Timecode,BlendShapeCount,` the 52 blendshapes in PascalCase, then the
/// nine rotations; one row per frame.
pub struct LiveLinkCsv {
    fps: f64,
}

impl LiveLinkCsv {
    pub fn new(fps: f64) -> Result<Self> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(PipelineError::Invalid(format!(
                "a CSV needs a positive frame rate, found {fps}"
            )));
        }
        Ok(Self { fps })
    }

    pub fn header() -> String {
        let mut line = String::from("Timecode,BlendShapeCount");
        for name in ARKIT_BLENDSHAPES {
            let mut chars = name.chars();
            let first = chars.next().map(|c| c.to_ascii_uppercase());
            line.push(',');
            line.extend(first);
            line.extend(chars);
        }
        for name in LIVE_LINK_ROTATIONS {
            line.push(',');
            line.push_str(name);
        }
        line.push('\n');
        line
    }

    /// `HH:MM:SS:FF.mmm` of frame `f`: FF the frame within its second at the clip's rate, then
    /// the subframe (0 for our frames, which lie on the grid).
    pub fn timecode(&self, f: usize) -> String {
        let rate = self.fps.round().max(1.0) as usize;
        // Frame `f` counted in timecode frames (exact where the rate is whole).
        let frames = f as f64 * rate as f64 / self.fps;
        let whole = (frames + 1e-9).floor();
        let sub = ((frames - whole).max(0.0) * 1000.0).round() as usize % 1000;
        let whole = whole as usize;
        let (ff, seconds) = (whole % rate, whole / rate);
        let (h, m, s) = (seconds / 3600, seconds / 60 % 60, seconds % 60);
        format!("{h:02}:{m:02}:{s:02}:{ff:02}.{sub:03}")
    }

    /// The row of frame `f` with `weights`.
    pub fn row(&self, f: usize, weights: &[f32; 52]) -> String {
        let mut line = self.timecode(f);
        let _ = write!(
            line,
            ",{}",
            ARKIT_BLENDSHAPES.len() + LIVE_LINK_ROTATIONS.len()
        );
        for w in weights {
            let _ = write!(line, ",{w:.6}");
        }
        for _ in LIVE_LINK_ROTATIONS {
            line.push_str(",0.000000");
        }
        line.push('\n');
        line
    }
}

/// The CSV's name in an animation's folder.
pub const LIVE_LINK_FILE: &str = "arkit.csv";

/// Writes `sequence` as a Live Link Face CSV at its frame rate, atomically.
pub fn write_live_link_csv(
    path: &std::path::Path,
    sequence: &ExpressionSequence,
    rig: &ArkitRig,
) -> Result<()> {
    let csv = LiveLinkCsv::new(sequence.fps)?;
    let mut text = LiveLinkCsv::header();
    for f in 0..sequence.frames() {
        text.push_str(&csv.row(f, &rig.weights(sequence.frame(f))));
    }
    facetalk_tensor::atomic_write(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use facetalk_nphm::parametric::EXPRESSION_PARAMETERS;

    #[test]
    fn the_default_mapping_clamps_and_limits() {
        let rig = ArkitRig::new(&ArkitMapping::default(), Some(&EXPRESSION_PARAMETERS)).unwrap();
        let at = |w: &[f32; 52], name| w[arkit_index(name).unwrap()];
        // jaw 0.2 open, lips pressed hard, brows lowered.
        let w = rig.weights(&[0.2, 1.4, 0.0, 0.5, 0.0, 1.0, 0.0, -0.6]);
        assert_eq!(at(&w, "jawOpen"), 0.2);
        assert_eq!(at(&w, "mouthPressLeft"), 1.0, "clamped to 1");
        assert_eq!(at(&w, "mouthClose"), 0.2, "at most jawOpen");
        assert_eq!(at(&w, "mouthStretchRight"), 0.5);
        assert!((at(&w, "mouthSmileLeft") - 0.15).abs() < 1e-6);
        assert_eq!(at(&w, "eyeBlinkLeft"), 1.0);
        assert_eq!(at(&w, "eyeBlinkRight"), 0.0);
        assert_eq!(at(&w, "browInnerUp"), 0.0, "clamped to 0");
        assert!((at(&w, "browDownLeft") - 0.6).abs() < 1e-6);
        assert_eq!(at(&w, "tongueOut"), 0.0, "unmapped");
        assert!(w.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn mappings_naming_what_does_not_exist_are_refused() {
        let mut mapping = ArkitMapping::default();
        mapping.term[0].arkit = "jawOpened".into();
        let e = ArkitRig::new(&mapping, Some(&EXPRESSION_PARAMETERS)).unwrap_err();
        assert!(e.to_string().contains("jawOpened"), "{e}");
        let mut mapping = ArkitMapping::default();
        mapping.term[0].parameter = "smile".into();
        let e = ArkitRig::new(&mapping, Some(&EXPRESSION_PARAMETERS)).unwrap_err();
        assert!(e.to_string().contains("smile") && e.to_string().contains("jaw_open"));
        let e = ArkitRig::new(&ArkitMapping::default(), None).unwrap_err();
        assert!(e.to_string().contains("named expression parameters"), "{e}");
    }

    #[test]
    fn live_link_rows_follow_the_header() {
        let header = LiveLinkCsv::header();
        let columns: Vec<&str> = header.trim_end().split(',').collect();
        assert_eq!(columns.len(), 2 + 52 + 9);
        assert_eq!(
            &columns[..4],
            [
                "Timecode",
                "BlendShapeCount",
                "EyeBlinkLeft",
                "EyeLookDownLeft"
            ]
        );
        assert_eq!(columns[2 + 17], "JawOpen");
        assert_eq!(columns[2 + 51], "TongueOut");
        assert_eq!(columns[62], "RightEyeRoll");
        let csv = LiveLinkCsv::new(24.0).unwrap();
        assert_eq!(csv.timecode(0), "00:00:00:00.000");
        assert_eq!(csv.timecode(29), "00:00:01:05.000");
        assert_eq!(csv.timecode(24 * 3661 + 23), "01:01:01:23.000");
        // 29.97 fps: frames of a second at its rounded rate, with the subframe.
        assert_eq!(
            LiveLinkCsv::new(29.97).unwrap().timecode(30),
            "00:00:01:00.030"
        );
        let row = csv.row(5, &[0.5; 52]);
        let cells: Vec<&str> = row.trim_end().split(',').collect();
        assert_eq!(cells.len(), columns.len());
        assert_eq!(cells[1], "61");
        assert_eq!(cells[2], "0.500000");
    }
}
