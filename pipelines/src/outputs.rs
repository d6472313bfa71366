//! Output paths checked before any work, and output folders that a rerun leaves holding only its own files.
//!
//! A command writes its outputs into a folder the user names, often one an earlier run wrote: per-class clouds,
//! per-frame folders, overlays per image. A rerun with other inputs writes other names, and what the earlier
//! run wrote but this one did not would sit beside the new outputs looking like part of them. An
//! [`OutputFolder`] lists what is in the folder before the run and, when the run ends, records in the folder's
//! manifest ([`MANIFEST`]) what the run wrote and which command wrote it. Files the manifest gives to the same
//! command that this run did not rewrite are stale: a run that succeeds removes them; one that fails keeps
//! them, and its manifest still lists them, so the next successful run clears the lot. Files another command
//! wrote there (the fixture scenes that `cloud --out` is pointed at) and files heapscan never wrote are never
//! touched.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use crate::{Error, Result};

/// The manifest in each output folder: the paths, relative to the folder, that heapscan wrote there, one a line.
pub const MANIFEST: &str = ".heapscan-outputs";

/// Checks, before any work, that `dir` can become an output folder: an existing folder, or a path whose
/// nearest existing ancestor is a folder (not a file, as when `--out` names a file by mistake).
///
/// # Errors
/// [`Error::InvalidOption`] naming `option`, `dir` and what is in the way.
pub fn check_output_folder(option: &'static str, dir: &Path) -> Result<()> {
    let mut at = Some(dir);
    while let Some(p) = at {
        if let Ok(meta) = std::fs::metadata(p) {
            if meta.is_dir() {
                return Ok(());
            }
            let reason = if p == dir {
                format!("{}: exists and is not a folder; name a folder for the outputs", dir.display())
            } else {
                format!("{}: cannot be created, {} is a file", dir.display(), p.display())
            };
            return Err(Error::option(option, reason));
        }
        at = p.parent().filter(|q| !q.as_os_str().is_empty());
    }
    Ok(())
}

/// Checks, before any work, that `file` can be written as an output: not a folder, in a folder that exists.
///
/// # Errors
/// [`Error::InvalidOption`] naming `option`, `file` and what is in the way.
pub fn check_output_file(option: &'static str, file: &Path) -> Result<()> {
    if file.is_dir() {
        return Err(Error::option(
            option,
            format!("{}: is a folder; name a file for the output", file.display()),
        ));
    }
    let parent = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        let what = if parent.exists() { "is not a folder" } else { "does not exist" };
        return Err(Error::option(
            option,
            format!("{}: the folder {} {what}", file.display(), parent.display()),
        ));
    }
    Ok(())
}

/// What identifies one version of a file: a rewrite through a temporary file and a rename changes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Stamp {
    modified: Option<SystemTime>,
    len: u64,
    #[cfg(unix)]
    inode: u64,
}

fn stamp(meta: &std::fs::Metadata) -> Stamp {
    #[cfg(unix)]
    use std::os::unix::fs::MetadataExt;
    Stamp {
        modified: meta.modified().ok(),
        len: meta.len(),
        #[cfg(unix)]
        inode: meta.ino(),
    }
}

/// The most files an output folder is tracked with: a folder past it (`--out` given a home folder by mistake)
/// is written into without a manifest, and nothing in it is removed.
pub const MAX_TRACKED_FILES: usize = 100_000;

/// Every file under `dir` (relative paths), the manifest aside; a folder that does not exist holds none; `None`
/// past [`MAX_TRACKED_FILES`].
fn files_under(dir: &Path) -> Result<Option<BTreeMap<PathBuf, Stamp>>> {
    let mut out = BTreeMap::new();
    let mut pending = vec![PathBuf::new()];
    while let Some(rel) = pending.pop() {
        let entries = match std::fs::read_dir(dir.join(&rel)) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            // The folder itself must be readable; a subfolder that is not is left out (never cleaned).
            Err(e) if rel.as_os_str().is_empty() => return Err(Error::io(dir, e)),
            Err(_) => continue,
        };
        for entry in entries {
            let Ok(entry) = entry else { continue };
            let path = rel.join(entry.file_name());
            let Ok(meta) = entry.metadata() else { continue };
            if meta.is_dir() {
                pending.push(path);
            } else if path != Path::new(MANIFEST) {
                out.insert(path, stamp(&meta));
            }
            if out.len() + pending.len() > MAX_TRACKED_FILES {
                return Ok(None);
            }
        }
    }
    Ok(Some(out))
}

/// The paths a manifest lists, each with the command that wrote it (none when it is missing); lines that
/// leave the folder are ignored.
fn read_manifest(dir: &Path) -> Result<BTreeMap<PathBuf, String>> {
    let path = dir.join(MANIFEST);
    let text = match std::fs::read(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(Error::io(path, e)),
    };
    Ok(text
        .split(|&b| b == b'\n')
        .filter_map(|line| {
            let tab = line.iter().position(|&b| b == b'\t')?;
            let command = String::from_utf8_lossy(&line[..tab]).into_owned();
            Some((path_from_bytes(&line[tab + 1..]), command))
        })
        .filter(|(p, _)| {
            p.components().next().is_some()
                && p.components().all(|c| matches!(c, std::path::Component::Normal(_)))
        })
        .collect())
}

