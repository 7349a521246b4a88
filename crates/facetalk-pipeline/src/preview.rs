//! Previews of a mesh sequence (`facetalk render`, `animate --preview`), with progress.

use std::path::Path;

use facetalk_render::{MeshSource, PreviewOptions};

use crate::error::{Context, Result};
use crate::progress::{Progress, Stage};

/// Writes the preview of `source` to `path` (`.png`, `.gif`, `.mp4`); returns the frames drawn.
pub fn write_preview(
    source: &impl MeshSource,
    path: &Path,
    options: &PreviewOptions,
    progress: &dyn Progress,
) -> Result<usize> {
    let drawn = facetalk_render::preview_with_progress(source, path, options, &mut |done, all| {
        progress.update(Stage::Preview, done, all)
    })
    .context(|| format!("writing the preview {}", path.display()))?;
    progress.finish(Stage::Preview);
    tracing::info!(frames = drawn, "preview written to {}", path.display());
    Ok(drawn)
}
