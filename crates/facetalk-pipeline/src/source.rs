//! Where a model or input came from, and its content hash (what fingerprints and the
//! encoder check compare).

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::error::{PipelineError, Result};

/// Where a model came from: a file (or a model folder), or bytes bundled in the library.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    File(PathBuf),
    Bundled {
        name: &'static str,
        bytes: &'static [u8],
    },
}

impl Source {
    /// The path, or the bundled model's name: what files written with the model record.
    pub fn name(&self) -> String {
        match self {
            Self::File(p) => p.display().to_string(),
            Self::Bundled { name, .. } => name.to_string(),
        }
    }

    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::File(p) => Some(p),
            Self::Bundled { .. } => None,
        }
    }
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
        let mut file = std::fs::File::open(f).map_err(|e| PipelineError::io(f, e))?;
        std::io::copy(&mut file, &mut hasher).map_err(|e| PipelineError::io(f, e))?;
    }
    Ok(format!("{:x}", hasher.finalize()))
}

/// SHA-256 (hex) of bytes in memory (a bundled model).
pub fn sha256_bytes(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}