#[cfg(unix)]
fn path_from_bytes(b: &[u8]) -> PathBuf {
    use std::os::unix::ffi::OsStrExt;
    PathBuf::from(std::ffi::OsStr::from_bytes(b))
}

#[cfg(not(unix))]
fn path_from_bytes(b: &[u8]) -> PathBuf {
    PathBuf::from(String::from_utf8_lossy(b).into_owned())
}

#[cfg(unix)]
fn path_bytes(p: &Path) -> Vec<u8> {
    use std::os::unix::ffi::OsStrExt;
    p.as_os_str().as_bytes().to_vec()
}

#[cfg(not(unix))]
fn path_bytes(p: &Path) -> Vec<u8> {
    p.to_string_lossy().as_bytes().to_vec()
}

/// An output folder over one run: what was there before, and what the last run's manifest says it wrote.
#[derive(Debug)]
pub struct OutputFolder {
    dir: PathBuf,
    /// The command writing, as the manifest names it (`cloud`, `fixtures bin`).
    command: String,
    /// `None` for a folder too large to track.
    before: Option<BTreeMap<PathBuf, Stamp>>,
    previous: BTreeMap<PathBuf, String>,
}

/// What [`OutputFolder::finish`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Cleanup {
    /// Files this run wrote (relative to the folder).
    pub written: Vec<PathBuf>,
    /// Stale files of an earlier run that were removed (after a success) or kept (after a failure).
    pub stale: Vec<PathBuf>,
}

impl OutputFolder {
    /// Takes stock of `dir` before a run of `command` (the folder need not exist yet).
    ///
    /// # Errors
    /// [`Error::Io`] when the folder cannot be listed.
    pub fn open(dir: &Path, command: &str) -> Result<Self> {
        Ok(OutputFolder {
            dir: dir.to_path_buf(),
            command: command.replace(['\t', '\n'], " "),
            before: files_under(dir)?,
            previous: read_manifest(dir)?,
        })
    }

    /// Ends the run: records what it wrote in the manifest and, when `succeeded`, removes the stale files of an
    /// earlier run (and the folders they leave empty).
    ///
    /// # Errors
    /// [`Error::Io`] when the folder cannot be listed, the manifest written or a stale file removed.
    pub fn finish(self, succeeded: bool) -> Result<Cleanup> {
        let (Some(before), true) = (&self.before, self.dir.is_dir()) else {
            return Ok(Cleanup::default());
        };
        let Some(now) = files_under(&self.dir)? else {
            return Ok(Cleanup::default());
        };
        let written: Vec<PathBuf> =
            now.iter().filter(|(p, s)| before.get(*p) != Some(*s)).map(|(p, _)| p.clone()).collect();
        let written_set: BTreeSet<&PathBuf> = written.iter().collect();
        let stale: Vec<PathBuf> = self
            .previous
            .iter()
            .filter(|(p, c)| **c == self.command && now.contains_key(*p) && !written_set.contains(p))
            .map(|(p, _)| p.clone())
            .collect();
        // Other commands' files that are still there and that this run did not take over.
        let mut listed: BTreeMap<PathBuf, &str> = self
            .previous
            .iter()
            .filter(|(p, c)| **c != self.command && now.contains_key(*p) && !written_set.contains(p))
            .map(|(p, c)| (p.clone(), c.as_str()))
            .collect();
        listed.extend(written.iter().map(|p| (p.clone(), self.command.as_str())));
        if succeeded {
            for p in &stale {
                let full = self.dir.join(p);
                std::fs::remove_file(&full).map_err(|e| Error::io(&full, e))?;
                remove_empty_parents(&self.dir, p);
            }
        } else {
            listed.extend(stale.iter().map(|p| (p.clone(), self.command.as_str())));
        }
        let manifest = self.dir.join(MANIFEST);
        if listed.is_empty() {
            // Nothing of ours is left: no manifest either.
            match std::fs::remove_file(&manifest) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(Error::io(&manifest, e)),
                _ => return Ok(Cleanup { written, stale }),
            }
        }
        heapscan_pointcloud::io::write_atomic(&manifest, |w| {
            for (p, command) in &listed {
                let bytes = path_bytes(p);
                if !bytes.contains(&b'\n') {
                    w.write_all(command.as_bytes())?;
                    w.write_all(b"\t")?;
                    w.write_all(&bytes)?;
                    w.write_all(b"\n")?;
                }
            }
            Ok(())
        })?;
        Ok(Cleanup { written, stale })
    }
}

