//! TOML configs (`configs/*.toml`): serde structs whose defaults are the paper's values.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::TensorError;

/// Reads a TOML config; unknown keys are errors (a misspelt key must not be silently ignored,
/// so config structs use `#[serde(deny_unknown_fields)]`).
pub fn load_toml<T: DeserializeOwned>(path: impl AsRef<Path>) -> Result<T, TensorError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| TensorError::io(path, e))?;
    toml::from_str(&text).map_err(|e| TensorError::Config {
        path: path.into(),
        message: e.to_string(),
    })
}
