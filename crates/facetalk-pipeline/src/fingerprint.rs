//! What determines a run's output, kept beside it (`fingerprint.json`), so that a rerun into the
//! same folder resumes only its own work: the content hashes of the inputs and every setting.
//! A folder holding another run's output is refused with what differs, unless `--overwrite`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{PipelineError, Result};
use crate::source::{Source, sha256, sha256_bytes};

pub const FILE: &str = "fingerprint.json";

/// Named parts: `sha256:...` for inputs, JSON for settings.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Fingerprint(BTreeMap<String, String>);

/// What [`Fingerprint::claim`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claim {
    /// The folder held nothing of a run (or was cleared by `--overwrite`).
    Fresh,
    /// The folder holds this run's earlier, possibly partial, output.
    Resume,
}

impl Fingerprint {
    /// An input file or model folder, by content.
    pub fn input(mut self, name: &str, path: &Path) -> Result<Self> {
        self.0
            .insert(name.into(), format!("sha256:{}", sha256(path)?));
        Ok(self)
    }

    /// Several input files as one part (a sequence's frames), by content and order.
    pub fn inputs(mut self, name: &str, paths: &[&Path]) -> Result<Self> {
        let mut hasher = Sha256::new();
        for p in paths {
            hasher.update(sha256(p)?.as_bytes());
        }
        self.0
            .insert(name.into(), format!("sha256:{:x}", hasher.finalize()));
        Ok(self)
    }

    /// An input given as bytes (a bundled model).
    pub fn bytes(mut self, name: &str, bytes: &[u8]) -> Self {
        self.0
            .insert(name.into(), format!("sha256:{}", sha256_bytes(bytes)));
        self
    }

    /// A model by where it came from: a file by content, a bundled model by its bytes.
    pub fn source(self, name: &str, source: &Source) -> Result<Self> {
        match source {
            Source::File(p) => self.input(name, p),
            Source::Bundled { bytes, .. } => Ok(self.bytes(name, bytes)),
        }
    }

    /// A setting, as its JSON.
    pub fn setting(mut self, name: &str, value: &impl Serialize) -> Result<Self> {
        let json = serde_json::to_string(value)
            .map_err(|e| PipelineError::Invalid(format!("setting {name}: {e}")))?;
        self.0.insert(name.into(), json);
        Ok(self)
    }

    /// [`Self::setting`], left out at its default: an option added later keeps the folders made
    /// before it resumable.
    pub fn setting_unless_default<T: Serialize + Default + PartialEq>(
        self,
        name: &str,
        value: &T,
    ) -> Result<Self> {
        if *value == T::default() {
            Ok(self)
        } else {
            self.setting(name, value)
        }
    }

    /// The SHA-256 (hex) of input part `name`, if it is one.
    pub fn sha256_of(&self, name: &str) -> Option<&str> {
        self.0.get(name)?.strip_prefix("sha256:")
    }

    /// The parts that differ from `other`, by name.
    fn differences(&self, other: &Self) -> Vec<String> {
        let mut names: Vec<&String> = self.0.keys().chain(other.0.keys()).collect();
        names.sort();
        names.dedup();
        names
            .into_iter()
            .filter(|n| self.0.get(*n) != other.0.get(*n))
            .cloned()
            .collect()
    }

    /// Claims the folder `dir` for this run before any work, keeping the fingerprint in
    /// `dir/fingerprint.json`: see [`Fingerprint::claim`].
    pub fn claim_dir<E: Into<Box<dyn std::error::Error + Send + Sync>>>(
        &self,
        dir: &Path,
        overwrite: bool,
        has_outputs: impl Fn(&Path) -> bool,
        clear: impl Fn(&Path) -> Result<(), E>,
    ) -> Result<Claim> {
        self.claim(
            dir,
            &dir.join(FILE),
            overwrite,
            || dir.exists() && has_outputs(dir),
            || clear(dir),
        )
    }