/// Removes the folders between `dir` and the stale file `rel` that are now empty (never `dir` itself).
fn remove_empty_parents(dir: &Path, rel: &Path) {
    let mut at = rel.parent();
    while let Some(p) = at.filter(|p| !p.as_os_str().is_empty()) {
        if std::fs::remove_dir(dir.join(p)).is_err() {
            break;
        }
        at = p.parent();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, rel: &str) {
        let p = dir.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        heapscan_pointcloud::io::write_atomic(&p, |w| w.write_all(rel.as_bytes())).unwrap();
    }

    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = files_under(dir)
            .unwrap()
            .unwrap()
            .into_keys()
            .map(|p| p.to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_rerun_removes_what_only_the_earlier_run_wrote() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("out");
        write(tmp.path(), "out/notes.txt"); // the user's, never ours
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        for f in ["report.json", "class_1_carrot.ply", "frame_0002/class_3_taro.ply"] {
            write(&dir, f);
        }
        let c = run.finish(true).unwrap();
        assert_eq!(c.written.len(), 3);
        assert!(c.stale.is_empty());

        // The rerun writes the report and class 1 again, but no class 3 and no frame 2.
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        write(&dir, "report.json");
        write(&dir, "class_1_carrot.ply");
        let c = run.finish(true).unwrap();
        assert_eq!(c.stale, [PathBuf::from("frame_0002/class_3_taro.ply")]);
        assert_eq!(listing(&dir), ["class_1_carrot.ply", "notes.txt", "report.json"]);
        assert!(!dir.join("frame_0002").exists(), "the emptied folder goes too");
        let manifest = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
        assert_eq!(manifest, "fixtures bin\tclass_1_carrot.ply\nfixtures bin\treport.json\n");
    }

    #[test]
    fn a_failed_run_keeps_the_old_files_and_lists_them_for_the_next() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        write(&dir, "a.ply");
        write(&dir, "b.ply");
        run.finish(true).unwrap();

        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        write(&dir, "a.ply");
        let c = run.finish(false).unwrap();
        assert_eq!(c.written, [PathBuf::from("a.ply")]);
        assert_eq!(c.stale, [PathBuf::from("b.ply")]);
        assert_eq!(listing(&dir), ["a.ply", "b.ply"], "a failed run removes nothing");

        // The next success clears b, which neither run since has written.
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        write(&dir, "a.ply");
        let c = run.finish(true).unwrap();
        assert_eq!(c.stale, [PathBuf::from("b.ply")]);
        assert_eq!(listing(&dir), ["a.ply"]);
    }

    #[test]
    fn another_commands_outputs_in_the_folder_are_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        write(&dir, "scene_0001/depth.png");
        run.finish(true).unwrap();
        // `cloud --out` the fixtures' own folder: the scenes are its input, not its stale outputs.
        let run = OutputFolder::open(&dir, "cloud").unwrap();
        write(&dir, "class_1_carrot.ply");
        let c = run.finish(true).unwrap();
        assert!(c.stale.is_empty());
        let run = OutputFolder::open(&dir, "cloud").unwrap();
        write(&dir, "class_2_taro.ply");
        let c = run.finish(true).unwrap();
        assert_eq!(c.stale, [PathBuf::from("class_1_carrot.ply")]);
        assert_eq!(listing(&dir), ["class_2_taro.ply", "scene_0001/depth.png"]);
        let manifest = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
        assert_eq!(manifest, "cloud\tclass_2_taro.ply\nfixtures bin\tscene_0001/depth.png\n");
    }

    #[test]
    fn a_manifest_cannot_reach_outside_its_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("out");
        write(tmp.path(), "keep.txt");
        write(&dir, "x.ply");
        let lines =
            "fixtures bin\t../keep.txt\nfixtures bin\t/etc/hostname\nfixtures bin\t\nfixtures bin\tx.ply\n";
        std::fs::write(dir.join(MANIFEST), lines).unwrap();
        let run = OutputFolder::open(&dir, "fixtures bin").unwrap();
        run.finish(true).unwrap();
        assert!(tmp.path().join("keep.txt").exists());
        assert!(!dir.join("x.ply").exists(), "x.ply was listed and not rewritten");
    }

    #[test]
    fn output_paths_are_checked_before_work() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("f.ply");
        std::fs::write(&file, b"x").unwrap();
        check_output_file("out", &file).unwrap();
        let e = check_output_file("render", tmp.path()).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        let e = check_output_file("out", &tmp.path().join("missing/f.ply")).unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        let e = check_output_file("out", &file.join("g.ply")).unwrap_err().to_string();
        assert!(e.contains("is not a folder"), "{e}");
        check_output_folder("out", &tmp.path().join("new/deeper")).unwrap();
        let e = check_output_folder("out", &file).unwrap_err().to_string();
        assert!(e.contains("not a folder"), "{e}");
        let e = check_output_folder("out", &file.join("sub")).unwrap_err().to_string();
        assert!(e.contains("is a file"), "{e}");
    }
}
