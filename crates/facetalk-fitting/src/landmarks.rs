//! Detected 3-D landmarks of a captured sequence, the targets of fitting's landmark term.
//!
//! The paper's dataset back-projects 3-D landmarks with its points and fits FLAME to them
//! (Sec. D, Eq. 21: an L1 residual) before the NPHM fit of Eq. 16. We have no FLAME stage, so
//! the same residual enters the NPHM fit directly, measured in canonical space: a detected
//! landmark mapped back by the frame's expression must land on the identity's canonical
//! landmark. It constrains what the one-sided SDF term of Eq. 17 barely sees: a closed lid
//! covers few scan points, and sealed lips differ from nearly sealed ones at a thin seam.
//!
//! File (`landmarks.safetensors` beside the frames, as `facetalk synth` writes it):
//! `landmarks` [N, L, 3] f32, row = frame number, NaN where the detector missed a point;
//! metadata `names`: the L landmark names, comma-separated, in the model's vocabulary.

use std::path::{Path, PathBuf};

use crate::{FitError, Frame, Similarity};

/// The file a sequence folder may hold.
pub const FILE: &str = "landmarks.safetensors";

/// A sequence's landmarks: per frame number, one point per name (NaN: missed).
#[derive(Debug, Clone, PartialEq)]
pub struct Landmarks {
    pub path: PathBuf,
    pub names: Vec<String>,
    pub frames: Vec<Vec<[f32; 3]>>,
}

/// Landmark targets aligned with the frames being fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkTargets {
    /// Per column: the index of the model's landmark (into `HeadModel::landmark_names`).
    pub model_index: Vec<usize>,
    /// Per fitted frame, per column: the detected point (NaN: missed).
    pub points: Vec<Vec<[f32; 3]>>,
}

