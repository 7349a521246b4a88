//! What determines a run's output, kept beside it (`fingerprint.json`), so that a rerun into the
//! same folder resumes only its own work: the content hashes of the inputs and every setting.
//! A folder holding another run's output is refused with what differs, unless `--overwrite`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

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

/// SHA-256 of a file, or of a model folder's `config.json` and `model.safetensors`.
pub fn sha256(path: &Path) -> Result<String> {
    let files: Vec<PathBuf> = if path.is_dir() {
        ["config.json", "model.safetensors"]
            .iter()
            .map(|f| path.join(f))
            .collect()
    } else {
        vec![path.to_path_buf()]
    };
    let mut hasher = Sha256::new();
    for f in &files {
        let mut file =
            std::fs::File::open(f).with_context(|| format!("hashing {}", f.display()))?;
        std::io::copy(&mut file, &mut hasher)
            .with_context(|| format!("hashing {}", f.display()))?;
    }
    Ok(format!("{:x}", hasher.finalize()))
}

/// SHA-256 (hex) of bytes in memory (a bundled model).
pub fn sha256_bytes(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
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

    /// A model given by path, or the bundled one's bytes when none is.
    pub fn model(self, name: &str, path: Option<&Path>, bundled: &[u8]) -> Result<Self> {
        match path {
            Some(p) => self.input(name, p),
            None => Ok(self.bytes(name, bundled)),
        }
    }

    /// A setting, as its JSON.
    pub fn setting(mut self, name: &str, value: &impl Serialize) -> Result<Self> {
        self.0.insert(name.into(), serde_json::to_string(value)?);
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
    pub fn claim_dir(
        &self,
        dir: &Path,
        overwrite: bool,
        has_outputs: impl Fn(&Path) -> bool,
        clear: impl Fn(&Path) -> Result<()>,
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
    pub fn claim(
        &self,
        output: &Path,
        record: &Path,
        overwrite: bool,
        has_outputs: impl Fn() -> bool,
        clear: impl Fn() -> Result<()>,
    ) -> Result<Claim> {
        let earlier: Option<Fingerprint> = if record.exists() {
            let text = std::fs::read_to_string(record)
                .with_context(|| format!("reading {}", record.display()))?;
            Some(serde_json::from_str(&text).with_context(|| format!("{}", record.display()))?)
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
                bail!(
                    "{} {why}: rerun with --overwrite to replace them, or choose another output",
                    output.display()
                );
            }
            tracing::warn!(output = %output.display(), "--overwrite: removing the earlier outputs");
            clear()?;
        }
        if let Some(parent) = record.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let json = serde_json::to_vec_pretty(self)?;
        facetalk_core::atomic_write(record, |w| std::io::Write::write_all(w, &json))?;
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
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("removing {}", path.display()))
        }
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