    /// Claims `output` (a file or folder) for this run before any work, the fingerprint kept in
    /// `record`. An output with this fingerprint resumes; one with another fingerprint, or
    /// outputs (`has_outputs`) with none, are refused naming what differs, unless `overwrite`,
    /// which first removes the earlier outputs with `clear`.
    pub fn claim<E: Into<Box<dyn std::error::Error + Send + Sync>>>(
        &self,
        output: &Path,
        record: &Path,
        overwrite: bool,
        has_outputs: impl Fn() -> bool,
        clear: impl Fn() -> Result<(), E>,
    ) -> Result<Claim> {
        let earlier: Option<Fingerprint> = if record.exists() {
            let text = std::fs::read_to_string(record).map_err(|e| PipelineError::io(record, e))?;
            Some(
                serde_json::from_str(&text).map_err(|e| PipelineError::Fingerprint {
                    path: record.into(),
                    message: e.to_string(),
                })?,
            )
        } else {
            None
        };
        let conflict = match &earlier {
            Some(e) if e == self => return Ok(Claim::Resume),
            // A run that stopped before writing anything leaves nothing to protect.
            Some(_) if !has_outputs() => None,
            Some(e) => Some(format!(
                "holds the output of another run (different {})",
                self.differences(e).join(", ")
            )),
            None if has_outputs() => Some(format!(
                "holds outputs without {}, of an unknown run",
                record.file_name().unwrap_or_default().to_string_lossy()
            )),
            None => None,
        };
        if let Some(why) = conflict {
            if !overwrite {
                return Err(PipelineError::Claimed {
                    output: output.into(),
                    why,
                });
            }
            tracing::warn!(output = %output.display(), "--overwrite: removing the earlier outputs");
            clear().map_err(|e| PipelineError::Clear {
                path: output.into(),
                source: e.into(),
            })?;
        }
        if let Some(parent) = record.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| PipelineError::io(parent, e))?;
        }
        let json = serde_json::to_vec_pretty(self).expect("string maps serialize");
        facetalk_tensor::atomic_write(record, |w| std::io::Write::write_all(w, &json))?;
        Ok(Claim::Fresh)
    }
}

/// Removes `path` if it is there (file or folder).
pub fn remove(path: &Path) -> Result<()> {
    let result = if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    };
    match result {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(PipelineError::io(path, e)),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outputs(dir: &Path) -> bool {
        dir.join("out.bin").exists()
    }

    fn clear(dir: &Path) -> Result<()> {
        remove(&dir.join("out.bin"))
    }

    #[test]
    fn a_folder_resumes_only_its_own_run() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let input = dir.path().join("a.wav");
        std::fs::write(&input, b"first").unwrap();
        let print = |seed: u64| {
            Fingerprint::default()
                .input("audio", &input)
                .unwrap()
                .setting("seed", &seed)
                .unwrap()
        };
        let first = print(1);
        assert_eq!(
            first.claim_dir(&out, false, outputs, clear).unwrap(),
            Claim::Fresh
        );
        std::fs::write(out.join("out.bin"), b"x").unwrap();
        assert_eq!(
            first.claim_dir(&out, false, outputs, clear).unwrap(),
            Claim::Resume
        );

        // Another seed, then other audio content under the same name: refused, naming it.
        let e = print(2)
            .claim_dir(&out, false, outputs, clear)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("(different seed)") && e.contains("--overwrite"),
            "{e}"
        );
        std::fs::write(&input, b"second").unwrap();
        let e = print(1)
            .claim_dir(&out, false, outputs, clear)
            .unwrap_err()
            .to_string();
        assert!(e.contains("(different audio)"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(
            out.join("out.bin").exists(),
            "nothing removed without --overwrite"
        );

        // A fingerprint without outputs (a run that failed early) is simply replaced.
        assert_eq!(
            print(3).claim_dir(&out, false, |_| false, clear).unwrap(),
            Claim::Fresh
        );

        // --overwrite clears the earlier output and takes the folder.
        assert_eq!(
            print(1).claim_dir(&out, true, outputs, clear).unwrap(),
            Claim::Fresh
        );
        assert!(!out.join("out.bin").exists());
        assert_eq!(
            print(1).claim_dir(&out, false, outputs, clear).unwrap(),
            Claim::Resume
        );
    }

    #[test]
    fn outputs_without_a_fingerprint_are_not_resumed() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("out.bin"), b"x").unwrap();
        let print = Fingerprint::default().setting("steps", &50).unwrap();
        let e = print
            .claim_dir(dir.path(), false, outputs, clear)
            .unwrap_err()
            .to_string();
        assert!(e.contains("without fingerprint.json"), "{e}");
        assert_eq!(
            print.claim_dir(dir.path(), true, outputs, clear).unwrap(),
            Claim::Fresh
        );
    }
}
