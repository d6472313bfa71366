//! One module per subcommand.

pub mod cloud;
pub mod cloud_ops;
pub mod convert;
pub mod demo;
pub mod demo_live;
pub mod demo_service;
pub mod dense;
pub mod detect;
pub mod detect_train;
pub mod extract;
pub mod fixtures;
pub mod geodesic;
pub mod heap_region;
pub mod info;
pub mod live_args;
pub mod measure;
pub mod mesh;
pub mod serve;
pub mod sfm;
pub mod volume;

use std::path::Path;

/// Checks, before any work, that the folder `dir` given as `--out` can hold the outputs
/// ([`heapscan_pipelines::outputs::check_output_folder`]).
///
/// # Errors
/// Naming `dir` and what is in the way.
pub fn check_output_folder(dir: &Path) -> anyhow::Result<()> {
    Ok(heapscan_pipelines::outputs::check_output_folder("--out", dir)?)
}

/// What a subcommand writes: an output folder and output files, each file with the option that names it.
#[derive(Default)]
pub struct Outputs<'a> {
    /// The output folder, kept to this run's files ([`in_output_folder`]), and the command as its manifest
    /// names it.
    pub folder: Option<(&'a Path, &'static str)>,
    /// Output files.
    pub files: Vec<(&'static str, &'a Path)>,
}

impl<'a> Outputs<'a> {
    /// Outputs of `command` in `dir`.
    pub fn folder(dir: &'a Path, command: &'static str) -> Self {
        Outputs { folder: Some((dir, command)), files: Vec::new() }
    }

    /// Output files, the absent ones left out.
    pub fn files(files: &[(&'static str, Option<&'a Path>)]) -> Self {
        Outputs { folder: None, files: files.iter().filter_map(|(o, f)| Some((*o, (*f)?))).collect() }
    }

    /// Runs `work` once every output path has been checked
    /// ([`heapscan_pipelines::outputs::check_output_file`]), in the output folder when there is one.
    ///
    /// # Errors
    /// An output path that cannot be written, before any work; the error of `work`.
    pub fn run<T>(&self, work: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
        for (option, file) in &self.files {
            heapscan_pipelines::outputs::check_output_file(option, file)?;
        }
        match self.folder {
            Some((dir, command)) => in_output_folder(dir, command, work),
            None => work(),
        }
    }
}

/// Runs `work` with `dir` as its output folder: stale files of an earlier run removed on success, and what a
/// failed run left named in its error ([`heapscan_pipelines::outputs::OutputFolder`]).
///
/// # Errors
/// The error of `work`; a folder that cannot be listed or cleaned.
pub fn in_output_folder<T>(
    dir: &Path,
    command: &str,
    work: impl FnOnce() -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    check_output_folder(dir)?;
    let folder = heapscan_pipelines::outputs::OutputFolder::open(dir, command)?;
    match work() {
        Ok(v) => {
            folder.finish(true)?;
            Ok(v)
        }
        Err(e) => match folder.finish(false) {
            Ok(c) if !c.written.is_empty() => Err(e.context(format!(
                "{}: {} file(s) written before the failure are listed in {}",
                dir.display(),
                c.written.len(),
                dir.join(heapscan_pipelines::outputs::MANIFEST).display()
            ))),
            _ => Err(e),
        },
    }
}

/// A clap value parser of a finite number in `lo..=hi` (`f64`).
pub fn f64_in(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let v: f64 = s.trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{s}: must be in {lo}..={hi}"))
        }
    }
}

/// A clap value parser of a finite number in `lo..=hi` (`f32`).
pub fn f32_in(lo: f32, hi: f32) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync + 'static {
    move |s: &str| f64_in(f64::from(lo), f64::from(hi))(s).map(|v| v as f32)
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