impl Landmarks {
    /// Reads `path`, moved by `transform` like the frames' points.
    pub fn read(path: &Path, transform: Option<&Similarity>) -> Result<Self, FitError> {
        let bad = |message: String| FitError::Landmarks {
            path: path.into(),
            message,
        };
        let file = facetalk_tensor::TensorFile::open(path)?;
        let names: Vec<String> = file
            .metadata
            .get("names")
            .ok_or_else(|| bad("no `names` metadata (comma-separated landmark names)".into()))?
            .split(',')
            .map(|n| n.trim().to_string())
            .collect();
        if names.iter().any(String::is_empty) {
            return Err(bad("an empty name in `names`".into()));
        }
        let tensor = file
            .tensors
            .get("landmarks")
            .ok_or_else(|| bad("no tensor `landmarks`".into()))?;
        let l = names.len();
        if tensor.shape.len() != 3 || tensor.shape[1] != l || tensor.shape[2] != 3 {
            return Err(bad(format!(
                "`landmarks` must be [frames, {l}, 3] for {l} names, found {:?}",
                tensor.shape
            )));
        }
        let frames = tensor
            .data
            .chunks_exact(3 * l)
            .map(|row| {
                row.chunks_exact(3)
                    .map(|p| {
                        let p = [p[0], p[1], p[2]];
                        match transform {
                            Some(t) if p.iter().all(|v| v.is_finite()) => t.apply(p),
                            _ => p,
                        }
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            path: path.into(),
            names,
            frames,
        })
    }

    /// Reads `dir/landmarks.safetensors` when it exists.
    pub fn find(dir: &Path, transform: Option<&Similarity>) -> Result<Option<Self>, FitError> {
        let path = dir.join(FILE);
        path.exists()
            .then(|| Self::read(&path, transform))
            .transpose()
    }

    /// The targets for `frames` (matched by frame number) and a model naming `model_names`.
    /// Every landmark of the file must be one the model names.
    pub fn targets(
        &self,
        frames: &[Frame],
        model_names: &[&str],
    ) -> Result<LandmarkTargets, FitError> {
        let bad = |message: String| FitError::Landmarks {
            path: self.path.clone(),
            message,
        };
        if model_names.is_empty() {
            return Err(bad(
                "the head model names no landmarks; remove the file or set lambda_landmarks = 0"
                    .into(),
            ));
        }
        let model_index = self
            .names
            .iter()
            .map(|n| {
                model_names.iter().position(|m| m == n).ok_or_else(|| {
                    bad(format!(
                        "landmark {n:?} is not one the model names ({})",
                        model_names.join(", ")
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let points = frames
            .iter()
            .map(|f| {
                self.frames.get(f.number as usize).cloned().ok_or_else(|| {
                    bad(format!(
                        "no row for frame {} ({} rows)",
                        f.number,
                        self.frames.len()
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(LandmarkTargets {
            model_index,
            points,
        })
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use facetalk_tensor::{HostTensor, write_safetensors};

    use super::*;

    const NAMES: [&str; 3] = ["upper_lip", "lower_lip", "upper_lid_left"];

    fn write(dir: &Path, names: Option<&str>, shape: Vec<usize>) -> PathBuf {
        let path = dir.join(FILE);
        let n = shape.iter().product();
        let data = (0..n).map(|i| i as f32).collect();
        let meta = names
            .map(|n| BTreeMap::from([("names".to_string(), n.to_string())]))
            .unwrap_or_default();
        write_safetensors(&path, &[("landmarks", &HostTensor::new(shape, data))], meta).unwrap();
        path
    }

    fn frame(number: u64) -> Frame {
        Frame {
            number,
            path: PathBuf::new(),
            points: Vec::new(),
        }
    }

    #[test]
    fn targets_follow_names_and_frame_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), Some("lower_lip, upper_lip"), vec![3, 2, 3]);
        let moved = Similarity {
            scale: 2.0,
            translation: [1.0, 0.0, 0.0],
            ..Similarity::default()
        };
        let l = Landmarks::read(&path, Some(&moved)).unwrap();
        assert_eq!(l.names, ["lower_lip", "upper_lip"]);
        // Frame 2's second landmark is values 15, 16, 17, scaled by 2 and shifted in x.
        assert_eq!(l.frames[2][1], [31.0, 32.0, 34.0]);
        let t = l.targets(&[frame(2), frame(0)], &NAMES).unwrap();
        assert_eq!(t.model_index, [1, 0]);
        assert_eq!(t.points[0], l.frames[2]);
        assert_eq!(t.points[1], l.frames[0]);
        assert!(
            Landmarks::find(&dir.path().join("none"), None)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn bad_files_name_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let err = |names: Option<&str>, shape: Vec<usize>| {
            let path = write(dir.path(), names, shape);
            Landmarks::read(&path, None).unwrap_err().to_string()
        };
        assert!(err(None, vec![2, 2, 3]).contains("no `names` metadata"));
        assert!(err(Some("upper_lip,"), vec![2, 2, 3]).contains("empty name"));
        let e = err(Some("upper_lip,lower_lip"), vec![2, 3, 3]);
        assert!(
            e.contains("[frames, 2, 3]") && e.contains("[2, 3, 3]"),
            "{e}"
        );

        let path = write(dir.path(), Some("upper_lip,nose_tip"), vec![2, 2, 3]);
        let l = Landmarks::read(&path, None).unwrap();
        let e = l.targets(&[frame(0)], &NAMES).unwrap_err().to_string();
        assert!(e.contains("\"nose_tip\"") && e.contains(FILE), "{e}");
        let e = l.targets(&[frame(0)], &[]).unwrap_err().to_string();
        assert!(e.contains("names no landmarks"), "{e}");
        let path = write(dir.path(), Some("upper_lip,lower_lip"), vec![2, 2, 3]);
        let l = Landmarks::read(&path, None).unwrap();
        let e = l.targets(&[frame(5)], &NAMES).unwrap_err().to_string();
        assert!(e.contains("no row for frame 5 (2 rows)"), "{e}");
    }
}
