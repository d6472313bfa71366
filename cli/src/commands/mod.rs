//! One module per subcommand.

pub mod cloud;
pub mod cloud_ops;
pub mod convert;
pub mod demo;
pub mod dense;
pub mod detect;
pub mod detect_train;
pub mod extract;
pub mod fixtures;
pub mod geodesic;
pub mod heap_region;
pub mod info;
pub mod measure;
pub mod mesh;
pub mod sfm;
pub mod volume;

use std::path::Path;

/// Checks, before any work, that `dir` can become an output folder: an existing folder, or a path whose
/// nearest existing ancestor is a folder (not a file, as when `--out` names a file by mistake).
///
/// # Errors
/// Naming `dir` and what is in the way.
pub fn check_output_folder(dir: &Path) -> anyhow::Result<()> {
    let mut at = Some(dir);
    while let Some(p) = at {
        if let Ok(meta) = std::fs::metadata(p) {
            if meta.is_dir() {
                return Ok(());
            }
            if p == dir {
                anyhow::bail!("{}: exists and is not a folder; name a folder for the outputs", dir.display());
            }
            anyhow::bail!("{}: cannot be created, {} is a file", dir.display(), p.display());
        }
        at = p.parent().filter(|q| !q.as_os_str().is_empty());
    }
    Ok(())
}

/// The error and its causes joined by ": ", each cause left out when the message before it already says it
/// (the stage crates' errors print their source, "file: No such file or directory", and also expose it as
/// the source, which `{:#}` would print a second time).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut out = e.to_string();
    let mut last = out.clone();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !last.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        last = text;
    }
    out
}
